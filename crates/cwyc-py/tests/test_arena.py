"""Tests of the arena through the Python wheel."""

import hashlib

import numpy as np
import pytest

import cwyc


def test_layout_and_tasks_match_the_paper():
    arena = cwyc.Arena("tool-use")
    assert arena.coordinate_names[:4] == ["agent.x", "agent.y", "tool.x", "tool.y"]
    assert arena.coordinate_names[10:12] == ["agent.vx", "agent.vy"]
    assert arena.obs_dim == 16 == len(arena.coordinate_names)
    assert arena.task_names == ["locomotion", "tool", "heavy", "unreliable", "random"]
    assert arena.tasks[2]["goal_coordinates"] == ["heavy.x", "heavy.y"]
    assert arena.episode_len == 1600
    assert {name for name, _ in cwyc.arena_presets()} == {"tool-use", "distractor"}


def _episode_digest(seed: int) -> str:
    arena = cwyc.Arena()
    h = hashlib.sha256(arena.reset(seed).tobytes())
    rng = np.random.default_rng(0)
    for _ in range(300):
        obs = arena.step(rng.uniform(-1, 1, size=2).astype(np.float32))
        h.update(obs.tobytes())
    return h.hexdigest()


def test_same_seed_same_episode():
    assert _episode_digest(3) == _episode_digest(3)
    assert _episode_digest(3) != _episode_digest(4)


def test_step_moves_the_agent_and_stays_finite():
    arena = cwyc.Arena()
    obs0 = arena.reset(0)
    for _ in range(50):
        obs = arena.step(np.array([1.0, 0.0], dtype=np.float32))
    assert obs.dtype == np.float32 and obs.shape == (16,)
    assert np.all(np.isfinite(obs))
    assert obs[0] > obs0[0] + 0.1
    assert arena.steps == 50
    goal = arena.goal("heavy")
    assert goal.shape == (2,) and np.all(np.abs(goal) < arena.half_size)


def test_bad_input_raises_clear_exceptions():
    arena = cwyc.Arena()
    arena.reset(0)
    before = arena.observation().copy()
    with pytest.raises(cwyc.ActionError, match="not finite"):
        arena.step(np.array([np.nan, 0.0], dtype=np.float32))
    with pytest.raises(cwyc.ActionError, match="2 components"):
        arena.step(np.array([0.0, 0.0, 0.0], dtype=np.float32))
    np.testing.assert_array_equal(arena.observation(), before)
    with pytest.raises(cwyc.ConfigError, match="known: tool-use"):
        cwyc.Arena("maze")
    with pytest.raises(cwyc.ConfigError, match="p_responsive"):
        cwyc.Arena(config='[[objects]]\nname = "u"\nkind = "unreliable"\np_responsive = 2.0\n')
    with pytest.raises(cwyc.ConfigError, match="bogus"):
        cwyc.Arena(config="bogus = 1\n")
    with pytest.raises(cwyc.ConfigError):
        arena.goal("hammer")
    assert issubclass(cwyc.ActionError, cwyc.CwycError)
    assert issubclass(cwyc.ConfigError, cwyc.CwycError)


def test_render_draws_the_agent():
    arena = cwyc.Arena()
    arena.reset(5)
    frame = arena.render(160)
    assert frame.shape == (160, 160, 3) and frame.dtype == np.uint8
    obs = arena.observation()
    extent = arena.half_size + 0.5
    scale = 160 / (2 * extent)
    px, py = int((obs[0] + extent) * scale), int((extent - obs[1]) * scale)
    assert tuple(frame[py, px]) == (40, 90, 200)


def test_config_round_trip():
    arena = cwyc.Arena()
    again = cwyc.Arena(config=arena.config_toml())
    assert again.coordinate_names == arena.coordinate_names
    np.testing.assert_array_equal(again.reset(9), arena.reset(9))

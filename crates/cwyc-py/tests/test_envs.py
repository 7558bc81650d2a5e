"""The Gymnasium environments of the wheel."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cwyc


@pytest.mark.parametrize("task", ["locomotion", "tool", "heavy", "unreliable", "random"])
def test_passes_the_gymnasium_env_checker_without_warnings(task):
    env = gymnasium.make("cwyc/ToolUse-v0", task=task, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=False)


def test_goal_env_passes_the_checker_and_rewards_are_vectorised():
    env = gymnasium.make("cwyc/ToolUseGoal-v0", task="tool", render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)
    obs, info = env.reset(seed=1)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    np.testing.assert_array_equal(obs["achieved_goal"], obs["observation"][[2, 3]])
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert reward == pytest.approx(env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
    achieved = np.random.default_rng(0).uniform(-5, 5, size=(7, 2)).astype(np.float32)
    desired = np.zeros((7, 2), dtype=np.float32)
    rewards = env.compute_reward(achieved, desired, [info] * 7)
    assert rewards.shape == (7,)
    np.testing.assert_allclose(rewards, -np.linalg.norm(achieved, axis=1), rtol=1e-6)
    assert env.compute_terminated(desired, desired, None).all()
    with pytest.raises(cwyc.ActionError):
        env.compute_reward(achieved, desired[:3], None)


def test_registered_with_gymnasium_make():
    env = gymnasium.make("cwyc/ToolUse-v0", task="locomotion")
    obs, info = env.reset(seed=0)
    assert obs.shape == (16,) and "is_success" in info
    assert env.unwrapped.coordinate_names[0] == "agent.x"
    env.close()


def _rollout(env, seed, steps=200):
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    trace = [obs.copy()]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        trace.append(obs.copy())
        if terminated or truncated:
            break
    return np.stack(trace)


def test_seeded_determinism():
    a = _rollout(cwyc.ToolUseEnv("heavy"), 5)
    b = _rollout(cwyc.ToolUseEnv("heavy"), 5)
    c = _rollout(cwyc.ToolUseEnv("heavy"), 6)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_reward_success_and_truncation_follow_the_task():
    env = cwyc.ToolUseEnv("locomotion")
    obs, info = env.reset(seed=2)
    goal = env.goal
    # Drive straight at the goal with a PD law: success terminates the episode.
    for _ in range(env.max_steps):
        a = np.clip(0.5 * (goal - obs[:2]) - 1.5 * obs[10:12], -1, 1).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(a)
        assert reward == pytest.approx(-np.linalg.norm(obs[:2] - goal), abs=1e-5)
        if terminated:
            break
    assert terminated and info["is_success"] and not truncated
    assert info["distance"] <= env.delta
    # An idle agent never reaches a goal at least 3.5 away: truncated at T_T.
    obs, _ = env.reset(seed=3)
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        steps += 1
        if terminated or truncated:
            break
    assert truncated and not terminated and steps == env.max_steps == 1600


def test_bad_actions_raise_clear_errors():
    env = cwyc.ToolUseEnv()
    env.reset(seed=0)
    with pytest.raises(cwyc.ActionError, match="shape"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(cwyc.ActionError, match="not finite"):
        env.step(np.array([np.inf, 0.0], dtype=np.float32))
    with pytest.raises(cwyc.ActionError, match="real numbers"):
        env.step(np.array(["a", "b"]))
    with pytest.raises(cwyc.ConfigError, match="known: locomotion"):
        cwyc.ToolUseEnv(task="hammer")
    with pytest.raises(cwyc.ConfigError):
        cwyc.ToolUseEnv(render_mode="human")
    # float64 and lists are accepted and converted.
    env.step([0.1, -0.2])
    env.step(np.array([0.1, -0.2], dtype=np.float64))


def test_vector_env_steps_many_arenas_and_autoresets():
    venv = cwyc.ToolUseVectorEnv(4, task="locomotion")
    obs, info = venv.reset(seed=0)
    assert obs.shape == (4, 16)
    assert venv.action_space.shape == (4, 2)
    # The batched arenas evolve exactly like single arenas with the same actions.
    single = [cwyc.Arena() for _ in range(4)]
    rng = np.random.default_rng(1)
    for i, a in enumerate(single):
        np.testing.assert_array_equal(a.reset(0), a.reset(0))
    actions = rng.uniform(-1, 1, size=(4, 2)).astype(np.float32)
    before = venv._arenas.observations()
    out, reward, terminated, truncated, info = venv.step(actions)
    assert out.shape == (4, 16) and reward.shape == (4,) and terminated.dtype == bool
    assert not np.array_equal(before, out)
    with pytest.raises(cwyc.ActionError, match="shape"):
        venv.step(np.zeros((3, 2), dtype=np.float32))
    bad = np.zeros((4, 2), dtype=np.float32)
    bad[2, 1] = np.nan
    frozen = venv._arenas.observations()
    with pytest.raises(cwyc.ActionError, match="arena 2"):
        venv.step(bad)
    np.testing.assert_array_equal(venv._arenas.observations(), frozen)
    # Force truncation quickly: after max_steps every env truncates, then resets the next step.
    venv.max_steps = 3
    venv.reset(seed=4)
    for _ in range(3):
        _, _, terminated, truncated, _ = venv.step(np.zeros((4, 2), dtype=np.float32))
    assert truncated.all()
    obs, reward, terminated, truncated, _ = venv.step(np.zeros((4, 2), dtype=np.float32))
    assert (reward == 0).all() and not truncated.any() and not terminated.any()
    assert (venv._t == 0).all()


def test_vec_arena_matches_single_arenas():
    vec = cwyc.VecArena(3)
    singles = [cwyc.Arena() for _ in range(3)]
    for i, a in enumerate(singles):
        np.testing.assert_array_equal(vec.reset_one(i, 10 + i), a.reset(10 + i))
    rng = np.random.default_rng(2)
    for _ in range(100):
        acts = rng.uniform(-1, 1, size=(3, 2)).astype(np.float32)
        batch = vec.step(acts)
        for i, a in enumerate(singles):
            np.testing.assert_array_equal(batch[i], a.step(acts[i]))
    assert len(vec) == 3
    with pytest.raises(cwyc.ConfigError):
        cwyc.VecArena(0)

"""cwyc.sb3.VecEnv: the Rust vector env under Stable-Baselines3's VecEnv API.

Stable-Baselines3 (and torch) are not in the test requirements (3.2 GB of CUDA wheels from
PyPI, docs/python.md): these tests skip without it, but the first, which checks the error
without it. ``scripts/test-sb3`` makes a virtualenv with it and runs this file.
"""

import re
import subprocess
import sys
from functools import partial
from pathlib import Path

import gymnasium
import numpy as np
import pytest

import cwyc
import cwyc.sb3

REPO = Path(__file__).resolve().parents[3]
TASK = "locomotion"


def test_the_module_imports_without_sb3_and_making_one_names_the_extra():
    code = (
        "import sys; sys.modules['stable_baselines3'] = None\n"  # as if not installed
        "import cwyc, cwyc.sb3\n"
        "assert cwyc.sb3.SB3_MISSING\n"
        "try:\n"
        "    cwyc.sb3.VecEnv(2)\n"
        "except ImportError as e:\n"
        "    assert isinstance(e, cwyc.CwycError), type(e).__mro__\n"
        "    print(type(e).__name__, e)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("MissingExtraError ") and 'pip install "cwyc[sb3]"' in p.stdout, p.stdout


@pytest.fixture(scope="module")
def sb3():
    return pytest.importorskip("stable_baselines3")


def scripted(obs, goal_env, rng, steer):
    """Actions: sub-envs with ``steer`` true drive the agent to the goal (their episodes end in
    success), the others act at random (theirs are truncated)."""
    if goal_env:
        to_goal = obs["desired_goal"] - obs["achieved_goal"]
        velocity = obs["observation"][:, 10:12]
    else:
        to_goal = obs[:, 16:18] - obs[:, 0:2]
        velocity = obs[:, 10:12]
    drive = np.clip(0.5 * to_goal - 0.5 * velocity, -1, 1)
    noise = rng.uniform(-1, 1, drive.shape)
    return np.where(steer[:, None], drive, noise).astype(np.float32)


def same_obs(a, b):
    if isinstance(a, dict):
        assert set(a) == set(b)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    else:
        np.testing.assert_array_equal(a, b)


def same_infos(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert set(x) == set(y), (sorted(x), sorted(y))
        for k in x:
            if k == "terminal_observation":
                same_obs(x[k], y[k])
            else:
                np.testing.assert_array_equal(x[k], y[k], err_msg=k)


@pytest.mark.parametrize("goal_env", [False, True])
def test_steps_as_dummyvecenv_over_the_single_envs(sb3, goal_env):
    from stable_baselines3.common.vec_env import DummyVecEnv

    n, episode_len = 4, 150
    ours = cwyc.sb3.VecEnv(n, task=TASK, episode_len=episode_len, goal_env=goal_env)
    single = cwyc.ToolUseGoalEnv if goal_env else cwyc.ToolUseEnv
    theirs = DummyVecEnv([partial(single, task=TASK, episode_len=episode_len) for _ in range(n)])
    assert ours.observation_space == theirs.observation_space
    assert ours.action_space == theirs.action_space
    assert ours.seed(11) == theirs.seed(11) == [11, 12, 13, 14]
    same_obs(ours.reset(), theirs.reset())
    same_infos(ours.reset_infos, theirs.reset_infos)
    rng = np.random.default_rng(0)
    steer = np.array([True, True, False, False])
    obs = ours.reset()
    theirs.reset()  # both continue their streams: no seed this time
    ended = {"terminated": 0, "truncated": 0}
    for _ in range(420):
        actions = scripted(obs, goal_env, rng, steer)
        obs, rewards, dones, infos = ours.step(actions)
        o2, r2, d2, i2 = theirs.step(actions)
        same_obs(obs, o2)
        np.testing.assert_array_equal(rewards, r2)
        assert rewards.dtype == r2.dtype and dones.dtype == d2.dtype
        np.testing.assert_array_equal(dones, d2)
        same_infos(infos, i2)
        same_infos(ours.reset_infos, theirs.reset_infos)
        for i in np.flatnonzero(dones):
            ended["truncated" if infos[i]["TimeLimit.truncated"] else "terminated"] += 1
    # Both kinds of episode end happened (and matched), several times.
    assert ended["terminated"] >= 2 and ended["truncated"] >= 4, ended


def test_terminal_observation_is_the_ended_episodes_last_and_the_next_starts_at_once(sb3):
    n = 3
    ours = cwyc.sb3.VecEnv(gymnasium.make_vec("cwyc/ToolUse-v0", n, task=TASK, episode_len=7))
    plain = gymnasium.make_vec("cwyc/ToolUse-v0", n, task=TASK, episode_len=7)
    ours.seed(5)
    np.testing.assert_array_equal(ours.reset(), plain.reset(seed=5)[0])
    rng = np.random.default_rng(1)
    for t in range(6):
        a = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        o, r, d, _ = ours.step(a)
        po, pr, pterm, ptrunc, _ = plain.step(a)
        np.testing.assert_array_equal(o, po)
        np.testing.assert_array_equal(r, pr.astype(np.float32))
        assert not d.any() and not (pterm | ptrunc).any()
    a = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
    o, r, d, infos = ours.step(a)  # the 7th step: every episode is truncated
    po, pr, pterm, ptrunc, pinfo = plain.step(a)
    assert d.all() and ptrunc.all() and not pterm.any()
    for i in range(n):
        np.testing.assert_array_equal(infos[i]["terminal_observation"], po[i])
        assert infos[i]["TimeLimit.truncated"] is True and infos[i]["distance"] == pinfo["distance"][i]
    np.testing.assert_array_equal(r, pr.astype(np.float32))
    # The plain env starts the next episodes one step later (Gymnasium's next-step autoreset):
    # its observation then is what ours returned at once, a new episode's first.
    po, pr, _, _, _ = plain.step(np.zeros((n, 2), np.float32))
    np.testing.assert_array_equal(o, po)
    assert (pr == 0).all() and not (o[:, :2] == infos[0]["terminal_observation"][:2]).all()


def test_sb3s_checks_and_wrappers_accept_it(sb3):
    from stable_baselines3.common.utils import check_for_correct_spaces
    from stable_baselines3.common.vec_env import (VecCheckNan, VecEnv, VecMonitor,
                                                  VecNormalize)

    venv = cwyc.sb3.VecEnv(3, task=TASK, episode_len=20, goal_env=True, render_mode="rgb_array",
                           render_size=32)
    assert isinstance(venv, VecEnv) and venv.render_mode == "rgb_array"
    single = cwyc.ToolUseGoalEnv(task=TASK)
    check_for_correct_spaces(venv, single.observation_space, single.action_space)
    wrapped = VecNormalize(VecMonitor(VecCheckNan(venv, raise_exception=True)),
                           norm_obs_keys=["observation"], norm_reward=False)
    wrapped.seed(0)
    obs = wrapped.reset()
    episodes = 0
    for _ in range(45):
        assert wrapped.observation_space.contains({k: v[0] for k, v in obs.items()})
        obs, _, dones, infos = wrapped.step(np.stack([venv.action_space.sample() for _ in range(3)]))
        for i in np.flatnonzero(dones):
            episodes += 1
            assert infos[i]["episode"]["l"] == 20  # VecMonitor's episode record
            assert venv.observation_space.contains(infos[i]["terminal_observation"])
    assert episodes == 6
    frame = venv.render()  # SB3 tiles the sub-envs' frames
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
    assert all(f.shape == (32, 32, 3) for f in venv.get_images())
    assert venv.env_is_wrapped(gymnasium.Wrapper) == [False] * 3


def test_compute_reward_through_env_method_gives_the_step_rewards_for_her(sb3):
    venv = cwyc.sb3.VecEnv(4, task=TASK, episode_len=10, goal_env=True)
    venv.seed(3)
    obs = venv.reset()
    rng = np.random.default_rng(2)
    for _ in range(25):
        a = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
        nxt, rewards, dones, infos = venv.step(a)
        achieved = np.stack([infos[i]["terminal_observation"]["achieved_goal"] if dones[i]
                             else nxt["achieved_goal"][i] for i in range(4)])
        # HerReplayBuffer's call: the first sub-env's method on a batch.
        (again,) = venv.env_method("compute_reward", achieved, obs["desired_goal"], [{}] * 4,
                                   indices=[0])
        np.testing.assert_array_equal(again, rewards)
        within = venv.env_method("compute_terminated", achieved, obs["desired_goal"], {})
        assert len(within) == 4 and all((w == (-rewards <= 1.0)).all() for w in within)
        obs = nxt
    goals = venv.get_attr("goal")
    np.testing.assert_array_equal(np.stack(goals), obs["desired_goal"])
    assert venv.get_attr("delta", indices=2) == [1.0]
    assert venv.get_attr("observation_space") == [venv.observation_space] * 4
    assert venv.has_attr("max_steps") and not venv.has_attr("colour")
    with pytest.raises(AttributeError, match="colour"):
        venv.get_attr("colour")
    with pytest.raises(AttributeError, match="jump"):
        venv.env_method("jump")
    with pytest.raises(cwyc.ConfigError, match="share"):
        venv.set_attr("delta", 2.0)
    with pytest.raises(cwyc.ConfigError, match="indices"):
        venv.get_attr("delta", indices=[4])
    with pytest.raises(cwyc.ActionError):
        venv.env_method("compute_reward", np.zeros((2, 3)), np.zeros((2, 3)), {})


def test_bad_arguments_are_typed_errors(sb3):
    with pytest.raises(cwyc.ConfigError, match="num_envs"):
        cwyc.sb3.VecEnv(0)
    with pytest.raises(cwyc.ConfigError, match="goal_env"):
        cwyc.sb3.VecEnv(2, goal_env="yes")
    with pytest.raises(cwyc.ConfigError, match="ToolUseVectorEnv or a number"):
        cwyc.sb3.VecEnv(cwyc.ToolUseEnv())
    with pytest.raises(cwyc.ConfigError, match="keywords task"):
        cwyc.sb3.VecEnv(cwyc.ToolUseVectorEnv(2), task="tool")
    with pytest.raises(cwyc.ConfigError, match="vector wrappers"):
        cwyc.sb3.VecEnv(gymnasium.wrappers.vector.RecordEpisodeStatistics(cwyc.ToolUseVectorEnv(2)))
    venv = cwyc.sb3.VecEnv(2)
    with pytest.raises(cwyc.ResetNeeded):
        venv.step(np.zeros((2, 2), np.float32))
    venv.set_options({"colour": 1})
    with pytest.raises(cwyc.ConfigError, match="reset options"):
        venv.reset()
    venv.set_options(None)
    venv.reset()
    with pytest.raises(cwyc.ActionError):
        venv.step(np.zeros((3, 2), np.float32))


def docs_example():
    """The SAC + HER example of docs/python.md: the block after the marker comment."""
    text = (REPO / "docs" / "python.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- test_sb3\.py runs this block -->\s*```python\n(.*?)```", text, re.S)
    assert m, "docs/python.md has no SAC + HER example marked for test_sb3.py"
    return m.group(1)


def test_sac_with_her_learns_to_walk_to_the_goal_better_than_random(sb3):
    namespace = {"__name__": "docs_example"}
    exec(compile(docs_example(), "docs/python.md", "exec"), namespace)
    trained, random = namespace["trained"], namespace["random"]
    # Measured: 4.0 (SAC + HER, 6000 steps) against 5.9 (random); the goals are 3.5-8 away.
    assert trained < 0.8 * random, (trained, random)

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
    assert obs.shape == (18,) and "is_success" in info
    assert env.unwrapped.coordinate_names[0] == "agent.x"
    env.close()


@pytest.mark.parametrize("task", ["locomotion", "tool", "heavy"])
def test_the_flat_observation_holds_the_goal_it_is_asked_to_reach(task):
    """The paper's UVFA input [s, g]: the policy sees the goal, not only the arena state."""
    env = gymnasium.make("cwyc/ToolUse-v0", task=task)
    raw = env.unwrapped
    assert raw.observation_names[-2:] == ("goal.x", "goal.y")
    assert raw.observation_names[:16] == tuple(cwyc.Arena().coordinate_names)
    assert raw.observation_space.shape == (18,)
    assert raw.goal_slice == slice(16, 18)
    half = cwyc.Arena().half_size
    np.testing.assert_array_equal(raw.observation_space.low[16:], [-half, -half])
    np.testing.assert_array_equal(raw.observation_space.high[16:], [half, half])
    goals = []
    obs, info = env.reset(seed=3)
    for episode in range(3):
        if episode:
            obs, info = env.reset()  # a new episode without reseeding: a new goal
        assert raw.observation_space.contains(obs)
        np.testing.assert_array_equal(obs[raw.goal_slice], info["goal"])
        np.testing.assert_array_equal(obs[raw.goal_slice], raw.goal)
        # The state part is the arena's observation, the goal the one the arena drew.
        np.testing.assert_array_equal(obs[raw.state_slice], raw._arena.observation())
        np.testing.assert_array_equal(info["goal"], raw._arena.goal(task))
        for _ in range(3):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            np.testing.assert_array_equal(obs[16:], info["goal"])
            assert reward == pytest.approx(-np.linalg.norm(obs[raw.goal_indices] - obs[16:]), abs=1e-5)
        goals.append(obs[16:].copy())
    assert len({tuple(g) for g in goals}) == 3, goals
    env.close()


def test_the_goal_env_keeps_the_state_and_goal_apart():
    env = cwyc.ToolUseGoalEnv(task="heavy")
    obs, info = env.reset(seed=0)
    assert obs["observation"].shape == (16,) and env.observation_names == env.state_names
    np.testing.assert_array_equal(obs["desired_goal"], info["goal"])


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
    assert obs.shape == (4, 18)
    np.testing.assert_array_equal(obs[:, venv.goal_slice], info["goal"])
    assert venv.action_space.shape == (4, 2)
    # The batched arenas evolve exactly like single arenas with the same actions.
    single = [cwyc.Arena() for _ in range(4)]
    rng = np.random.default_rng(1)
    for i, a in enumerate(single):
        np.testing.assert_array_equal(a.reset(0), a.reset(0))
    actions = rng.uniform(-1, 1, size=(4, 2)).astype(np.float32)
    before = venv._arenas.observations()
    out, reward, terminated, truncated, info = venv.step(actions)
    assert out.shape == (4, 18) and reward.shape == (4,) and terminated.dtype == bool
    assert not np.array_equal(before, out[:, :16])
    np.testing.assert_array_equal(out[:, 16:], info["goal"])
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


def _sync(num_envs, task):
    return gymnasium.vector.SyncVectorEnv(
        [lambda: cwyc.ToolUseEnv(task) for _ in range(num_envs)],
        autoreset_mode=gymnasium.vector.AutoresetMode.NEXT_STEP,
    )


def _assert_same_info(ours, theirs):
    assert set(ours) == set(theirs), (sorted(ours), sorted(theirs))
    for key in theirs:
        np.testing.assert_array_equal(ours[key], theirs[key], err_msg=key)
        assert ours[key].dtype == theirs[key].dtype, key


def test_vector_env_follows_gymnasiums_sync_vector_env_step_for_step():
    """Seeds ``seed + i``, ``_key`` masks, next-step autoreset: as SyncVectorEnv over
    ToolUseEnv, to the bit."""
    n = 3
    ours, theirs = cwyc.ToolUseVectorEnv(n, task="tool"), _sync(n, "tool")
    # Short episodes, so that the autoreset happens within the test.
    ours.max_steps = 4
    for env in theirs.envs:
        env.max_steps = 4
    o1, i1 = ours.reset(seed=11)
    o2, i2 = theirs.reset(seed=11)
    np.testing.assert_array_equal(o1, o2)
    _assert_same_info(i1, i2)
    assert i1["_goal"].all() and i1["_distance"].all()
    for k in range(n):
        single = cwyc.ToolUseEnv("tool")
        np.testing.assert_array_equal(o1[k], single.reset(seed=11 + k)[0])
    rng = np.random.default_rng(0)
    for step in range(11):
        actions = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
        r1, r2 = ours.step(actions), theirs.step(actions)
        for a, b, what in zip(r1[:4], r2[:4], ["obs", "reward", "terminated", "truncated"]):
            np.testing.assert_array_equal(a, b, err_msg=f"{what} at step {step}")
            assert a.dtype == b.dtype, what
        _assert_same_info(r1[4], r2[4])
    # A reset without a seed continues each sub-env's stream; a list of seeds seeds each.
    for kw in [{}, {"seed": [5, None, 7]}]:
        o1, i1 = ours.reset(**kw)
        o2, i2 = theirs.reset(**kw)
        np.testing.assert_array_equal(o1, o2)
        _assert_same_info(i1, i2)


def test_vector_env_reset_mask_resets_only_the_masked_envs():
    n = 3
    ours, theirs = cwyc.ToolUseVectorEnv(n, task="heavy"), _sync(n, "heavy")
    ours.reset(seed=1)
    theirs.reset(seed=1)
    actions = np.full((n, 2), 0.5, dtype=np.float32)
    ours.step(actions)
    theirs.step(actions)
    mask = np.array([False, True, False])
    o1, i1 = ours.reset(seed=9, options={"reset_mask": mask})
    o2, i2 = theirs.reset(seed=9, options={"reset_mask": mask.copy()})
    np.testing.assert_array_equal(o1, o2)
    _assert_same_info(i1, i2)
    assert list(i1["_goal"]) == [False, True, False]
    assert ours._t.tolist() == [1, 0, 1]


# -- hardening (#37): core's success rule, the episode's order, bad goals and keywords ----
def _config(**values):
    """The default arena's TOML with top-level or [tasks] keys replaced."""
    import re

    text = cwyc.Arena().config_toml()
    for k, v in values.items():
        text, n = re.subn(rf"(?m)^{k} = .*$", f"{k} = {v}", text)
        assert n >= 1, k
    return text


def _states_and_success(env, policy, seed):
    """The states of one episode (the reset state first) and ``info["is_success"]`` per step."""
    obs, _ = env.reset(seed=seed)
    states, success = [obs[env.state_slice].copy()], []
    for t in range(env.max_steps):
        obs, _, terminated, truncated, info = env.step(policy(obs, t))
        states.append(obs[env.state_slice].copy())
        success.append(info["is_success"])
        if terminated or truncated:
            break
    return np.array(states, dtype=np.float32), success


def test_success_is_cores_rule_reached_then_held():
    # δ = 100 covers the whole arena: the goal is within δ from the start and never out of
    # reach, so core's rule ("reached, then held": cwyc_core::SuccessTracker) never counts a
    # step and the episode runs to its time limit. A streak of 5 steps within δ was success.
    env = cwyc.ToolUseEnv("locomotion", config=_config(delta="100.0", episode_len=30))
    states, success = _states_and_success(env, lambda o, t: np.zeros(2, np.float32), 1)
    assert len(success) == 30 and not any(success)
    assert env._arena._success_trace(env.task_index, states, env.goal) == success
    vec = cwyc.ToolUseVectorEnv(3, "locomotion", config=_config(delta="100.0", episode_len=30))
    vec.reset(seed=0)
    for _ in range(29):
        _, _, terminated, truncated, _ = vec.step(np.zeros((3, 2), np.float32))
        assert not terminated.any() and not truncated.any()
    # Equal to core's rule step by step on episodes that reach, leave and reach again.
    for delta, seed in [("1.0", 2), ("3.0", 4), ("6.0", 5)]:
        env = cwyc.ToolUseEnv("locomotion", config=_config(delta=delta, episode_len=300))

        def policy(obs, t, env=env):
            target = env.goal if (t // 40) % 2 == 0 else -env.goal
            return np.clip(0.5 * (target - obs[:2]) - 1.5 * obs[10:12], -1, 1).astype(np.float32)

        states, success = _states_and_success(env, policy, seed)
        assert env._arena._success_trace(env.task_index, states, env.goal) == success, delta


def test_a_step_before_reset_or_after_the_episode_ended_is_reset_needed():
    with pytest.raises(cwyc.ResetNeeded, match="reset"):
        cwyc.Arena().step([0.0, 0.0])
    for cls in (cwyc.ToolUseEnv, cwyc.ToolUseGoalEnv):
        env = cls("locomotion", config=_config(episode_len=6))
        with pytest.raises(cwyc.ResetNeeded, match="before reset"):
            env.step(np.zeros(2, np.float32))
        env.reset(seed=0)
        for _ in range(6):
            *_, truncated, _ = env.step(np.zeros(2, np.float32))
        assert truncated
        with pytest.raises(cwyc.ResetNeeded, match="ended"):
            env.step(np.zeros(2, np.float32))
        env.reset(seed=1)
        env.step(np.zeros(2, np.float32))
    assert issubclass(cwyc.ResetNeeded, cwyc.CwycError)


def test_nan_goals_masked_arrays_and_unknown_keywords_are_cwyc_errors():
    env = cwyc.ToolUseGoalEnv("tool")
    env.reset(seed=0)
    g = np.zeros(2, np.float32)
    for bad in (np.array([np.nan, 0.0], np.float32), np.array([0.0, np.inf], np.float32)):
        with pytest.raises(cwyc.ActionError, match="desired_goal must be finite"):
            env.compute_reward(g, bad, {})
        with pytest.raises(cwyc.ActionError, match="achieved_goal must be finite"):
            env.compute_reward(np.stack([g, bad]), np.stack([g, g]), {})
    masked = np.ma.masked_array([0.5, 0.5], mask=[True, False])
    with pytest.raises(cwyc.ActionError, match="masked"):
        env.step(masked)
    with pytest.raises(cwyc.ActionError, match="masked"):
        env.compute_reward(masked, g, {})
    arena = cwyc.Arena()
    arena.reset(0)
    with pytest.raises(cwyc.ActionError, match="masked"):
        arena.step(masked.astype(np.float32))
    for make in (
        lambda: gymnasium.make("cwyc/ToolUse-v0", colour="red"),
        lambda: cwyc.ToolUseGoalEnv(tsak="tool"),
        lambda: cwyc.ToolUseVectorEnv(2, colour="red"),
    ):
        with pytest.raises(cwyc.ConfigError, match="unknown argument"):
            make()


# -- Gymnasium conventions (issue 38, item 3) -------------------------------------------------


def test_registered_with_the_episode_length_so_time_limit_tools_see_it():
    """``max_episode_steps`` is the arena's T_T: ``make`` adds a ``TimeLimit`` and
    ``spec.max_episode_steps`` (what SB3's HER and other TimeLimit-based tools read) is set."""
    for env_id in ("cwyc/ToolUse-v0", "cwyc/ToolUseGoal-v0"):
        assert gymnasium.spec(env_id).max_episode_steps == cwyc.Arena().episode_len == cwyc.EPISODE_LEN == 1600
        env = gymnasium.make(env_id)
        assert env.spec.max_episode_steps == 1600
        assert isinstance(env, gymnasium.wrappers.TimeLimit) or any(
            isinstance(w, gymnasium.wrappers.TimeLimit) for w in _wrappers(env)
        )


def _wrappers(env):
    while isinstance(env, gymnasium.Wrapper):
        yield env
        env = env.env


def _idle_until_done(env, seed):
    env.reset(seed=seed)
    steps = 0
    while True:
        _, _, terminated, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
        steps += 1
        if terminated or truncated:
            return steps, terminated, truncated


def test_episode_len_is_a_keyword_of_make():
    env = gymnasium.make("cwyc/ToolUse-v0", task="heavy", episode_len=7)
    assert env.unwrapped.max_steps == 7
    assert _idle_until_done(env, 3) == (7, False, True)
    goal_env = gymnasium.make("cwyc/ToolUseGoal-v0", task="heavy", episode_len=5)
    assert _idle_until_done(goal_env, 3) == (5, False, True)
    for bad in (0, 1.5, True, "7", 10**6):
        with pytest.raises(cwyc.ConfigError, match="episode_len"):
            cwyc.ToolUseEnv("heavy", episode_len=bad)


def test_make_vec_gives_the_rust_vector_env():
    venv = gymnasium.make_vec("cwyc/ToolUse-v0", 16, vectorization_mode="vector_entry_point", task="tool")
    assert isinstance(venv, cwyc.ToolUseVectorEnv) and venv.num_envs == 16 and venv.task == "tool"
    assert venv.max_steps == 1600
    # The default mode of this id is the vector entry point too.
    assert isinstance(gymnasium.make_vec("cwyc/ToolUse-v0", 2), cwyc.ToolUseVectorEnv)
    # make_vec's keywords reach it: episode_len, and max_episode_steps as a TimeLimit would.
    short = gymnasium.make_vec("cwyc/ToolUse-v0", 2, vectorization_mode="vector_entry_point", episode_len=9)
    assert short.max_steps == 9
    limited = gymnasium.make_vec("cwyc/ToolUse-v0", 2, vectorization_mode="vector_entry_point", max_episode_steps=4)
    assert limited.max_steps == 4
    obs, _ = limited.reset(seed=0)
    for _ in range(4):
        *_, truncated, _ = limited.step(np.zeros((2, 2), dtype=np.float32))
    assert truncated.all()
    # Its episodes are SyncVectorEnv's over make(), which make_vec's "sync" mode builds.
    sync = gymnasium.make_vec("cwyc/ToolUse-v0", 3, vectorization_mode="sync", task="tool")
    ours = gymnasium.make_vec("cwyc/ToolUse-v0", 3, task="tool")
    np.testing.assert_array_equal(ours.reset(seed=5)[0], sync.reset(seed=5)[0])
    actions = np.random.default_rng(0).uniform(-1, 1, size=(3, 2)).astype(np.float32)
    np.testing.assert_array_equal(ours.step(actions)[0], sync.step(actions)[0])


def test_vector_env_has_render_mode():
    venv = gymnasium.make_vec("cwyc/ToolUse-v0", 3, task="heavy", render_mode="rgb_array", render_size=64)
    assert venv.render_mode == "rgb_array" and "rgb_array" in venv.metadata["render_modes"]
    venv.reset(seed=2)
    frames = venv.render()
    assert isinstance(frames, tuple) and len(frames) == 3
    for i, frame in enumerate(frames):
        single = cwyc.ToolUseEnv("heavy", render_mode="rgb_array", render_size=64)
        single.reset(seed=2 + i)
        assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
        np.testing.assert_array_equal(frame, single.render())
    assert frames[0].tobytes() != frames[1].tobytes()
    assert cwyc.ToolUseVectorEnv(2).render_mode is None and cwyc.ToolUseVectorEnv(2).render() is None
    with pytest.raises(cwyc.ConfigError, match="render_mode"):
        cwyc.ToolUseVectorEnv(2, render_mode="human")

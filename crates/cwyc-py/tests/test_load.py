"""cwyc.load: a trained agent acting in an environment you step. Acting from a loaded
checkpoint reproduces cwyc.evaluate's episodes (on the arena and on your own environment), the
episode semantics of reset/act, one task's policy, and the errors."""

from __future__ import annotations

import statistics

import gymnasium as gym
import numpy as np
import pytest

import cwyc
from test_own_env import GOALS, NAMES, SMALL, PointMass

EPISODES = 4


def point_mass_with_goals():
    """The point-mass world with its goals in reset's info (an importable factory)."""
    return PointMass(goals_in_info=True)


def play_arena(agent, arena, task, episode, deterministic=True, check_policy=False):
    """Plays cwyc.evaluate's episode `episode` of `task`; returns what evaluate tallies."""
    obs = arena.reset(agent.eval_seed(task, episode))
    agent.reset(task, goal=arena.goal(task), eval_episode=episode)
    return _play(agent, obs, arena.step, deterministic, check_policy)


def _play(agent, obs, step, deterministic, check_policy=False):
    starts, errors = [], []
    position = None
    while True:
        action = agent.act(obs, deterministic=deterministic)
        if check_policy and deterministic:
            # The hierarchy's action is its active task's policy towards its current goal.
            same = agent.policy(agent.subtask).predict(obs, agent.goal)
            np.testing.assert_array_equal(action, same)
        chain = agent.chain
        pos = sum(s is not None for s in agent.solved_at)
        if pos != position and pos < len(chain) - 1 and not agent.done:
            # A link's segment starts: G's subgoal against the ideal one (the next task's
            # coordinates now), as evaluate's median_subgoal_error.
            nxt = agent.task_specs[agent.task_index(chain[pos + 1])]["goal_indices"]
            ideal = np.asarray(obs, dtype=np.float32)[nxt]
            errors.append((pos, float(np.linalg.norm(ideal - agent.goal))))
            position = pos
        starts.append(pos)
        if agent.done:
            break
        obs = step(action)
    return {
        "chain": agent.chain,
        "solved_at": agent.solved_at,
        "steps": agent.steps,
        "success": agent.solved,
        "errors": errors,
    }


def tallies(episodes):
    """evaluate's per-task numbers from played episodes (as eval.rs's task_eval)."""
    solved = [e["steps"] for e in episodes if e["success"]]
    chains = {}
    links = {}
    for e in episodes:
        label = " -> ".join(e["chain"])
        chains[label] = chains.get(label, 0) + 1
        start = 0
        errors = dict(e["errors"])
        for m in range(len(e["chain"]) - 1):
            key = (e["chain"][m], e["chain"][m + 1])
            link = links.setdefault(key, {"reached": 0, "steps": [], "errors": []})
            link["reached"] += 1
            if m in errors:
                link["errors"].append(errors[m])
            t = e["solved_at"][m]
            if t is None:
                break
            link["steps"].append(t + 1 - start)
            start = t + 1
    return {
        "success": len(solved) / len(episodes),
        "mean_steps_when_solved": sum(solved) / len(solved) if solved else None,
        "chains": chains,
        "links": links,
    }


def assert_same_as_evaluate(report, played):
    for task, eps in played.items():
        mine, theirs = tallies(eps), report["tasks"][task]
        assert mine["success"] == theirs["success"], task
        assert mine["mean_steps_when_solved"] == theirs["mean_steps_when_solved"], task
        assert mine["chains"] == theirs["chains"], task
        assert len(mine["links"]) == len(theirs["links"]), task
        for link in theirs["links"]:
            m = mine["links"][(link["from"], link["to"])]
            assert m["reached"] == link["reached"], (task, link)
            assert len(m["steps"]) == link["handed_over"], (task, link)
            median = statistics.median(m["steps"]) if m["steps"] else None
            assert median == link["median_steps"], (task, link)
            error = statistics.median(m["errors"]) if m["errors"] else None
            assert error == pytest.approx(link["median_subgoal_error"], rel=1e-6), (task, link)


@pytest.mark.parametrize("deterministic", [True, False])
def test_acting_from_a_loaded_checkpoint_reproduces_evaluate(tiny_run, deterministic):
    run_dir, summary = tiny_run
    agent = cwyc.load(run_dir)
    assert agent.env_steps == summary["env_steps"] and agent.world == "arena"
    assert agent.tasks == ("locomotion", "tool", "heavy", "unreliable", "random")
    arena = agent.arena()
    assert arena.episode_len == agent.episode_len == 200
    played = {
        t: [play_arena(agent, arena, t, e, deterministic, check_policy=True) for e in range(EPISODES)]
        for t in agent.tasks
    }
    report = cwyc.evaluate(run_dir, episodes=EPISODES, stochastic=not deterministic, threads=2)
    assert report["checkpoint"] == agent.checkpoint
    assert_same_as_evaluate(report, played)
    # The planner's draws and the hand-over machinery are exercised: chains with subtasks.
    assert any(len(e["chain"]) > 1 for eps in played.values() for e in eps)


def test_another_seed_and_checkpoint_are_evaluates_too(tiny_run):
    run_dir, _ = tiny_run
    agent = cwyc.load(run_dir, seed=5)
    assert agent.seed == 5
    arena = agent.arena()
    played = {t: [play_arena(agent, arena, t, e) for e in range(2)] for t in ("locomotion", "tool")}
    report = cwyc.evaluate(run_dir, episodes=2, seed=5, threads=2)
    assert_same_as_evaluate(report, played)
    # The oldest checkpoint the run kept, by its cycle number, name and path.
    name = sorted(p.name for p in (run_dir / "checkpoints").iterdir() if p.name.startswith("cycle-"))[0]
    cycle = int(name.split("-")[1])
    first = cwyc.load(run_dir, checkpoint=cycle)
    assert first.checkpoint.endswith(name)
    assert first.env_steps < agent.env_steps
    for given in [name, run_dir / "checkpoints" / name]:
        assert cwyc.load(run_dir, checkpoint=given).checkpoint == first.checkpoint
    played = {"heavy": [play_arena(first, arena, "heavy", e) for e in range(2)]}
    assert_same_as_evaluate(cwyc.evaluate(run_dir, episodes=2, checkpoint=cycle, threads=2), played)


def test_episodes_start_with_reset_or_a_new_task_and_keep_their_goal(tiny_run):
    run_dir, _ = tiny_run
    agent = cwyc.load(run_dir)
    arena = agent.arena()
    obs = arena.reset(3)
    with pytest.raises(cwyc.ResetNeeded, match="pass task="):
        agent.act(obs)
    with pytest.raises(cwyc.ConfigError, match="needs its goal"):
        agent.act(obs, task="heavy")
    goal = arena.goal("heavy")
    agent.reset("heavy", goal=goal, seed=11)
    assert agent.task == "heavy" and agent.chain is None and agent.goal is None
    a0 = agent.act(obs)
    assert a0.dtype == np.float32 and a0.shape == (2,)
    assert agent.chain[-1] == "heavy" and agent.subtask in agent.chain and agent.goal is not None
    assert agent.steps == 0 and not agent.done
    obs = arena.step(a0)
    agent.act(obs, goal=goal)  # the same goal again is fine
    assert agent.steps == 1
    with pytest.raises(cwyc.ConfigError, match="differs from this episode's goal"):
        agent.act(obs, goal=goal + 1.0)
    # The [s, g] observation carries the goal: a new task starts a new episode.
    sg = np.concatenate([obs, arena.goal("tool")])
    agent.act(sg, task="tool")
    assert agent.task == "tool" and agent.steps == 0
    np.testing.assert_array_equal(agent._episode()["final_goal"], arena.goal("tool"))
    # The dict observation of ToolUseGoalEnv too; an episode's stream from seed= repeats.
    actions = []
    for _ in range(2):
        agent.reset("tool", seed=11)
        actions.append(agent.act({"observation": obs, "desired_goal": arena.goal("tool")}))
        actions.append(agent.act(arena.observation(), deterministic=False))
    np.testing.assert_array_equal(actions[0], actions[2])
    np.testing.assert_array_equal(actions[1], actions[3])
    agent.reset()
    assert agent.task is None and not agent.done and agent.solved_at == ()
    # Default streams: two loads that start their episodes the same way act the same way.
    one, other = cwyc.load(run_dir), cwyc.load(run_dir)
    o = arena.observation()
    samples = []
    for a in (one, other):
        a.reset("locomotion", goal=arena.goal("locomotion"))
        first = a.act(o, deterministic=False)
        a.reset("locomotion", goal=arena.goal("locomotion"))
        samples.append((first, a.act(o, deterministic=False)))
    np.testing.assert_array_equal(samples[0][0], samples[1][0])
    np.testing.assert_array_equal(samples[0][1], samples[1][1])
    assert not np.array_equal(samples[0][0], samples[0][1]), "each episode has its own stream"


def test_a_gymnasium_env_of_the_runs_arena_can_be_played(tiny_run):
    run_dir, _ = tiny_run
    agent = cwyc.load(run_dir)
    env = cwyc.ToolUseEnv(task="tool", config=agent.env_config, episode_len=30)
    obs, _ = env.reset(seed=2)
    terminated = truncated = False
    n = 0
    while not (terminated or truncated):
        obs, _, terminated, truncated, _ = env.step(agent.act(obs, task="tool"))
        n += 1
    assert agent.steps == n - 1 and agent.task == "tool"
    # The next episode of the same task: its goal tells a forgotten reset.
    obs, _ = env.reset(seed=3)
    with pytest.raises(cwyc.ConfigError, match="call agent.reset"):
        agent.act(obs, task="tool")
    agent.reset()
    agent.act(obs, task="tool")
    assert agent.steps == 0


def test_one_tasks_policy(tiny_run):
    run_dir, _ = tiny_run
    agent = cwyc.load(run_dir)
    arena = agent.arena()
    obs = arena.reset(4)
    p = agent.policy("tool")
    assert p.task == "tool" and p.goal_coordinates == ("tool.x", "tool.y") and p.goal_dim == 2
    goal = np.array([1.0, -2.0], np.float32)
    mode = p.predict(obs, goal)
    assert mode.shape == (2,) and mode.dtype == np.float32
    np.testing.assert_array_equal(mode, p.predict(obs, goal, deterministic=True))
    batch = p.predict(np.stack([obs, obs * 0.5]), goal)
    assert batch.shape == (2, 2)
    np.testing.assert_array_equal(batch[0], mode)
    assert not np.array_equal(batch[1], mode)
    np.testing.assert_array_equal(p.predict(obs, np.stack([goal, goal])), np.stack([mode, mode]))
    s1 = p.predict(obs, goal, deterministic=False, seed=3)
    np.testing.assert_array_equal(s1, p.predict(obs, goal, deterministic=False, seed=3))
    assert not np.array_equal(s1, mode)
    u1, u2 = (p.predict(obs, goal, deterministic=False) for _ in range(2))
    assert not np.array_equal(u1, u2), "the task's stream goes on"
    assert not np.array_equal(agent.policy("heavy").predict(obs, goal), mode)
    assert agent.policy(1).task == "tool"
    with pytest.raises(cwyc.ConfigError, match="2-d goals"):
        p.predict(obs, [1.0, 2.0, 3.0])
    with pytest.raises(cwyc.ConfigError, match=r"obs: shape \(16,\)"):
        p.predict(obs[:3], goal)
    with pytest.raises(cwyc.ConfigError, match="rows"):
        p.predict(np.stack([obs] * 3), np.stack([goal] * 2))
    with pytest.raises(cwyc.ConfigError, match="goal\\[0\\] is NaN"):
        p.predict(obs, [np.nan, 0.0])
    with pytest.raises(cwyc.ConfigError, match="known: locomotion, tool"):
        agent.policy("hammer")


def test_bad_arguments_raise_the_wheels_errors(tiny_run, tmp_path):
    run_dir, _ = tiny_run
    with pytest.raises(cwyc.RunDirError, match="does not exist"):
        cwyc.load(tmp_path / "nothing")
    with pytest.raises(cwyc.RunDirError, match="does not exist"):
        cwyc.load(tmp_path / "nothing", checkpoint=1)
    (tmp_path / "empty").mkdir()
    with pytest.raises(cwyc.RunDirError):
        cwyc.load(tmp_path / "empty")
    with pytest.raises(cwyc.RunDirError, match="no checkpoint 99"):
        cwyc.load(run_dir, checkpoint=99)
    with pytest.raises(cwyc.ConfigError, match="only for a run on your own environment"):
        cwyc.load(run_dir, env=PointMass())
    with pytest.raises(cwyc.ConfigError, match="seed"):
        cwyc.load(run_dir, seed=-1)
    with pytest.raises(cwyc.ConfigError, match="run_dir"):
        cwyc.load(3)
    agent = cwyc.load(run_dir)
    arena = agent.arena()
    obs = arena.reset(0)
    goal = arena.goal("heavy")
    with pytest.raises(cwyc.ConfigError, match="unknown task 'hammer'"):
        agent.act(obs, task="hammer", goal=goal)
    with pytest.raises(cwyc.ConfigError, match="task"):
        agent.reset(7)
    with pytest.raises(cwyc.ConfigError, match="task"):
        agent.reset(True)
    agent.reset("heavy", goal=goal)
    with pytest.raises(cwyc.ConfigError, match=r"observes 16 coordinates.*got shape \(3,\)"):
        agent.act(obs[:3])
    bad = obs.copy()
    bad[4] = np.nan
    with pytest.raises(cwyc.ConfigError, match=r"obs\[4\] is NaN"):
        agent.act(bad)
    with pytest.raises(cwyc.ConfigError, match="real numbers"):
        agent.act(obs.astype(bool))
    with pytest.raises(cwyc.ConfigError, match="masked"):
        agent.act(np.ma.masked_array(obs))
    with pytest.raises(cwyc.ConfigError, match="deterministic must be a bool"):
        agent.act(obs, deterministic=1)
    with pytest.raises(cwyc.ConfigError, match="2-d goal"):
        agent.reset("heavy", goal=[1.0])
    with pytest.raises(cwyc.ConfigError, match="give one"):
        agent.reset("heavy", seed=1, eval_episode=1)
    with pytest.raises(cwyc.ConfigError, match="desired_goal"):
        agent.act({"observation": obs})
    # A refused act starts nothing; the episode is still due.
    assert agent.task == "heavy" and agent.chain is None
    agent.act(obs)
    assert agent.chain is not None and agent.steps == 0
    # Nor does it end the running one: a new task without its goal is refused first.
    with pytest.raises(cwyc.ConfigError, match="needs its goal"):
        agent.act(obs, task="tool")
    assert agent.task == "heavy" and agent.chain is not None
    agent.act(obs)
    assert agent.steps == 1


def test_a_run_on_your_own_environment_acts_and_reproduces_evaluate(tmp_path):
    d = tmp_path / "run"
    cwyc.train(
        env=point_mass_with_goals, goal_spaces=GOALS, coordinate_names=NAMES, delta=0.15,
        hold_steps=2, episode_len=25, steps=1500, seed=3, threads=2, run_dir=d,
        overrides={**SMALL, "agent.sac.train_iterations": 10},
    )
    agent = cwyc.load(d)  # the action space from the factory config.toml names
    assert agent.world == "python" and agent.env_config is None
    assert agent.coordinate_names == tuple(NAMES) and agent.tasks == ("reach", "push")
    with pytest.raises(cwyc.ConfigError, match="not the arena"):
        agent.arena()
    env = point_mass_with_goals()
    played = {}
    for task in agent.tasks:
        played[task] = []
        for e in range(6):
            obs, info = env.reset(seed=agent.eval_seed(task, e))
            agent.reset(task, goal=info["goals"][task], eval_episode=e)
            played[task].append(_play(agent, obs, lambda a: env.step(a)[0], True))
    # Actions reach the env mapped from [-1, 1] onto its box [-2, 2], as in training.
    assert env.actions and all(a.dtype == np.float32 and a.shape == (2,) for a in env.actions)
    state, goal = np.array([0.1, -0.2, 0.3, 0.4], np.float32), [0.5, 0.5]
    raw = agent._actor.predict(0, [state.tolist()], [goal], True)[0]
    np.testing.assert_allclose(agent.policy("reach").predict(state, goal), 2.0 * np.asarray(raw), rtol=1e-6)
    assert_same_as_evaluate(cwyc.evaluate(d, episodes=6, threads=2), played)
    assert any(e["success"] for e in played["reach"]), "some reach episode is solved"
    p = agent.policy("reach").predict(np.zeros(4), [0.5, 0.5])
    assert p.shape == (2,) and np.all(np.abs(p) <= 2.0)


def test_a_run_on_an_instance_needs_env_again(tmp_path):
    d = tmp_path / "run"
    cwyc.train(
        env=PointMass(), goal_spaces=GOALS, coordinate_names=NAMES, delta=0.15, episode_len=25,
        steps=100, seed=3, threads=1, run_dir=d, overrides=SMALL,
    )
    with pytest.raises(cwyc.ConfigError, match="give env="):
        cwyc.load(d)
    agent = cwyc.load(d, env=PointMass())
    assert agent.tasks == ("reach", "push")

    class Wide(PointMass):
        action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)

    with pytest.raises(cwyc.RunDirError, match="not the run's environment"):
        cwyc.load(d, env=Wide())

"""CWYC on your own environment: a Gymnasium env trained through the agent's cycle."""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest

import cwyc
from cwyc.training import _GymAdapter

NAMES = ["agent.x", "agent.y", "box.x", "box.y"]
GOALS = {"reach": ["agent.x", "agent.y"], "push": ["box.x", "box.y"]}
SMALL = {
    "agent.rollouts": 4,
    "agent.goal_margin": 0.05,
    "agent.sac.hidden": [64, 64],
    "agent.sac.train_iterations": 40,
    "agent.sac.batch_size": 128,
    "agent.forward_model.iterations": 20,
    "agent.forward_model.hidden": [32],
    "agent.goal_proposal.iterations": 10,
}


class PointMass(gym.Env):
    """A point agent in [-1, 1]² that pushes a box along when it touches it (the first version of
    the point-mass world of core's `tests/worlds`: contact judged at the step's end, which core's
    world now judges at its start). No reward, no episode end."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    action_space = gym.spaces.Box(-2.0, 2.0, (2,), np.float32)

    def __init__(self, goals_in_info: bool = False) -> None:
        self.goals_in_info = goals_in_info
        self.obs = np.zeros(4, np.float32)
        self.actions: list[np.ndarray] = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.obs = self.np_random.uniform(-0.8, 0.8, 4).astype(np.float32)
        info = {"goals": {"reach": [0.5, -0.5], "push": [0.0, 0.25]}} if self.goals_in_info else {}
        return self.obs.copy(), info

    def step(self, action):
        self.actions.append(np.asarray(action))
        d = 0.075 * np.clip(np.asarray(action, np.float32), -2.0, 2.0)
        new = np.clip(self.obs[:2] + d, -1.0, 1.0)
        if np.linalg.norm(new - self.obs[2:]) <= 0.15:
            self.obs[2:] = np.clip(self.obs[2:] + (new - self.obs[:2]), -1.0, 1.0)
        self.obs[:2] = new
        return self.obs.copy(), 0.0, False, False, {}


def train(steps, run_dir, **kw):
    args = dict(
        env=PointMass,
        goal_spaces=GOALS,
        coordinate_names=NAMES,
        delta=0.15,
        hold_steps=2,
        episode_len=25,
        steps=steps,
        seed=3,
        overrides=SMALL,
        threads=2,
        run_dir=run_dir,
    )
    args.update(kw)
    return cwyc.train(**args)


def reproducible(run_dir):
    """Every topic of a run's log but the wall-clock `/timing`, as plain rows."""
    log = cwyc.read_log(os.path.join(run_dir, "log.mcap"))
    return {
        t: log[t].to_dict("records")
        for t in ("competence", "allocation", "planner", "rollouts", "surprise", "losses")
    }


def test_the_agent_learns_to_reach_in_a_gymnasium_env_with_the_run_tooling(tmp_path):
    seen = []
    d = tmp_path / "run"
    result = train(6_000, d, callback=seen.append)
    assert result["env_steps"] >= 6_000 and result["finished"]
    assert [s["cycle"] for s in seen] == list(range(1, result["cycles"] + 1))
    assert result["world"] == "python" and result["max_competence"] is None
    assert set(result["final_competence"]) == {"reach", "push"}
    # The reach task is learned (measured: 0.8 after ≈ 2900 steps; in core's Rust world after ≈ 4200).
    assert result["final_competence"]["reach"] >= 0.8, seen[-1]
    # The same run directory as the arena's: config, log, checkpoints, summary.
    assert sorted(p.name for p in d.iterdir() if not p.name.startswith(".")) == [
        "checkpoints", "config.toml", "log.mcap", "summary.json"
    ]
    config = (d / "config.toml").read_text()
    assert 'world = "python"' in config and 'factory = "test_own_env:PointMass"' in config
    log = cwyc.read_log(d / "log.mcap")
    assert log.complete and log.meta["world"] == "python"
    assert log.meta["coordinates"] == NAMES
    assert list(log["competence"]["cycle"]) == [s["cycle"] for s in seen]
    assert log["competence"]["reach"].iloc[-1] == seen[-1]["competence"]["reach"]
    # Evaluation re-makes the environment from the factory config.toml names.
    report = cwyc.evaluate(d, episodes=10)
    assert set(report["tasks"]) == {"reach", "push"} and report["env_steps"] == result["env_steps"]
    assert report["tasks"]["reach"]["success"] >= 0.5, report["tasks"]["reach"]
    with pytest.raises(cwyc.ConfigError, match="scripted controller"):
        cwyc.evaluate(d, policy="scripted")
    # The figures read the run as they read an arena's (no maps: the world is not the arena).
    from cwyc.figures import make_figures

    drawn = make_figures([str(d)], str(tmp_path / "figures"))
    assert {"competence", "allocation", "planner"} <= set(drawn), drawn
    assert all(os.path.getsize(f) > 0 for f in drawn.values())


def test_same_seed_same_log_on_any_thread_count(tmp_path):
    a = train(400, tmp_path / "a", threads=1)
    b = train(400, tmp_path / "b", threads=2)
    assert reproducible(tmp_path / "a") == reproducible(tmp_path / "b")
    for k in ("cycles", "env_steps", "final_competence", "best_competence"):
        assert a[k] == b[k]
    train(400, tmp_path / "c", seed=4)
    assert reproducible(tmp_path / "c") != reproducible(tmp_path / "a")


def test_an_interrupted_run_resumes_exactly_from_its_factory(tmp_path):
    whole = tmp_path / "whole"
    train(600, whole, overrides={**SMALL, "run.checkpoint_every": 3})
    part = tmp_path / "part"
    first = train(600, part, overrides={**SMALL, "run.checkpoint_every": 3}, max_cycles=4)
    assert not first["finished"]
    # Only the run directory: the environment is re-made from `test_own_env:PointMass`.
    rest = cwyc.train(run_dir=part, resume="required", threads=1)
    assert rest["finished"] and rest["world"] == "python"
    assert reproducible(part) == reproducible(whole)
    # A changed environment is another run's, not silently a different one.
    with pytest.raises(cwyc.RunDirError, match="another config"):
        train(900, part, resume="auto", delta=0.2)


def test_an_instance_is_copied_for_each_rollout_and_must_be_given_again(tmp_path):
    env = PointMass()
    d = tmp_path / "run"
    result = train(200, d, env=env, overrides={**SMALL, "run.checkpoint_every": 1})
    assert result["env_steps"] >= 200
    # The instance itself ran one of the rollouts.
    assert env.actions
    assert "factory" not in (d / "config.toml").read_text()
    with pytest.raises(cwyc.ConfigError, match="give env= again"):
        cwyc.train(run_dir=d, resume="auto", steps=400)
    with pytest.raises(cwyc.ConfigError, match="give env= again"):
        cwyc.evaluate(d, episodes=2)
    assert cwyc.evaluate(d, episodes=2, env=PointMass())["tasks"]["reach"]["episodes"] == 2
    resumed = train(400, d, env=PointMass(), resume="auto")
    assert resumed["env_steps"] >= 400


def test_a_factory_given_by_name(tmp_path):
    result = train(100, tmp_path / "run", env="test_own_env:PointMass")
    assert result["env_steps"] >= 100
    with pytest.raises(cwyc.ConfigError, match="cannot import"):
        train(100, tmp_path / "x", env="no_such_module_here:Env")


def test_actions_are_mapped_onto_the_action_box_and_goals_come_from_info():
    env = PointMass(goals_in_info=True)
    adapter = _GymAdapter(env, [("reach", [0, 1]), ("push", [2, 3])], episode_len=25)
    obs, goals = adapter.reset(7)
    assert len(obs) == 4 and goals == [0.5, -0.5, 0.0, 0.25]
    adapter.step([1.0, -1.0])
    assert env.actions[-1].tolist() == [2.0, -2.0]
    adapter.step([0.0, 0.5])
    assert env.actions[-1].tolist() == [0.0, 1.0]
    # Without info goals they are drawn in the box, from the seed.
    plain = _GymAdapter(PointMass(), [("reach", [0, 1])], episode_len=25)
    g1, g2 = plain.reset(7)[1], plain.reset(7)[1]
    assert g1 == g2 and all(-1.0 <= x <= 1.0 for x in g1)


class Boom(RuntimeError):
    pass


class Exploding(PointMass):
    def step(self, action):
        raise Boom("the motor caught fire")


class Ending(PointMass):
    def step(self, action):
        obs, r, _, trunc, info = super().step(action)
        return obs, r, len(self.actions) >= 3, trunc, info


class NaNs(PointMass):
    def step(self, action):
        obs, *rest = super().step(action)
        if len(self.actions) == 7:
            obs[1] = np.nan
        return (obs, *rest)


def test_errors_name_what_is_wrong(tmp_path):
    d = tmp_path / "run"
    with pytest.raises(Boom, match="caught fire"):
        train(100, d, env=Exploding)
    with pytest.raises(cwyc.ConfigError, match="ended its episode after 3 steps"):
        train(100, tmp_path / "a", env=Ending)
    with pytest.raises(cwyc.TrainingError, match="non-finite value in observation"):
        train(100, tmp_path / "b", env=NaNs)
    with pytest.raises(cwyc.ConfigError, match="goal_spaces: required"):
        train(100, d, goal_spaces=None)
    with pytest.raises(cwyc.ConfigError, match="unknown coordinate 'box.z'"):
        train(100, d, goal_spaces={"push": ["box.x", "box.z"]})
    with pytest.raises(cwyc.ConfigError, match="delta"):
        train(100, d, delta=-1.0)
    with pytest.raises(cwyc.ConfigError, match="steps: required"):
        train(None, tmp_path / "fresh")
    with pytest.raises(cwyc.ConfigError, match="not from `env.\\*` keys"):
        train(100, d, overrides={"env.episode_len": 10})
    # A rejected call leaves no run directory behind.
    assert not (tmp_path / "fresh").exists()
    with pytest.raises(cwyc.ConfigError, match="goal_spaces: only with your own environment"):
        cwyc.train("cwyc", goal_spaces=GOALS)
    with pytest.raises(cwyc.ConfigError, match="action space must be bounded"):

        class Unbounded(PointMass):
            action_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)

        train(100, d, env=Unbounded)


# -- own worlds, friendlier (issue 38, item 4) ------------------------------------------------


def test_a_gymnasium_id_trains_resumes_and_evaluates(tmp_path):
    """``env="Pendulum-v1"`` is made with ``gymnasium.make``; ``episode_len`` comes from its
    ``TimeLimit`` (200); resume and evaluate re-make it from the id in ``config.toml``."""
    d = tmp_path / "pendulum"
    kw = dict(goal_spaces={"upright": ["cos", "sin"]}, coordinate_names=["cos", "sin", "thetadot"], delta=0.2)
    first = cwyc.train(env="Pendulum-v1", steps=800, seed=1, overrides=SMALL, threads=2, run_dir=d, **kw)
    assert first["world"] == "python" and first["finished"] and first["env_steps"] >= 800
    config = (d / "config.toml").read_text()
    assert 'factory = "Pendulum-v1"' in config and "episode_len = 200" in config
    assert list(first["planner"]) == ["upright"] and list(first["planner"]["upright"]) == ["start", "upright"]
    resumed = cwyc.train(run_dir=d, resume="auto", steps=1600)
    assert resumed["env_steps"] >= 1600 and resumed["cycles"] > first["cycles"]
    report = cwyc.evaluate(d, episodes=2)
    assert set(report["tasks"]) == {"upright"} and report["env_steps"] == resumed["env_steps"]
    # An older checkpoint and another seed, on your own environment too.
    older = cwyc.evaluate(d, episodes=2, checkpoint=first["cycles"], seed=5)
    assert older["env_steps"] == first["env_steps"] and older["checkpoint"].endswith(f"cycle-{first['cycles']:08d}")
    # An id is not an arena preset for the arena's functions, and an unknown name says what env takes.
    with pytest.raises(cwyc.ConfigError, match="Gymnasium id"):
        cwyc.resolve_config(env="Pendulum-v1")
    with pytest.raises(cwyc.ConfigError, match="nor a registered Gymnasium id"):
        cwyc.train(env="Pendulum-v9", steps=10, run_dir=tmp_path / "x")


def test_episode_len_is_read_from_a_time_limit_wrapper(tmp_path):
    """An instance wrapped in ``TimeLimit`` by hand has no spec: its limit is the episode length."""
    env = gym.wrappers.TimeLimit(PointMass(), max_episode_steps=25)
    assert env.spec is None
    args = dict(goal_spaces=GOALS, coordinate_names=NAMES, delta=0.15, steps=100, seed=3, overrides=SMALL, threads=1)
    cwyc.train(env=env, run_dir=tmp_path / "wrapped", **args)
    assert "episode_len = 25" in (tmp_path / "wrapped" / "config.toml").read_text()
    # Without a limit anywhere, episode_len is still required, and the message says where it looks.
    with pytest.raises(cwyc.ConfigError, match="TimeLimit"):
        cwyc.train(env=PointMass(), run_dir=tmp_path / "bare", **args)


def test_the_summary_names_the_planners_table_on_your_own_env(tmp_path):
    from cwyc.log import planner_matrix

    result = train(200, tmp_path / "run")
    planner = result["planner"]
    assert list(planner) == ["reach", "push"]
    assert all(list(row) == ["start", "reach", "push"] for row in planner.values())
    log = cwyc.read_log(tmp_path / "run")
    assert planner == planner_matrix(log["planner"]).to_dict(orient="index")

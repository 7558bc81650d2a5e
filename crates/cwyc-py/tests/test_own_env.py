"""CWYC on your own environment: a Gymnasium env trained through the agent's cycle."""

from __future__ import annotations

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
    """A point agent in [-1, 1]² that pushes a box along when it touches it (the world of
    core's `tests/point_mass.rs`). No reward, no episode end."""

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


def train(steps: int, **kw):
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
    )
    args.update(kw)
    return cwyc.train(**args)


def test_the_agent_learns_to_reach_in_a_gymnasium_env():
    seen = []
    result = train(6_000, callback=seen.append)
    assert result["env_steps"] >= 6_000
    assert [s["cycle"] for s in seen] == list(range(1, result["cycles"] + 1))
    assert result["curve"] == seen
    assert set(result["competence"]) == {"reach", "push"}
    # The reach task is learned (measured: 0.8 after ≈ 2900 steps; in core's Rust twin of this world after ≈ 4100).
    assert result["competence"]["reach"] >= 0.8, result["curve"][-1]
    assert "attempts" in result["planner"]


def test_same_seed_same_curve_on_any_thread_count():
    a = train(400, threads=1)
    b = train(400, threads=2)
    assert a == b
    c = train(400, seed=4)
    assert c["curve"] != a["curve"] or c["planner"] != a["planner"]


def test_an_instance_is_copied_for_each_rollout():
    env = PointMass()
    result = train(200, env=env)
    assert result["env_steps"] >= 200
    # The instance itself ran one of the rollouts.
    assert env.actions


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


def test_errors_name_what_is_wrong():
    with pytest.raises(Boom, match="caught fire"):
        train(100, env=Exploding)
    with pytest.raises(cwyc.ConfigError, match="ended its episode after 3 steps"):
        train(100, env=Ending)
    with pytest.raises(cwyc.ConfigError, match="goal_spaces: required"):
        train(100, goal_spaces=None)
    with pytest.raises(cwyc.ConfigError, match="unknown coordinate 'box.z'"):
        train(100, goal_spaces={"push": ["box.x", "box.z"]})
    with pytest.raises(cwyc.ConfigError, match="delta"):
        train(100, delta=-1.0)
    with pytest.raises(cwyc.ConfigError, match="steps: required"):
        train(None)
    with pytest.raises(cwyc.ConfigError, match="run_dir, resume: not available"):
        train(100, run_dir="x", resume="auto")
    with pytest.raises(cwyc.ConfigError, match="only agent"):
        train(100, overrides={"env.episode_len": 10})
    with pytest.raises(cwyc.ConfigError, match="goal_spaces: only with your own environment"):
        cwyc.train("cwyc", goal_spaces=GOALS)
    with pytest.raises(cwyc.ConfigError, match="action space must be bounded"):

        class Unbounded(PointMass):
            action_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)

        train(100, env=Unbounded)

"""cwyc.surprise_score: the agent's surprise against a Python world's own ground-truth events.

The world is core's sticky-key world (``crates/cwyc-core/tests/worlds``) in Python: it records,
per reset seed, the step in which the key attached, and ``surprise_score`` matches those
episodes to the logged rollouts by the episode seed the driver reset them with.

``python test_surprise_score.py OUT.csv [STEPS] [SEED]`` trains it as the learning test does
and writes the per-cycle table (docs/results/hierarchy-worlds/python-sticky-key-seed0.csv).
"""

from __future__ import annotations

import json
import os
import sys

import gymnasium as gym
import numpy as np
import pytest

import cwyc
from cwyc.diagnostics import episode_seeds

NAMES = ["agent.x", "agent.y", "key.x", "key.y"]
GOALS = {"agent": ["agent.x", "agent.y"], "key": ["key.x", "key.y"]}
#: The small SAC of core's hierarchy tests (`small()`): 4 rollouts, 64 × 64, 40 updates of 128.
SMALL = {
    "agent.rollouts": 4,
    "agent.sac.hidden": [64, 64],
    "agent.sac.train_iterations": 40,
    "agent.sac.batch_size": 128,
}
#: Smaller still, for the mechanism tests (seconds).
TINY = {
    "agent.rollouts": 4,
    "agent.sac.hidden": [32, 32],
    "agent.sac.train_iterations": 5,
    "agent.sac.batch_size": 64,
    "agent.forward_model.iterations": 5,
    "agent.goal_proposal.iterations": 5,
}


class StickyKey(gym.Env):
    """An agent in [0, 20]² moving 1.5 per step, and a key that sticks to it (sits on it) for
    the rest of the episode once the agent comes within 1.5 of it; 40-step episodes in
    training. No reward, no episode end.

    Ground truth: ``EVENTS[seed]`` lists the steps of the episode reset with ``seed`` in which
    the key attached (at most one), ``STEPS[seed]`` how many steps that episode took. Both are
    class attributes, shared by every instance ``cwyc.train`` makes (one per rollout)."""

    SIZE, SPEED, CONTACT = 20.0, 1.5, 1.5
    observation_space = gym.spaces.Box(0.0, SIZE, (4,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    EVENTS: dict = {}
    STEPS: dict = {}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        v = self.np_random.uniform(2.0, self.SIZE - 2.0, 8)
        self.obs = v[:4].copy()
        self.held = False
        self.t = 0
        self.seed_ = seed
        StickyKey.EVENTS[seed] = []
        StickyKey.STEPS[seed] = 0
        return self.obs.astype(np.float32), {"goals": {"agent": v[4:6], "key": v[6:8]}}

    def step(self, action):
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        agent = np.clip(self.obs[:2] + self.SPEED * a, 0.0, self.SIZE)
        self.obs[:2] = agent
        if not self.held and np.linalg.norm(agent - self.obs[2:]) <= self.CONTACT:
            self.held = True
            StickyKey.EVENTS[self.seed_].append(self.t)
        if self.held:
            self.obs[2:] = agent
        self.t += 1
        StickyKey.STEPS[self.seed_] = self.t
        return self.obs.astype(np.float32), 0.0, False, False, {}


def train(run_dir, steps, overrides, seed=0, **kw):
    return cwyc.train(
        env=StickyKey,
        goal_spaces=GOALS,
        coordinate_names=NAMES,
        delta=1.0,
        hold_steps=2,
        episode_len=40,
        steps=steps,
        seed=seed,
        overrides=overrides,
        threads=2,
        run_dir=run_dir,
        **kw,
    )


def test_the_worlds_episodes_are_the_logged_rollouts_exactly_also_across_a_resume(tmp_path):
    StickyKey.EVENTS.clear()
    StickyKey.STEPS.clear()
    d = tmp_path / "run"
    first = train(d, 700, TINY, seed=4)
    train(d, 1500, TINY, seed=4, resume="auto")  # a second session, re-made from the factory
    log = cwyc.read_log(d)
    rollouts = log["rollouts"]
    assert log.complete and rollouts["cycle"].iloc[-1] > first["cycles"] >= 2
    seeds = episode_seeds(log.meta["seed"], zip(rollouts["cycle"], rollouts["worker"]))
    # One seed per rollout, each an episode the world played with the logged number of steps,
    # and no other episode was stepped (the probes' and the spaces' resets take no step).
    assert len(set(seeds)) == len(seeds)
    assert [StickyKey.STEPS[s] for s in seeds] == list(rollouts["steps"])
    assert {s for s, n in StickyKey.STEPS.items() if n > 0} == set(seeds)

    score = cwyc.surprise_score(d, "key", StickyKey.EVENTS)
    per = score.per_rollout
    assert score.rollouts == len(rollouts) and list(per["seed"]) == seeds
    assert [list(e) for e in per["event_steps"]] == [StickyKey.EVENTS[s] for s in seeds]
    assert score.events == sum(len(StickyKey.EVENTS[s]) for s in seeds) > 0
    surprise = log["surprise"][log["surprise"]["task"] == "key"]
    logged = {(c, w): s for c, w, s in zip(surprise["cycle"], surprise["worker"], surprise["steps"])}
    assert [logged.get((c, w), ()) for c, w in zip(per["cycle"], per["worker"])] == list(per["flag_steps"])
    assert score.flags == sum(len(s) for s in logged.values()) > 0
    assert 0.0 <= score.recall <= 1.0 and 0.0 <= score.precision <= 1.0
    # The per-cycle table sums to the totals; a later start scores the later cycles only.
    assert list(score.per_cycle["cycle"]) == sorted(set(rollouts["cycle"]))
    for k in ("rollouts", "events", "events_flagged", "flags", "flags_near_event", "flags_after"):
        assert score.per_cycle[k].sum() == getattr(score, k), k
    cut = int(rollouts["env_steps"].iloc[len(rollouts) // 2])
    later = cwyc.surprise_score(d, "key", StickyKey.EVENTS, after_env_steps=cut)
    assert later.rollouts == int((rollouts["env_steps"] > cut).sum()) > 0
    assert later.events == score.per_cycle.loc[score.per_cycle["env_steps"] > cut, "events"].sum()

    # Events of other episodes are refused, naming the rollout.
    with pytest.raises(cwyc.ConfigError, match=r"no entry for the rollout of cycle 1, worker 0 \(reset seed"):
        cwyc.surprise_score(d, "key", {})
    wrong = dict(StickyKey.EVENTS)
    wrong[seeds[0]] = [int(rollouts["steps"].iloc[0])]
    with pytest.raises(cwyc.ConfigError, match="outside the rollout's"):
        cwyc.surprise_score(d, "key", wrong)


def _crafted_log(path, seed=5):
    """A log of two cycles of two rollouts (40 steps each) with hand-set surprise flags."""
    meta = {"version": "test", "preset": "cwyc", "world": "python", "env_preset": "python", "seed": seed,
            "tasks": ["agent", "key"], "coordinates": NAMES, "pairs": [], "max_competence": None,
            "half_size": None, "config": ""}
    messages = [("/meta", 0, meta)]

    def rollout(cycle, env_steps, worker):
        return {"cycle": cycle, "env_steps": env_steps, "worker": worker, "final_task": "key",
                "chain": ["agent", "key"], "solved_at": [None, None], "success": False, "steps": 40}

    def flags(cycle, env_steps, worker, task, steps):
        return {"cycle": cycle, "env_steps": env_steps, "worker": worker, "task": task, "steps": steps,
                "active": ["agent"] * len(steps)}

    messages += [
        ("/rollouts", 1, rollout(1, 80, 0)),
        ("/surprise", 1, flags(1, 80, 0, "agent", [10, 11])),  # another task's flags: not scored
        ("/surprise", 1, flags(1, 80, 0, "key", [8, 12, 13, 30])),
        ("/rollouts", 1, rollout(1, 80, 1)),
        ("/surprise", 1, flags(1, 80, 1, "key", [5])),
        ("/rollouts", 2, rollout(2, 160, 0)),
        ("/surprise", 2, flags(2, 160, 0, "key", [1])),
        ("/rollouts", 2, rollout(2, 160, 1)),
    ]
    cwyc._cwyc._write_raw_log(str(path), [(t, n, json.dumps(m).encode()) for t, n, m in messages])
    s = episode_seeds(seed, [(1, 0), (1, 1), (2, 0), (2, 1)])
    return {s[0]: [10], s[1]: [], s[2]: [0, 39], s[3]: [20]}


def test_the_score_follows_core_rule_on_a_crafted_log(tmp_path):
    path = tmp_path / "log.mcap"
    events = _crafted_log(path)
    score = cwyc.surprise_score(path, "key", events)
    # Cycle 1, worker 0: the event at 10 has flags at 8 and 12 (within 2): recalled; flags 8, 12
    # near it, 13 and 30 not (both after it). Worker 1: no event, one flag (not after one).
    # Cycle 2, worker 0: events at 0 (flag at 1: recalled) and 39 (no flag in 37..39); worker 1:
    # an event without any flag.
    assert (score.rollouts, score.events, score.events_flagged) == (4, 4, 2)
    assert (score.flags, score.flags_near_event, score.flags_after) == (6, 3, 2)
    assert score.recall == 0.5 and score.precision == 0.5
    cycles = score.per_cycle
    assert list(cycles["cycle"]) == [1, 2] and list(cycles["env_steps"]) == [80, 160]
    assert list(cycles["events"]) == [1, 3] and list(cycles["flags"]) == [5, 1]
    assert list(cycles["recall"]) == [1.0, pytest.approx(1 / 3)]
    assert list(cycles["precision"]) == [0.4, 1.0]
    assert [tuple(x) for x in score.per_rollout["flag_steps"]] == [(8, 12, 13, 30), (5,), (1,), ()]
    # The window: 0 steps recalls nothing here; 3 steps also takes the flag at 13.
    exact = cwyc.surprise_score(path, "key", events, window=0)
    assert (exact.events_flagged, exact.flags_near_event) == (0, 0) and exact.recall == 0.0
    wide = cwyc.surprise_score(path, "key", events, window=3)
    assert (wide.events_flagged, wide.flags_near_event, wide.flags_after) == (2, 4, 1)
    # Only the cycles that ended after 80 env steps.
    later = cwyc.surprise_score(path, "key", events, after_env_steps=80)
    assert (later.rollouts, later.events, later.flags, later.precision) == (2, 3, 1, 1.0)
    none = cwyc.surprise_score(path, "key", events, after_env_steps=160)
    assert none.rollouts == 0 and none.recall is None and none.precision is None
    assert none.per_cycle.empty
    # Another task is scored by its own flags against the same events (one of four recalled).
    agent = cwyc.surprise_score(path, "agent", events)
    assert (agent.flags, agent.flags_near_event, agent.events_flagged) == (2, 2, 1)
    assert agent.recall == 0.25 and agent.precision == 1.0
    # Blocks of cycles, as the Rust CSVs' rows.
    blocks = score.windows(2)
    assert len(blocks) == 1 and blocks["events"].iloc[0] == 4 and blocks["recall"].iloc[0] == 0.5
    assert list(score.windows(1)["precision"]) == [0.4, 1.0]


def test_bad_arguments_are_config_errors_naming_them(tmp_path):
    path = tmp_path / "log.mcap"
    events = _crafted_log(path)
    for kw, match in [
        (dict(task="door"), r"unknown task 'door' \(the run's tasks: agent, key\)"),
        (dict(task=1), "task must be a str"),
        (dict(window=-1), r"window must be an integer in \[0"),
        (dict(window=True), "window must be an integer"),
        (dict(window=2.0), "window must be an integer"),
        (dict(after_env_steps="80"), "after_env_steps must be an integer"),
        (dict(events=[[10]]), "events must be a mapping"),
        (dict(events={**events, next(iter(events)): [1.5]}), "a step must be an integer"),
        (dict(events={**events, next(iter(events)): 3}), "must be a list of steps"),
    ]:
        args = dict(run=path, task="key", events=events) | kw
        with pytest.raises(cwyc.ConfigError, match=match):
            cwyc.surprise_score(**args)
    with pytest.raises(FileNotFoundError):
        cwyc.surprise_score(tmp_path / "nowhere.mcap", "key", events)
    with pytest.raises(cwyc.ConfigError, match="cycle"):
        episode_seeds(5, [(0, 0)])
    with pytest.raises(cwyc.ConfigError, match="pair"):
        episode_seeds(5, [1, 2])


def test_surprise_recall_and_precision_on_the_key_attachment_once_the_model_is_trained(tmp_path):
    """300 cycles of the sticky key with core's small SAC (seed 0; about 90 s on 2 busy cores).

    Expected before the run: as in core's Rust sticky key, recall about 0.7 and precision at
    least 0.8 once the forward model is trained, precision low at first. Measured (the first 300
    cycles of docs/results/hierarchy-worlds/python-sticky-key-seed0.csv): cycles 1–100 recall
    0.85, precision 0.14 (497 flags for 40 events); cycles 201–300 recall 0.89 (211 of 236),
    precision 0.84 (463 of 549)."""
    StickyKey.EVENTS.clear()
    StickyKey.STEPS.clear()
    d = tmp_path / "run"
    summary = train(d, 50_000, SMALL, seed=0, max_cycles=300)
    assert summary["cycles"] == 300
    score = cwyc.surprise_score(d, "key", StickyKey.EVENTS)
    early, late = score.windows(100).iloc[0], score.windows(100).iloc[2]
    assert (early["cycle"], late["first_cycle"], late["cycle"]) == (100, 201, 300)
    assert early["precision"] < 0.3, early
    assert late["events"] >= 150 and late["recall"] >= 0.8, late
    assert late["precision"] >= 0.75, late


def measure(run_dir, steps, seed=0):
    """Trains the sticky key with the small SAC and returns its score on the key."""
    StickyKey.EVENTS.clear()
    StickyKey.STEPS.clear()
    summary = train(run_dir, steps, SMALL, seed=seed)
    return summary, cwyc.surprise_score(run_dir, "key", StickyKey.EVENTS)


if __name__ == "__main__":
    import tempfile

    out = sys.argv[1]
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 50_000
    seed = int(sys.argv[3]) if len(sys.argv) > 3 else 0
    with tempfile.TemporaryDirectory() as tmp:
        summary, score = measure(os.path.join(tmp, "run"), steps, seed)
        comp = cwyc.read_log(os.path.join(tmp, "run"), topics="competence")["competence"]
        table = score.per_cycle.merge(comp[["cycle", "agent", "key"]], on="cycle")
        table.to_csv(out + ".tmp", index=False)
        os.replace(out + ".tmp", out)
        print(score.windows(50).to_string(), file=sys.stderr)
        print(f"recall {score.recall:.3f} precision {score.precision:.3f} final {summary['final_competence']}",
              file=sys.stderr)

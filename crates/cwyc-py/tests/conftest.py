"""Shared fixtures: one tiny training run (seconds) that most training tests read."""

import pandas as pd
import pytest

import cwyc

# Small networks, short episodes and few rollouts: a 3000-step run takes a few seconds.
TINY = {
    "env.episode_len": 200,
    "agent.sac.hidden": [32, 32],
    "agent.sac.train_iterations": 5,
    "agent.rollouts": 2,
    "run.weights_every": 1,
    "run.checkpoint_every": 1,
}
STEPS = 3000
SEED = 7


def tiny_train(run_dir, **kw):
    """Trains the tiny config into ``run_dir``; keywords override ``cwyc.train``'s."""
    args = dict(steps=STEPS, seed=SEED, run_dir=run_dir, overrides=TINY, threads=2)
    args.update(kw)
    return cwyc.train(**args)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """``(run_dir, summary)`` of one finished tiny run."""
    run_dir = tmp_path_factory.mktemp("tiny") / "run"
    summary = tiny_train(run_dir)
    return run_dir, summary


@pytest.fixture(scope="session")
def tiny_log(tiny_run):
    return cwyc.read_log(tiny_run[0] / "log.mcap")


def same_learning(a, b):
    """The reproducible topics of two logs are equal (not /timing, not /meta's config)."""
    for key in ["competence", "allocation", "planner", "rollouts", "surprise", "losses"]:
        pd.testing.assert_frame_equal(a[key], b[key], check_exact=True, obj=key)
    wa, wb = a["weights"], b["weights"]
    assert len(wa) == len(wb)
    for x, y in zip(wa["min_abs"], wb["min_abs"]):
        assert (x == y).all()

"""cwyc.read_log: DataFrames per topic, matching the summary, and truncated logs."""

import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

import cwyc
from cwyc.log import planner_matrix, weight_matrix

from conftest import TINY

HERE = pathlib.Path(__file__).resolve().parent
TASKS = ["locomotion", "tool", "heavy", "unreliable", "random"]


def test_every_topic_is_a_frame_and_the_log_is_complete(tiny_log):
    assert tiny_log.complete is True
    assert set(tiny_log) == {
        "meta", "competence", "allocation", "planner", "rollouts", "surprise", "losses",
        "weights", "timing",
    }
    for key, df in tiny_log.items():
        assert df.columns[0] == "log_time", key
        assert df.attrs["complete"] is True
        if key != "meta":
            assert list(df.columns[:3]) == ["log_time", "cycle", "env_steps"], key
    assert tiny_log.tasks == TASKS
    assert tiny_log.meta["preset"] == "cwyc"
    assert tiny_log.meta["max_competence"] == pytest.approx(0.7)
    assert len(tiny_log["meta"]) == 1


def test_last_competence_row_is_the_summarys_final_competence(tiny_run, tiny_log):
    summary = tiny_run[1]
    comp = tiny_log["competence"]
    assert list(comp.columns) == ["log_time", "cycle", "env_steps", "overall", *TASKS]
    last = comp.iloc[-1]
    for task, value in summary["final_competence"].items():
        assert last[task] == value, task
    assert last["overall"] == pytest.approx(summary["final_overall"], abs=1e-12)
    assert last["cycle"] == summary["cycles"] and last["env_steps"] == summary["env_steps"]
    assert comp["cycle"].tolist() == list(range(1, summary["cycles"] + 1))
    assert comp[TASKS].max().to_dict() == pytest.approx(summary["best_competence"])
    # Log time is simulated time: env_steps · dt (dt = 0.05 s: 50 ms per env step).
    assert (comp["log_time"] == comp["env_steps"] * 50_000_000).all()


def test_allocation_planner_rollouts_losses_weights_layout(tiny_run, tiny_log):
    summary = tiny_run[1]
    alloc = tiny_log["allocation"]
    probs = alloc[[f"probability.{t}" for t in TASKS]]
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-9)
    assert {f"q.{t}" for t in TASKS} | {f"chosen.{t}" for t in TASKS} <= set(alloc.columns)
    chosen = alloc[[f"chosen.{t}" for t in TASKS]].sum(axis=1)
    assert (chosen == TINY["agent.rollouts"]).all()

    b = planner_matrix(tiny_log["planner"])
    assert list(b.index) == TASKS and list(b.columns) == ["start", *TASKS]

    roll = tiny_log["rollouts"]
    assert len(roll) == summary["cycles"] * TINY["agent.rollouts"]
    assert roll.groupby("cycle")["steps"].sum().sum() == summary["env_steps"]
    assert set(roll["final_task"]) <= set(TASKS)
    assert all(chain[-1] == final for chain, final in zip(roll["chain"], roll["final_task"]))

    losses = tiny_log["losses"]
    assert "forward_model" in losses.columns
    assert any(c.startswith("sac.locomotion.") for c in losses.columns)

    w = tiny_log["weights"]
    assert not w.empty
    pairs = tiny_log.meta["pairs"]
    n = len(tiny_log.meta["coordinates"])
    assert all(len(v) == len(pairs) for v in w["min_abs"])
    m = weight_matrix(w["min_abs"].iloc[0], pairs, n)
    assert m.shape == (n, n) and (m == m.T).all() and (np.diag(m) == 0).all()

    timing = tiny_log["timing"]
    assert len(timing) == summary["cycles"] and (timing["cycle_s"] > 0).all()


def test_topics_can_be_chosen(tiny_run):
    log = cwyc.read_log(tiny_run[0], topics=["competence", "/planner"])
    assert set(log) == {"competence", "planner"}
    assert log.meta["tasks"] == TASKS
    with pytest.raises(ValueError, match="unknown topic"):
        cwyc.read_log(tiny_run[0], topics=["nope"])
    with_arena = cwyc.read_log(tiny_run[0], topics=["competence"], arena=True)
    assert "arena" in with_arena


def test_a_truncated_log_still_gives_the_messages_before_the_cut(tiny_run, tiny_log, tmp_path):
    data = (tiny_run[0] / "log.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    partial = 0
    # The first cycle's arena scenes fill most of the file: cut in the middle of the file and
    # in the middle of the cycles that follow them.
    for fraction in [0.5, 0.85, 0.9, 0.95]:
        cut.write_bytes(data[: int(len(data) * fraction)])
        log = cwyc.read_log(cut)
        assert log.complete is False
        assert log.meta == tiny_log.meta
        for key in ["competence", "rollouts", "planner", "losses", "allocation"]:
            df, full = log[key], tiny_log[key]
            assert len(df) <= len(full)
            if df.empty:
                continue
            # Columns that only appear later (a learner's first losses) are missing before.
            assert set(df.columns) <= set(full.columns)
            head = full.iloc[: len(df)]
            assert head.drop(columns=list(df.columns)).isna().all().all()
            pd.testing.assert_frame_equal(df, head[df.columns], check_dtype=False, obj=key)
        partial += 0 < len(log["competence"]) < len(tiny_log["competence"])
    assert partial >= 1


def test_missing_and_non_mcap_files(tmp_path):
    with pytest.raises(FileNotFoundError):
        cwyc.read_log(tmp_path / "nope.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_text("not an mcap file")
    with pytest.raises(cwyc.LogError):
        cwyc.read_log(bad)
    assert issubclass(cwyc.LogError, cwyc.CwycError)


def test_a_log_without_messages_gives_empty_frames(tiny_run, tmp_path):
    data = (tiny_run[0] / "log.mcap").read_bytes()
    head = tmp_path / "head.mcap"
    head.write_bytes(data[:8])  # only the magic
    log = cwyc.read_log(head)
    assert log.complete is False
    assert log["competence"].empty and "env_steps" in log["competence"].columns
    assert log.meta == {}


def test_reading_a_log_copy_of_a_run_in_progress(tiny_run, tmp_path):
    # A copy taken while the writer is alive (no summary section yet) reads like a cut file.
    src = tiny_run[0] / "log.mcap"
    dst = tmp_path / "copy.mcap"
    shutil.copy(src, dst)
    assert len(cwyc.read_log(dst)["competence"]) > 0


def test_the_log_of_a_killed_training_process(tmp_path):
    run_dir = tmp_path / "killed"
    code = (
        "import cwyc, sys; sys.path.insert(0, sys.argv[2]); from conftest import TINY;"
        "cwyc.train(steps=10**7, seed=3, run_dir=sys.argv[1], overrides=TINY, threads=1)"
    )
    p = subprocess.Popen([sys.executable, "-c", code, str(run_dir), str(HERE)])
    try:
        deadline = time.monotonic() + 60
        ckpts = run_dir / "checkpoints"
        while time.monotonic() < deadline and p.poll() is None:
            if ckpts.is_dir() and len(list(ckpts.iterdir())) >= 2:
                break
            time.sleep(0.02)
        assert p.poll() is None, "the training process ended by itself"
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.kill()
        p.wait()
    log = cwyc.read_log(run_dir)
    assert log.complete is False
    comp = log["competence"]
    assert len(comp) >= 1
    assert comp["cycle"].tolist() == list(range(1, len(comp) + 1))
    assert len(log["rollouts"]) >= len(comp) * TINY["agent.rollouts"]
    assert not (run_dir / "summary.json").exists()

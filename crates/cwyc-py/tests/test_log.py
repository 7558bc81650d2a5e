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
    # Every network of the tool-use arena relates two 2-D positions: an ideal subgoal exists.
    assert w["subgoal_error"].notna().all() and (w["subgoal_error"] >= 0).all()
    assert ((0 <= w["subgoal_within"]) & (w["subgoal_within"] <= 1)).all()

    timing = tiny_log["timing"]
    assert len(timing) == summary["cycles"] and (timing["cycle_s"] > 0).all()


def test_topics_can_be_chosen(tiny_run):
    log = cwyc.read_log(tiny_run[0], topics=["competence", "/planner"])
    assert set(log) == {"competence", "planner"}
    assert log.meta["tasks"] == TASKS
    with pytest.raises(cwyc.ConfigError, match="unknown topic"):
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


# -- damaged messages: LogError naming the topic and the message's index ------------------
def _copy(src, dst, topics, replace=None, finish=True):
    """Rewrites the messages of ``topics`` of log ``src`` into ``dst`` (one channel per topic),
    payload ``i`` replaced by ``replace[i]``; returns the ``(topic, payload)`` written."""
    messages, _ = cwyc._cwyc.read_log_messages(str(src), topics)
    raw = [(topic, t, text.encode()) for _, topic, t, text in messages]
    for i, payload in (replace or {}).items():
        raw[i] = (raw[i][0], raw[i][1], payload)
    cwyc._cwyc._write_raw_log(str(dst), raw, finish)
    return [(topic, data) for topic, _, data in raw]


def _first(written, topic, skip=0):
    return [i for i, (t, _) in enumerate(written) if t == topic][skip]


def test_a_rewritten_log_reads_the_same(tiny_run, tiny_log, tmp_path):
    dst = tmp_path / "copy.mcap"
    _copy(tiny_run[0] / "log.mcap", dst, ["/meta", "/competence", "/planner"])
    log = cwyc.read_log(dst, topics=["competence", "planner"])
    assert log.complete and log.meta == tiny_log.meta
    for key in ["competence", "planner"]:
        pd.testing.assert_frame_equal(log[key], tiny_log[key], obj=key)


@pytest.mark.parametrize("finish", [True, False])
def test_a_message_that_is_not_json_is_a_log_error_naming_topic_and_index(tiny_run, tmp_path, finish):
    src, dst = tiny_run[0] / "log.mcap", tmp_path / "bad.mcap"
    written = _copy(src, dst, ["/meta", "/competence"])
    i = _first(written, "/competence", skip=2)
    _copy(src, dst, ["/meta", "/competence"], {i: written[i][1][:-7]}, finish=finish)
    with pytest.raises(cwyc.LogError, match=rf"message #{i} \(topic /competence.*not JSON"):
        cwyc.read_log(dst)
    # Not a TypeError, not a row of NaNs: also when only that topic is read.
    with pytest.raises(cwyc.LogError, match="/competence"):
        cwyc.read_log(dst, topics="competence")


def test_a_damaged_scene_is_a_log_error_not_none(tiny_run, tmp_path):
    src, dst = tiny_run[0] / "log.mcap", tmp_path / "scene.mcap"
    topics = ["/meta", "/competence", "/arena"]
    written = _copy(src, dst, topics)
    i = _first(written, "/arena", skip=3)
    _copy(src, dst, topics, {i: written[i][1][: len(written[i][1]) // 2]})
    with pytest.raises(cwyc.LogError, match=rf"message #{i} \(topic /arena"):
        cwyc.read_log(dst, arena=True)
    # Scenes are only parsed when asked for.
    assert len(cwyc.read_log(dst)["competence"]) == sum(t == "/competence" for t, _ in written)
    _copy(src, dst, topics, {i: b"[1, 2]"})
    with pytest.raises(cwyc.LogError, match=rf"message #{i} \(topic /arena.*scene"):
        cwyc.read_log(dst, arena=True)


@pytest.mark.parametrize("payload", [b"null", b"[]", b'{"cycle": 1}', b'{"cycle": 1, "env_steps": 2, "overall": 0.5, "per_task": 3}'])
def test_a_message_without_its_topics_layout_is_a_log_error(tiny_run, tmp_path, payload):
    src, dst = tiny_run[0] / "log.mcap", tmp_path / "layout.mcap"
    written = _copy(src, dst, ["/meta", "/competence"])
    i = _first(written, "/competence", skip=1)
    _copy(src, dst, ["/meta", "/competence"], {i: payload})
    with pytest.raises(cwyc.LogError, match=rf"message #{i} \(topic /competence, its #1\).*layout"):
        cwyc.read_log(dst)


def test_a_meta_message_with_bad_tasks_is_a_log_error(tiny_run, tmp_path):
    src, dst = tiny_run[0] / "log.mcap", tmp_path / "meta.mcap"
    _copy(src, dst, ["/meta", "/competence"], {0: b'{"tasks": [1, 2]}'})
    with pytest.raises(cwyc.LogError, match=r"message #0 \(topic /meta"):
        cwyc.read_log(dst)


def test_damage_in_a_killed_writers_log_is_a_log_error_not_a_short_log(tiny_run, tmp_path):
    # A flipped byte 12 (the header's length) of a log without its summary used to read as an
    # empty log cut short (0 messages, complete=False, no error).
    src, dst = tiny_run[0] / "log.mcap", tmp_path / "killed.mcap"
    _copy(src, dst, ["/meta", "/competence"], finish=False)
    good = dst.read_bytes()
    assert len(cwyc.read_log(dst)["competence"]) > 0
    damaged = bytearray(good)
    damaged[12] ^= 0x10
    dst.write_bytes(bytes(damaged))
    with pytest.raises(cwyc.LogError, match="not a killed writer's cut-off tail"):
        cwyc.read_log(dst)
    # A cut, the normal end of a killed writer's log, is no error.
    dst.write_bytes(good[: len(good) - 5])
    assert cwyc.read_log(dst).complete is False


@pytest.mark.parametrize("topic, payload, want", [
    ("/competence", b'{"cycle": 1, "env_steps": 2, "overall": "high", "per_task": {}}', "overall must be a number"),
    ("/competence", b'{"cycle": "1", "env_steps": 2, "overall": 0.5, "per_task": {}}', "cycle must be an integer"),
    ("/competence", b'{"cycle": 1, "env_steps": 2, "overall": 0.5, "per_task": {"tool": [1]}}', "per_task.tool must be a number"),
])
def test_a_record_of_the_wrong_type_is_a_log_error(tiny_run, tmp_path, topic, payload, want):
    src, dst = tiny_run[0] / "log.mcap", tmp_path / "typed.mcap"
    written = _copy(src, dst, ["/meta", topic])
    i = _first(written, topic, skip=1)
    _copy(src, dst, ["/meta", topic], {i: payload})
    with pytest.raises(cwyc.LogError, match=rf"message #{i} \(topic {topic}.*{want}"):
        cwyc.read_log(dst)

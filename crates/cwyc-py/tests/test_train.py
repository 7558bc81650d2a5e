"""cwyc.train: a tiny run, its summary, errors, resume, determinism and Ctrl-C."""

import json
import os
import signal
import threading
import time

import pandas as pd
import pytest

import cwyc
from cwyc.training import override_sets, toml_literal

from conftest import SEED, STEPS, TINY, same_learning, tiny_train


def test_tiny_run_finishes_and_writes_its_run_directory(tiny_run):
    run_dir, summary = tiny_run
    assert summary["finished"] is True
    assert summary["env_steps"] >= STEPS
    assert summary["steps_budget"] == STEPS
    assert summary["seed"] == SEED
    assert summary["preset"] == "cwyc" and summary["env_preset"] == "tool-use"
    assert summary["run_dir"] == str(run_dir)
    for name in ["config.toml", "log.mcap", "summary.json", "checkpoints"]:
        assert (run_dir / name).exists(), name
    on_disk = cwyc.read_summary(run_dir)
    assert on_disk == {k: v for k, v in summary.items() if k not in ("run_dir", "planner")}
    assert set(summary["final_competence"]) == set(cwyc.Arena().task_names)
    assert 0.0 <= summary["final_overall"] <= 1.0
    assert summary["max_competence"] == pytest.approx(0.7)


def test_the_summary_returns_the_planner_as_a_named_task_by_predecessor_table(tiny_run, tiny_log):
    """``summary["planner"]`` is B of the last cycle, ``{task: {predecessor: B}}``, the rows and
    columns named as in ``cwyc.log.planner_matrix`` (not the log's raw lists)."""
    from cwyc.log import planner_matrix

    planner = tiny_run[1]["planner"]
    tasks = cwyc.Arena().task_names
    assert list(planner) == tasks
    for task, row in planner.items():
        assert list(row) == ["start", *tasks], task
        assert all(isinstance(v, float) for v in row.values())
        assert sum(row.values()) == pytest.approx(1.0, abs=1e-6), row
    assert planner == planner_matrix(tiny_log["planner"]).to_dict(orient="index")


def test_overrides_reach_the_stored_config(tiny_run):
    text = (tiny_run[0] / "config.toml").read_text()
    assert "episode_len = 200" in text
    assert "hidden = [32, 32]" in text
    assert f"steps = {STEPS}" in text


def test_overrides_become_toml_sets():
    assert override_sets({"agent.sac": {"lr": 1e-3, "hidden": (8, 8)}, "steps": 10}) == [
        "agent.sac.lr=0.001",
        "agent.sac.hidden=[8, 8]",
        "steps=10",
    ]
    assert toml_literal(True) == "true"
    assert toml_literal(2.0) == "2.0"
    assert toml_literal('a"b') == '"a\\"b"'
    assert toml_literal(float("inf")) == "inf"
    with pytest.raises(cwyc.ConfigError):
        toml_literal(object())
    with pytest.raises(cwyc.ConfigError):
        override_sets({3: 1})


def test_resolve_config_and_presets():
    names = [n for n, _ in cwyc.presets()]
    assert {"cwyc", "sac", "crafted"} <= set(names)
    text = cwyc.resolve_config("sac", overrides={"agent.rollouts": 3}, seed=5)
    assert 'preset = "sac"' in text and "rollouts = 3" in text and "seed = 5" in text


def test_unknown_preset_is_a_config_error(tmp_path):
    with pytest.raises(cwyc.ConfigError, match="no-such-preset"):
        cwyc.train("no-such-preset", steps=10, run_dir=tmp_path / "r")
    with pytest.raises(cwyc.ConfigError, match="no-such-arena"):
        cwyc.train(env="no-such-arena", steps=10, run_dir=tmp_path / "r")
    assert not (tmp_path / "r").exists()


def test_bad_override_key_is_a_config_error_naming_the_key(tmp_path):
    with pytest.raises(cwyc.ConfigError, match=r"agent\.sac\.no_such_key"):
        cwyc.train(steps=10, run_dir=tmp_path / "r", overrides={"agent.sac.no_such_key": 1})
    with pytest.raises(cwyc.ConfigError, match=r"agent\.rollouts"):
        cwyc.train(steps=10, run_dir=tmp_path / "r", overrides={"agent.rollouts": 0})
    with pytest.raises(cwyc.ConfigError, match="resume"):
        cwyc.train(steps=10, run_dir=tmp_path / "r", resume="sometimes")
    assert issubclass(cwyc.ConfigError, cwyc.CwycError)


def test_resume_required_on_an_empty_directory_fails(tmp_path):
    with pytest.raises(cwyc.CwycError, match="no checkpoint") as e:
        cwyc.train(steps=10, run_dir=tmp_path, resume="required")
    assert isinstance(e.value, cwyc.RunDirError)


def test_a_directory_holding_a_run_is_not_overwritten(tiny_run):
    with pytest.raises(cwyc.RunDirError, match="already holds a run"):
        tiny_train(tiny_run[0])
    with pytest.raises(cwyc.RunDirError, match="another config"):
        tiny_train(tiny_run[0], resume="auto", overrides={**TINY, "agent.rollouts": 3})


def test_resume_auto_of_a_finished_run_trains_nothing_more(tiny_run):
    run_dir, summary = tiny_run
    again = cwyc.train(run_dir=run_dir, resume="auto")  # the run's own config
    assert again["cycles"] == summary["cycles"]
    assert again["final_competence"] == summary["final_competence"]


def test_same_seed_twice_gives_identical_logs(tiny_run, tiny_log, tmp_path):
    summary = tiny_train(tmp_path / "again")
    again = cwyc.read_log(tmp_path / "again")
    same_learning(tiny_log, again)
    assert summary["final_competence"] == tiny_run[1]["final_competence"]


def test_stop_after_max_cycles_then_resume_auto_continues_the_same_run(
    tiny_run, tiny_log, tmp_path
):
    run_dir = tmp_path / "resumed"
    first = tiny_train(run_dir, max_cycles=2)
    assert first["finished"] is False and first["cycles"] == 2
    done = tiny_train(run_dir, resume="auto")
    assert done["finished"] is True
    assert done["cycles"] == tiny_run[1]["cycles"]
    same_learning(tiny_log, cwyc.read_log(run_dir))


def test_ctrl_c_writes_a_checkpoint_then_raises_keyboard_interrupt(tiny_log, tmp_path):
    run_dir = tmp_path / "interrupted"
    ckpts = run_dir / "checkpoints"

    def interrupt_after_the_first_checkpoint():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if ckpts.is_dir() and any(ckpts.iterdir()):
                os.kill(os.getpid(), signal.SIGINT)
                return
            time.sleep(0.005)

    # Python's own SIGINT handler, also when the test runner was started with SIGINT ignored
    # (a background job of a non-interactive shell): then Python leaves it ignored.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Thread(target=interrupt_after_the_first_checkpoint, daemon=True)
    timer.start()
    started = time.monotonic()
    try:
        with pytest.raises(KeyboardInterrupt) as stopped:
            # max_cycles: if the signal is lost, fail after a bounded run instead of hanging.
            tiny_train(run_dir, steps=1_000_000, max_cycles=200)
    finally:
        signal.signal(signal.SIGINT, previous)
    timer.join()
    # The traceback ends with the call that continues the run (as `cwyc train` prints its
    # command), in the words of both: resume="auto".
    import sys

    if sys.version_info >= (3, 11):
        notes = getattr(stopped.value, "__notes__", [])
        assert any(f'continue the run with cwyc.train(run_dir="{run_dir}", resume="auto")' in n for n in notes), notes
    assert time.monotonic() - started < 60
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["finished"] is False and summary["cycles"] >= 1
    assert summary["checkpoint"] and os.path.isdir(summary["checkpoint"])
    # What was logged before the interrupt is the start of the uninterrupted run's log.
    partial = cwyc.read_log(run_dir)
    n = min(len(partial["competence"]), len(tiny_log["competence"]))
    pd.testing.assert_frame_equal(partial["competence"].iloc[:n], tiny_log["competence"].iloc[:n])
    if summary["env_steps"] >= STEPS:
        return  # a very loaded machine: the signal came after the tiny run's budget
    # Resume with the run's stored config, only the budget changed: the stream continues as
    # if never interrupted.
    done = cwyc.train(run_dir=run_dir, resume="required", steps=STEPS)
    assert done["finished"] is True
    same_learning(tiny_log, cwyc.read_log(run_dir))


def test_training_releases_the_gil(tmp_path):
    ticks = []
    stop = threading.Event()

    def tick():
        while not stop.is_set():
            ticks.append(time.monotonic())
            time.sleep(0.01)

    t = threading.Thread(target=tick, daemon=True)
    t.start()
    started = time.monotonic()
    tiny_train(tmp_path / "gil", steps=1200)
    took = time.monotonic() - started
    stop.set()
    t.join()
    during = [x for x in ticks if started < x < started + took]
    # A thread blocked on the GIL would not tick at all while training runs.
    assert len(during) >= 3, (len(during), took)


def test_the_callback_sees_every_reported_cycle_and_cannot_change_the_run(tiny_run, tiny_log,
                                                                           tmp_path):
    seen = []
    summary = tiny_train(tmp_path / "cb", callback=seen.append, report_every=3)
    cycles = summary["cycles"]
    expected = [c for c in range(1, cycles + 1) if c % 3 == 0 or c == cycles]
    assert [s["cycle"] for s in seen] == expected
    last = seen[-1]
    assert last["env_steps"] == summary["env_steps"] and last["steps_budget"] == STEPS
    assert last["competence"] == summary["final_competence"]
    assert last["overall"] == pytest.approx(summary["final_overall"])
    assert last["best_overall"] == summary["best_overall"]
    # TINY checkpoints every cycle: each report names the checkpoint just written.
    for s in seen:
        assert s["checkpoint"].endswith(f"cycle-{s['cycle']:08d}")
    assert [s["env_steps"] for s in seen] == sorted(s["env_steps"] for s in seen)
    same_learning(tiny_log, cwyc.read_log(tmp_path / "cb"))


def test_an_exception_in_the_callback_stops_training_with_a_checkpoint(tiny_log, tmp_path):
    class Stop(Exception):
        pass

    def callback(status):
        if status["cycle"] == 2:
            raise Stop("enough")

    run_dir = tmp_path / "stopped"
    with pytest.raises(Stop, match="enough"):
        tiny_train(run_dir, callback=callback)
    summary = cwyc.read_summary(run_dir)
    assert summary["cycles"] == 2 and not summary["finished"]
    # The run continues from there as if never stopped.
    tiny_train(run_dir, resume="auto")
    same_learning(tiny_log, cwyc.read_log(run_dir))


@pytest.mark.parametrize("kw, name", [({"callback": 3}, "callback"),
                                      ({"report_every": 0}, "report_every"),
                                      ({"report_every": 1.5}, "report_every")])
def test_bad_callback_arguments_are_config_errors(tmp_path, kw, name):
    with pytest.raises(cwyc.ConfigError, match=name):
        tiny_train(tmp_path / "r", **kw)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("seed", [2**63, 2**64 - 1])
def test_every_documented_seed_trains_and_resumes(tmp_path, seed):
    # cwyc.LIMITS["seed"] is [0, 2**64 - 1]; TOML integers end at 2**63 - 1, so config.toml
    # holds larger seeds as decimal strings.
    assert cwyc.LIMITS["seed"] == (0, 2**64 - 1)
    text = cwyc.resolve_config(seed=seed, steps=2**64 - 1)
    assert f'\nseed = "{seed}"\n' in text and f'\nsteps = "{2**64 - 1}"\n' in text
    run_dir = tmp_path / "run"
    summary = tiny_train(run_dir, seed=seed, steps=400)
    assert summary["seed"] == seed
    again = tiny_train(run_dir, seed=seed, steps=800, resume="auto")
    assert again["seed"] == seed and again["cycles"] == summary["cycles"] + 1
    with pytest.raises(cwyc.ConfigError, match="seed"):
        cwyc.resolve_config(seed=2**64)


def test_evaluate_takes_a_checkpoint_and_a_seed_as_cwyc_eval(tiny_run):
    """``evaluate(checkpoint=…, seed=…)``, as ``cwyc eval --checkpoint … --seed …``: another
    checkpoint of the run (a cycle, a name or a path) and other start states."""
    run_dir, summary = tiny_run
    names = sorted(n for n in os.listdir(run_dir / "checkpoints") if n.startswith("cycle-"))
    assert len(names) >= 2, names
    newest = cwyc.evaluate(run_dir, episodes=2, threads=2)
    assert newest["checkpoint"].endswith(names[-1])
    older = cwyc.evaluate(run_dir, episodes=2, threads=2, checkpoint=int(names[-2].split("-")[1]))
    assert older["checkpoint"].endswith(names[-2]) and older["env_steps"] < newest["env_steps"]
    assert cwyc.evaluate(run_dir, episodes=2, threads=2, checkpoint=names[-2]) == older
    assert cwyc.evaluate(run_dir, episodes=2, threads=2, checkpoint=run_dir / "checkpoints" / names[-2]) == older
    # The run's seed is the default; another seed meets other episodes.
    assert cwyc.evaluate(run_dir, episodes=2, threads=2, seed=SEED) == newest
    scripted = cwyc.evaluate(run_dir, episodes=2, threads=2, policy="scripted")
    other = cwyc.evaluate(run_dir, episodes=2, threads=2, policy="scripted", seed=SEED + 1)
    assert other["tasks"] != scripted["tasks"]
    with pytest.raises(cwyc.RunDirError, match="no checkpoint 99999"):
        cwyc.evaluate(run_dir, episodes=1, checkpoint=99999)
    for bad in (True, 1.5, b"x"):
        with pytest.raises(cwyc.ConfigError, match="checkpoint"):
            cwyc.evaluate(run_dir, episodes=1, checkpoint=bad)
    with pytest.raises(cwyc.ConfigError, match="seed"):
        cwyc.evaluate(run_dir, episodes=1, seed=-1)

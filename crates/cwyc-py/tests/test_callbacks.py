"""Live TensorBoard and W&B logging (cwyc.callbacks) and the export of a run's log
(python -m cwyc.log RUN --tensorboard DIR), read back with the packages' own readers:
TensorBoard's EventAccumulator and wandb's `wandb leet` reader of an offline run."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import cwyc
from cwyc.callbacks import MissingExtraError
from cwyc.log import export_tensorboard
from conftest import tiny_train

TIMING = ["wall_time_s", "cycle_s", "rollout_s", "learn_s", "sac_s", "forward_model_s",
          "goal_proposal_s", "steps_per_s"]


def events(logdir):
    """tag -> [(step, value, wall_time)] of every scalar in the event files of ``logdir``."""
    acc = EventAccumulator(str(logdir), size_guidance={"scalars": 0})
    acc.Reload()
    return {t: [(e.step, e.value, e.wall_time) for e in acc.Scalars(t)]
            for t in acc.Tags()["scalars"]}


def f32(values):
    return [float(np.float32(v)) for v in values]


@pytest.fixture(scope="module")
def wandb_env(tmp_path_factory):
    """W&B offline, silent, its config and cache in a temporary folder."""
    home = tmp_path_factory.mktemp("wandb-home")
    with pytest.MonkeyPatch.context() as mp:
        for var, value in {"WANDB_MODE": "offline", "WANDB_SILENT": "true",
                           "WANDB_ERROR_REPORTING": "false", "WANDB_CONFIG_DIR": home / "config",
                           "WANDB_CACHE_DIR": home / "cache", "WANDB_DATA_DIR": home / "data"}.items():
            mp.setenv(var, str(value))
        yield home


@pytest.fixture(scope="module")
def live(tmp_path_factory, wandb_env):
    """One tiny run logged live to TensorBoard and W&B at once, and exported afterwards:
    ``dict(run, statuses, tb, wandb_dir, export, event_file)``."""
    root = tmp_path_factory.mktemp("live")
    statuses = []
    with cwyc.callbacks.tensorboard(root / "tb" / "live") as tb, \
            cwyc.callbacks.wandb("cwyc-test", mode="offline", dir=str(root)) as wb:
        def both(status):
            statuses.append(status)
            tb(status)
            wb(status)

        tiny_train(root / "run", callback=both)
    wandb_dir = os.path.dirname(wb.run.dir)  # .../wandb/offline-run-<time>-<id>
    out = root / "tb" / "export"
    r = subprocess.run([sys.executable, "-m", "cwyc.log", str(root / "run"), "--tensorboard",
                        str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""  # no runpy warning about cwyc.log being imported twice
    return dict(run=root / "run", statuses=statuses, tb=root / "tb" / "live",
                wandb_dir=wandb_dir, export=out, event_file=r.stdout.strip())


def test_live_tensorboard_writes_the_status_at_env_steps(live):
    log = cwyc.read_log(live["run"])
    got = events(live["tb"])
    tasks = log.meta["tasks"]
    want = {f"competence/{t}" for t in [*tasks, "overall", "best_overall"]}
    want |= {f"timing/{k}" for k in TIMING}
    assert set(got) == want
    steps = [s["env_steps"] for s in live["statuses"]]
    assert steps == list(log["competence"]["env_steps"])  # report_every=1: every cycle
    for task in tasks:
        assert [e[0] for e in got[f"competence/{task}"]] == steps
        assert [e[1] for e in got[f"competence/{task}"]] == f32(log["competence"][task])
    assert [e[1] for e in got["competence/best_overall"]] == f32(s["best_overall"] for s in live["statuses"])
    assert [e[1] for e in got["timing/cycle_s"]] == f32(log["timing"]["cycle_s"])


def test_live_and_exported_tensorboard_agree(live):
    """Every live tag is in the export with the same steps and values (same run)."""
    a, b = events(live["tb"]), events(live["export"])
    assert set(a) < set(b)
    for tag, series in a.items():
        assert [(s, v) for s, v, _ in series] == [(s, v) for s, v, _ in b[tag]], tag


def test_export_holds_the_log(live):
    log = cwyc.read_log(live["run"])
    got = events(live["export"])
    steps = list(log["competence"]["env_steps"])
    tasks = log.meta["tasks"]
    for task in tasks:
        assert f32(log["allocation"][f"probability.{task}"]) == [v for _, v, _ in got[f"allocation/{task}"]]
        assert f32(log["allocation"][f"q.{task}"]) == [v for _, v, _ in got[f"allocation/q/{task}"]]
        for pred in ["start", *tasks]:
            series = got[f"planner/B/{task}/{pred}"]
            assert [s for s, _, _ in series] == steps
            assert [v for _, v, _ in series] == f32(log["planner"][f"{task}<-{pred}"])
    assert [v for _, v, _ in got["loss/forward_model"]] == f32(log["losses"]["forward_model"])
    losses = log["losses"]
    critic = losses[["env_steps", "sac.tool.critic"]].dropna()  # NaN before the task has data
    assert [(s, v) for s, v, _ in got["loss/sac/tool/critic"]] == list(
        zip(critic["env_steps"], f32(critic["sac.tool.critic"])))
    weights = log["weights"]
    net = weights[weights["network"] == "locomotion->tool"]
    assert [(s, v) for s, v, _ in got["goal_proposal/locomotion/tool/positives"]] == list(
        zip(net["env_steps"], f32(net["positives"])))
    # Wall times: the run's start plus timing.wall_time_s, so relative time is training time.
    wall = got["timing/wall_time_s"]
    rel = [w - wall[0][2] for _, _, w in wall]
    assert rel == pytest.approx(list(log["timing"]["wall_time_s"] - log["timing"]["wall_time_s"][0]), abs=1e-3)
    # One event file, nothing left of the temporary folder.
    assert os.listdir(live["export"]) == [os.path.basename(live["event_file"])]


def test_log_scalars_is_what_is_exported(live):
    table = cwyc.log.scalars(live["run"])
    got = events(live["export"])
    assert set(got) == set(table.columns)
    for tag in ["competence/overall", "planner/B/heavy/tool", "timing/steps_per_s"]:
        col = table[tag].dropna()
        assert [(s, v) for s, v, _ in got[tag]] == list(zip(col.index, f32(col)))


def wandb_history(run_dir):
    r = subprocess.run([sys.executable, "-m", "wandb", "leet", "history", str(run_dir), "--keys", "*",
                        "--limit", "10000"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_wandb_offline_run_holds_the_status(live):
    history = wandb_history(live["wandb_dir"])
    assert history["state"] == "finished" and not history["has_more"]
    rows = {row["_step"]: row for row in history["rows"]}
    assert sorted(rows) == [s["env_steps"] for s in live["statuses"]]
    for status in live["statuses"]:
        want = cwyc.callbacks.scalars(status)
        row = rows[status["env_steps"]]
        assert {k: v for k, v in row.items() if not k.startswith("_")} == want
    # The same values as the exported log under the same tags (W&B keeps float64).
    table = cwyc.log.scalars(live["run"])
    for step, row in rows.items():
        for tag in ["competence/overall", "competence/tool", "timing/cycle_s"]:
            assert row[tag] == table.loc[step, tag]


def test_wandb_run_left_by_an_exception_is_failed(live, tmp_path):
    status = live["statuses"][0]
    with pytest.raises(RuntimeError, match="stop"):
        with cwyc.callbacks.wandb("cwyc-test", mode="offline", dir=str(tmp_path)) as wb:
            wb(status)
            raise RuntimeError("stop")
    history = wandb_history(os.path.dirname(wb.run.dir))
    assert history["state"] == "failed"
    assert [r["_step"] for r in history["rows"]] == [status["env_steps"]]
    with pytest.raises(cwyc.ConfigError, match="project"):
        cwyc.callbacks.wandb(None)


def test_tensorboard_callback_contract(live, tmp_path):
    a, b = live["statuses"][:2]
    with cwyc.callbacks.tensorboard(tmp_path / "tb", flush_secs=3600) as tb:
        tb(a)
        tb(dict(b, competence=dict(b["competence"], tool=None)))  # NaN arrives as None
    # Closing flushed what an hour's flush_secs still held.
    got = events(tmp_path / "tb")
    assert [s for s, _, _ in got["competence/heavy"]] == [a["env_steps"], b["env_steps"]]
    assert [s for s, _, _ in got["competence/tool"]] == [a["env_steps"]]  # the None is left out
    with pytest.raises(cwyc.CwycError, match="after close"):
        tb(a)
    tb.close()  # again: nothing
    assert "competence/tool" not in cwyc.callbacks.scalars(dict(a, competence={"tool": None}))
    # A name with characters TensorBoard's tags do not allow: the same tag everywhere.
    odd = cwyc.callbacks.scalars({"env_steps": 5, "competence": {"reach box->x": 0.5}})
    assert odd == {"competence/reach_box-_x": 0.5}
    with cwyc.callbacks.tensorboard(tmp_path / "odd") as tb:
        tb({"env_steps": 5, "competence": {"reach box->x": 0.5}})
    assert events(tmp_path / "odd")["competence/reach_box-_x"][0][:2] == (5, 0.5)
    with cwyc.callbacks.tensorboard(tmp_path / "tb2") as tb:
        with pytest.raises(cwyc.ConfigError, match="env_steps"):
            tb({"competence": {}})
        with pytest.raises(cwyc.ConfigError, match="status"):
            tb([1, 2])
        with pytest.raises(cwyc.ConfigError, match="competence/tool"):
            tb(dict(a, competence={"tool": "high"}))
    (tmp_path / "file").write_text("x")
    with pytest.raises(cwyc.ConfigError, match="is a file"):
        cwyc.callbacks.tensorboard(tmp_path / "file")
    with pytest.raises(cwyc.CwycError, match="cannot write"):
        cwyc.callbacks.tensorboard(tmp_path / "file" / "sub")
    with pytest.raises(cwyc.ConfigError, match="logdir"):
        cwyc.callbacks.tensorboard(3)


def test_export_cli_errors(live, tmp_path, capsys):
    """``python -m cwyc.log`` (its ``main``; the fixture ran it as a process): exit code 2 and
    the error on stderr."""
    def cli(*args):
        code = cwyc.log.main([str(a) for a in args])
        out, err = capsys.readouterr()
        return code, out, err

    code, _, err = cli(tmp_path / "nope", "--tensorboard", tmp_path / "out")
    assert code == 2 and "nope" in err and "no run directory or log file" in err
    assert not (tmp_path / "out").exists()
    (tmp_path / "file").write_text("x")
    code, _, err = cli(live["run"], "--tensorboard", tmp_path / "file")
    assert code == 2 and "is a file" in err
    code, _, err = cli(live["run"], "--tensorboard", tmp_path / "file" / "sub")
    assert code == 2 and "cannot write" in err
    with pytest.raises(SystemExit) as e:
        cli(live["run"])
    assert e.value.code == 2 and "--tensorboard" in capsys.readouterr().err
    # A folder with event files: refused (TensorBoard would merge them), unless --overwrite.
    out = tmp_path / "out"
    code, printed, _ = cli(live["run"], "--tensorboard", out)
    assert code == 0
    (first,) = os.listdir(out)
    assert printed.strip() == str(out / first)
    code, _, err = cli(live["run"], "--tensorboard", out)
    assert code == 2 and "--overwrite" in err and first in err
    assert os.listdir(out) == [first]
    os.utime(out / first, (0, 0))
    code, _, err = cli(live["run"], "--tensorboard", out, "--overwrite")
    assert code == 0, err
    files = os.listdir(out)
    assert len(files) == 1 and os.path.getmtime(out / files[0]) > 0
    assert set(events(out)) == set(events(live["export"]))


def test_missing_extras_name_the_extra(live, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "tensorboardX", None)  # as if not installed
    monkeypatch.setitem(sys.modules, "wandb", None)
    with pytest.raises(MissingExtraError, match=r'pip install "cwyc\[tensorboard\]"') as e:
        cwyc.callbacks.tensorboard(tmp_path / "tb")
    assert isinstance(e.value, cwyc.CwycError) and isinstance(e.value, ImportError)
    with pytest.raises(MissingExtraError, match=r'pip install "cwyc\[wandb\]"'):
        cwyc.callbacks.wandb("cwyc-test")
    with pytest.raises(MissingExtraError, match=r"cwyc\[tensorboard\]"):
        export_tensorboard(live["run"], tmp_path / "out")
    assert cwyc.log.main([str(live["run"]), "--tensorboard", str(tmp_path / "out")]) == 2

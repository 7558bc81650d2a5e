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


# The tag families of cwyc.log.scalars; each must be in the live run (the tiny run trains SAC
# and the forward model and logs G's statistics every cycle, run.weights_every = 1).
FAMILIES = ["competence/", "allocation/", "allocation/q/", "allocation/progress/",
            "allocation/chosen/", "planner/B/", "loss/forward_model", "loss/sac/", "timing/",
            "goal_proposal/"]


def test_live_tensorboard_writes_the_status_at_env_steps(live):
    log = cwyc.read_log(live["run"])
    got = events(live["tb"])
    tasks = log.meta["tasks"]
    want = {f"competence/{t}" for t in [*tasks, "overall", "best_overall"]}
    want |= {f"timing/{k}" for k in TIMING}
    want |= {f"allocation/{t}" for t in tasks}
    want |= {f"allocation/{kind}/{t}" for kind in ["q", "progress", "chosen"] for t in tasks}
    want |= {f"planner/B/{t}/{p}" for t in tasks for p in ["start", *tasks]}
    assert want <= set(got)
    for family in FAMILIES:
        assert any(t.startswith(family) for t in got), family
    steps = [s["env_steps"] for s in live["statuses"]]
    assert steps == list(log["competence"]["env_steps"])  # report_every=1: every cycle
    for task in tasks:
        assert [e[0] for e in got[f"competence/{task}"]] == steps
        assert [e[1] for e in got[f"competence/{task}"]] == f32(log["competence"][task])
        assert [e[1] for e in got[f"allocation/{task}"]] == f32(log["allocation"][f"probability.{task}"])
        assert [e[1] for e in got[f"planner/B/heavy/{task}"]] == f32(log["planner"][f"heavy<-{task}"])
    assert [e[1] for e in got["competence/best_overall"]] == f32(s["best_overall"] for s in live["statuses"])
    assert [e[1] for e in got["timing/cycle_s"]] == f32(log["timing"]["cycle_s"])
    assert [e[1] for e in got["loss/forward_model"]] == f32(log["losses"]["forward_model"])
    net = log["weights"][log["weights"]["network"] == "locomotion->tool"]
    assert [e[:2] for e in got["goal_proposal/locomotion/tool/positives"]] == list(
        zip(net["env_steps"], f32(net["positives"])))


def test_live_and_exported_tensorboard_agree(live):
    """The live run and the export of its log: the same tags, each with the same steps and
    values (float32 in TensorBoard)."""
    a, b = events(live["tb"]), events(live["export"])
    assert set(a) == set(b)
    for tag in sorted(b):
        assert [(s, v) for s, v, _ in a[tag]] == [(s, v) for s, v, _ in b[tag]], tag


def test_the_status_carries_the_records_the_cycle_logged(live):
    """The status's allocation, planner, losses and timing are the cycle's log messages, its
    goal_proposal the weights message without the weights."""
    messages, _ = cwyc._cwyc.read_log_messages(
        str(live["run"] / "log.mcap"),
        ["/allocation", "/planner", "/losses", "/timing", "/goal_proposal/weights"])
    logged = {}
    for _, topic, _, text in messages:
        logged.setdefault(topic, []).append(json.loads(text))
    statuses = live["statuses"]
    for key in ["allocation", "planner", "losses", "timing"]:
        assert [s[key] for s in statuses] == logged[f"/{key}"], key
    assert [s["goal_proposal"] for s in statuses] == [
        [{k: v for k, v in n.items() if k != "min_abs"} for n in m["networks"]]
        for m in logged["/goal_proposal/weights"]]
    # The keys of before stay, with their meaning.
    for s in statuses:
        assert s["timing"]["cycle"] == s["allocation"]["cycle"] == s["cycle"]
        assert s["planner"]["env_steps"] == s["losses"]["env_steps"] == s["env_steps"]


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


def test_live_and_export_agree_on_every_field(live, tmp_path):
    """A status whose records hold what the tiny run never logs (G's losses, a missing
    value), written as a log with the records as its messages: the export's scalars of it
    are the live scalars of the status."""
    s = json.loads(json.dumps(live["statuses"][-1]))
    s["best_overall"] = s["overall"]  # the export's is the running maximum of the log's
    s["losses"]["goal_proposal"] = {"tool->heavy": 0.25, "locomotion->tool": None}
    s["goal_proposal"][0]["subgoal_error"] = None
    tasks = list(s["competence"])
    competence = {"cycle": s["cycle"], "env_steps": s["env_steps"], "per_task": s["competence"],
                  "overall": s["overall"]}
    weights = {"cycle": s["cycle"], "env_steps": s["env_steps"],
               "networks": [dict(n, min_abs=[]) for n in s["goal_proposal"]]}
    records = [("/meta", {"tasks": tasks}), ("/competence", competence),
               ("/allocation", s["allocation"]), ("/planner", s["planner"]),
               ("/losses", s["losses"]), ("/timing", s["timing"]),
               ("/goal_proposal/weights", weights)]
    path = tmp_path / "log.mcap"
    cwyc._cwyc._write_raw_log(str(path), [(t, 0, json.dumps(m).encode()) for t, m in records])
    table = cwyc.log.scalars(path)
    assert list(table.index) == [s["env_steps"]]
    live_scalars = cwyc.callbacks.scalars(s)
    assert live_scalars == table.iloc[0].dropna().to_dict()
    assert live_scalars["loss/goal_proposal/tool/heavy"] == 0.25
    assert "loss/goal_proposal/locomotion/tool" not in live_scalars
    net = s["goal_proposal"][0]
    assert f"goal_proposal/{net['current']}/{net['next']}/subgoal_error" not in live_scalars
    assert f"goal_proposal/{net['current']}/{net['next']}/positives" in live_scalars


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
    # Every scalar of the exported log, under the same tags at the same steps with the same
    # values (W&B keeps float64): the table's non-NaN cells of each step are the row.
    table = cwyc.log.scalars(live["run"])
    assert sorted(rows) == list(table.index)
    for step, row in rows.items():
        want = table.loc[step].dropna().to_dict()
        assert {k: v for k, v in row.items() if not k.startswith("_")} == want, step
    for family in FAMILIES:
        assert any(t.startswith(family) for t in rows[max(rows)]), family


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
        with pytest.raises(cwyc.ConfigError, match="planner is not the record of /planner"):
            tb(dict(a, planner={"rows": {}}))
        with pytest.raises(cwyc.ConfigError, match="allocation: .*probability.tool"):
            tb(dict(a, allocation=dict(a["allocation"], probability={"tool": "high"})))
        with pytest.raises(cwyc.ConfigError, match="goal_proposal"):
            tb(dict(a, goal_proposal=[{"current": "tool"}]))
    # A status of an older cwyc (competence and timing only) still logs what it has.
    old = {k: a[k] for k in ["cycle", "env_steps", "competence", "overall", "best_overall",
                             "timing"]}
    assert cwyc.callbacks.scalars(old) == {
        t: v for t, v in cwyc.callbacks.scalars(a).items()
        if t.startswith(("competence/", "timing/"))}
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

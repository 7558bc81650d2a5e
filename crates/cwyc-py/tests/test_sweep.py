"""cwyc.sweep on a local Ray Tune (2 CPUs), cwyc.aggregate and the figures of a sweep."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

import cwyc
from cwyc import sweep
from cwyc.aggregate import aggregate, table
from cwyc.figures import make_figures

from conftest import TINY, same_learning

# Two presets × two seeds of tiny runs (seconds each), one report to Tune per cycle.
STEPS = 2000
SPEC = {
    "name": "tiny",
    "presets": ["cwyc", "random-goals"],
    "seeds": 2,
    "steps": STEPS,
    "threads": 1,
    "report_every": 1,
    "overrides": TINY,
}


def write_spec(path, spec):
    """``spec`` as TOML (nested keys quoted, values as cwyc's TOML literals)."""
    lines = []
    tables = {}
    for k, v in spec.items():
        if isinstance(v, dict):
            tables[k] = v
        else:
            lines.append(f"{k} = {cwyc.training.toml_literal(v)}")
    for name, t in tables.items():
        lines.append(f"[{name}]")
        lines += [f'"{k}" = {cwyc.training.toml_literal(v)}' for k, v in t.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_a_spec_expands_into_presets_seeds_and_variants():
    spec = sweep.load_spec({**SPEC, "grid": {"agent.sac.lr": [1e-3, 3e-4]}, "seeds": [4, 9]})
    assert len(spec.trials) == 2 * 2 * 2
    assert [t.index for t in spec.trials] == list(range(8))
    assert len({t.name for t in spec.trials}) == 8
    t = spec.trials[0]
    assert (t.preset, t.seed, t.variant) == ("cwyc", 4, {"agent.sac.lr": 1e-3})
    assert t.name == "cwyc-lr=0.001-seed4" and t.group == "cwyc lr=0.001"
    assert t.overrides == {**TINY, "agent.sac.lr": 1e-3}
    # Each group holds the seeds of one preset and variant.
    groups = {}
    for t in spec.trials:
        groups.setdefault(t.group, []).append(t.seed)
    assert list(groups.values()) == [[4, 9]] * 4


REPO = Path(__file__).resolve().parents[3]


@pytest.mark.parametrize("name", ["fig3.toml", "held-mass.toml"])
def test_the_repositorys_example_specs_are_valid(name):
    spec = sweep.load_spec(REPO / "sweeps" / name)
    assert len(spec.trials) == {"fig3.toml": 15, "held-mass.toml": 9}[name]
    if name == "fig3.toml":
        assert {t.preset for t in spec.trials} == {"cwyc", "sac", "crafted", "no-surprise",
                                                    "random-goals"}
        assert all(t.steps == 10_000_000 for t in spec.trials)


def test_sampled_search_is_drawn_from_the_specs_seed():
    s = {**SPEC, "presets": ["cwyc"], "seeds": 1,
         "sample": {"num_samples": 5, "seed": 3,
                    "agent.sac.lr": {"loguniform": [1e-4, 1e-2]},
                    "agent.sac.batch_size": {"choice": [64, 128]}}}
    a, b = sweep.expand(s), sweep.expand(s)
    assert a == b and len(a) == 5
    lrs = [t.variant["agent.sac.lr"] for t in a]
    assert all(1e-4 <= x <= 1e-2 for x in lrs) and len(set(lrs)) == 5
    assert {t.variant["agent.sac.batch_size"] for t in a} <= {64, 128}
    other = sweep.expand({**s, "sample": {**s["sample"], "seed": 4}})
    assert [t.variant for t in other] != [t.variant for t in a]


@pytest.mark.parametrize(
    "change, message",
    [
        ({"presets": ["cwyc", "cwcy"]}, "unknown agent preset 'cwcy'"),
        ({"seedz": 3}, "unknown field 'seedz'"),
        ({"overrides": {**TINY, "agent.sac.lrr": 1e-3}}, "lrr"),
        ({"grid": {"agent.sac.hidden": [[32, 32], "wide"]}}, "agent.sac.hidden"),
        ({"grid": {"agent.sac.lr": 1e-3}}, "grid.agent.sac.lr must be a non-empty list"),
        ({"sample": {"num_samples": 2, "agent.sac.lr": {"normal": [0, 1]}}}, "sample.agent.sac.lr"),
        ({"threads": 0}, "threads"),
        ({"env": "kitchen"}, "kitchen"),
    ],
)
def test_a_bad_spec_fails_before_any_trial_starts_naming_the_problem(tmp_path, change, message):
    spec_path = write_spec(tmp_path / "bad.toml", {**SPEC, **change})
    out = tmp_path / "out"
    with pytest.raises(cwyc.ConfigError, match=message.replace("[", r"\[").replace(".", r"\.")):
        sweep.run(spec_path, out)
    assert not out.exists(), "a rejected sweep wrote files"
    # The command line says the same, with exit code 2, before Ray is started.
    p = subprocess.run([sys.executable, "-m", "cwyc.sweep", str(spec_path), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert message.split("'")[0] in p.stderr and "bad.toml" in p.stderr, p.stderr
    assert not out.exists()


def test_a_sweep_directory_holding_another_sweep_is_refused(tmp_path):
    out = tmp_path / "out"
    sweep._prepare_out(sweep.load_spec(SPEC), str(out))
    before = (out / "sweep.json").read_text()
    with pytest.raises(cwyc.RunDirError, match="holds another sweep"):
        sweep.run({**SPEC, "seeds": 3}, out)
    assert (out / "sweep.json").read_text() == before


def test_a_2x2_sweep_finishes_reports_to_tune_and_aggregates(ray_local, tmp_path):
    out = tmp_path / "sweep"
    results = sweep.run(SPEC, out, verbose=0)
    assert len(results) == 4
    assert all(r.error is None for r in results), [r.error for r in results]
    tasks = cwyc.Arena().task_names
    by_name = {}
    for r in results:
        name = r.config["trial"]["name"]
        history = r.metrics_dataframe
        summary = cwyc.read_summary(out / "runs" / name)
        assert summary["finished"] and summary["env_steps"] >= STEPS
        # One report per cycle, the last one the run's final competences.
        assert list(history["cycle"]) == list(range(1, summary["cycles"] + 1))
        last = history.iloc[-1]
        assert last["overall"] == pytest.approx(summary["final_overall"])
        for task in tasks:
            assert last[f"competence/{task}"] == pytest.approx(summary["final_competence"][task])
        # Tune's checkpoint is a marker of the run's own newest checkpoint.
        with r.checkpoint.as_directory() as d:
            marker = json.loads(open(os.path.join(d, "run.json")).read())
        assert marker["cycle"] == summary["cycles"]
        by_name[name] = summary
    assert sorted(by_name) == sorted(t.name for t in sweep.expand(SPEC))

    frame = table(out)
    assert list(frame["trial"]) == [t.name for t in sweep.expand(SPEC)]
    assert set(frame["status"]) == {"finished"}
    path = aggregate(out)
    on_disk = pd.read_csv(path)
    assert len(on_disk) == 4 and {"final/locomotion", "best/heavy", "final_overall"} <= set(on_disk)
    for _, row in on_disk.iterrows():
        assert row["final_overall"] == pytest.approx(by_name[row["trial"]]["final_overall"])

    written = make_figures([str(out)], str(tmp_path / "fig"), value_map=False)
    assert os.path.getsize(written["competence"]) > 0
    p = subprocess.run([sys.executable, "-m", "cwyc.aggregate", str(out), "--out",
                        str(tmp_path / "t.csv")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert pd.read_csv(tmp_path / "t.csv").equals(on_disk)

    # The same command again restores the finished experiment and trains nothing more.
    again = sweep.run(SPEC, out, verbose=0)
    assert len(again) == 4 and all(r.error is None for r in again)
    for name, summary in by_name.items():
        assert cwyc.read_summary(out / "runs" / name)["cycles"] == summary["cycles"]


def _newest_cycle(run_dir):
    d = run_dir / "checkpoints"
    cycles = [int(n.split("-")[1]) for n in os.listdir(d) if n.startswith("cycle-")] if d.is_dir() else []
    return max(cycles, default=0)


def test_a_killed_sweep_is_restored_and_its_trial_continues_bit_identically(tmp_path):
    # One trial long enough to be killed in the middle (checkpoint every cycle).
    spec = {**SPEC, "presets": ["cwyc"], "seeds": [5], "steps": 12000}
    spec_path = write_spec(tmp_path / "one.toml", spec)
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "cwyc.sweep", str(spec_path), "--out", str(out),
           "--num-cpus", "2", "--quiet"]
    trial = sweep.expand(spec)[0]
    run_dir = out / "runs" / trial.name
    first = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 300
    while _newest_cycle(run_dir) < 2:
        assert first.poll() is None, first.stdout.read()
        assert time.monotonic() < deadline, "no checkpoint in 300 s"
        time.sleep(0.2)
    # SIGKILL the driver, Ray and the trial's worker: nothing gets to clean up.
    os.killpg(first.pid, signal.SIGKILL)
    first.wait()
    killed_at = _newest_cycle(run_dir)
    if (run_dir / "summary.json").exists():
        assert not cwyc.read_summary(run_dir)["finished"]

    second = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert second.returncode == 0, second.stdout + second.stderr
    assert "restoring the sweep" in second.stderr
    summary = cwyc.read_summary(run_dir)
    assert summary["finished"] and summary["cycles"] > killed_at

    # The restored trial's log equals that of the same run trained without interruption.
    straight = tmp_path / "straight"
    cwyc.train(trial.preset, steps=trial.steps, seed=trial.seed, overrides=trial.overrides,
               run_dir=straight, threads=2)
    same_learning(cwyc.read_log(run_dir / "log.mcap"), cwyc.read_log(straight / "log.mcap"))


def test_one_trial_of_a_slurm_array_runs_without_ray_and_a_signal_exits_3(tmp_path):
    spec = {**SPEC, "presets": ["cwyc"], "seeds": [2], "steps": 40000}
    spec_path = write_spec(tmp_path / "one.toml", spec)
    out = tmp_path / "sweep"
    listed = subprocess.run([sys.executable, "-m", "cwyc.sweep", str(spec_path), "--out",
                             str(out), "--list"], capture_output=True, text=True, timeout=120)
    assert listed.returncode == 0 and listed.stdout.split("\t")[:2] == ["0", "cwyc-seed2"]
    assert not out.exists(), "--list wrote files"
    p = subprocess.Popen([sys.executable, "-m", "cwyc.sweep", str(spec_path), "--out", str(out),
                          "--trial", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    run_dir = out / "runs" / "cwyc-seed2"
    deadline = time.monotonic() + 300
    while _newest_cycle(run_dir) < 1:
        assert p.poll() is None, p.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.1)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=300)
    assert p.returncode == sweep.EXIT_INTERRUPTED, err
    summary = cwyc.read_summary(run_dir)
    assert not summary["finished"]
    assert _newest_cycle(run_dir) == summary["cycles"], "the stop wrote no checkpoint"


def test_a_sweep_of_your_own_environment_names_it_by_factory(tmp_path):
    spec = {
        "name": "own",
        "presets": ["cwyc"],
        "seeds": [3],
        "steps": 300,
        "env": "test_own_env:PointMass",
        "world": {"goal_spaces": {"reach": ["agent.x", "agent.y"], "push": ["box.x", "box.y"]},
                  "coordinate_names": ["agent.x", "agent.y", "box.x", "box.y"],
                  "delta": 0.15, "hold_steps": 2, "episode_len": 25},
        "overrides": {"agent.rollouts": 2, "agent.goal_margin": 0.05, "agent.sac.hidden": [16],
                      "agent.sac.train_iterations": 4, "agent.forward_model.iterations": 2},
    }
    (trial,) = sweep.expand(spec)
    assert trial.world["delta"] == 0.15 and sweep.Trial.from_dict(trial.to_dict()) == trial
    summary = sweep.run_trial(trial, tmp_path / "sweep", threads=1)
    assert summary["world"] == "python" and summary["env_steps"] >= 300
    config = (tmp_path / "sweep" / "runs" / trial.name / "config.toml").read_text()
    assert 'factory = "test_own_env:PointMass"' in config
    # Run again (a requeued trial): it resumes, it does not start over.
    again = sweep.run_trial(trial, tmp_path / "sweep", threads=1)
    assert again["cycles"] == summary["cycles"]
    for change, message in [
        ({"env": "no_such_module_here:Env"}, "cannot import"),
        ({"world": {**spec["world"], "colour": "red"}}, "unknown key 'colour'"),
        ({"overrides": {"env.episode_len": 10}}, "comes from the environment"),
        ({"env": None}, "world: only with your own environment"),
    ]:
        bad = {**spec, **change}
        bad = {k: v for k, v in bad.items() if v is not None}
        with pytest.raises(cwyc.ConfigError, match=message):
            sweep.expand(bad)


def test_steps_and_set_on_the_command_line_make_a_smoke_run_and_list_shows_the_budget(tmp_path):
    spec_path = write_spec(tmp_path / "tiny.toml", {**SPEC, "steps": 40000})
    out = tmp_path / "smoke"

    def cli(*extra):
        return subprocess.run([sys.executable, "-m", "cwyc.sweep", str(spec_path), "--out",
                               str(out), *extra], capture_output=True, text=True, timeout=300)

    # --list: one line per trial on stdout (with its budget), header and total on stderr.
    listed = cli("--list")
    assert listed.returncode == 0, listed.stderr
    rows = [line.split("\t") for line in listed.stdout.splitlines()]
    assert len(rows) == 4 and {r[4] for r in rows} == {"40000"}
    assert listed.stderr.splitlines()[0].split("\t") == ["index", "name", "preset", "seed",
                                                         "steps", "variant"]
    assert "4 trials, 160 000 env steps in all" in listed.stderr
    smoke = cli("--list", "--steps", "400", "--set", "agent.sac.lr=1e-3")
    assert smoke.returncode == 0, smoke.stderr
    assert {line.split("\t")[4] for line in smoke.stdout.splitlines()} == {"400"}
    assert "1 600 env steps in all" in smoke.stderr
    # The preset's budget when the spec has none (the arena's cwyc: 10^7).
    no_budget = write_spec(tmp_path / "nobudget.toml",
                           {k: v for k, v in SPEC.items() if k != "steps"})
    listed = subprocess.run([sys.executable, "-m", "cwyc.sweep", str(no_budget), "--out",
                             str(out), "--list"], capture_output=True, text=True, timeout=300)
    assert listed.returncode == 0, listed.stderr
    budgets = {line.split("\t")[4] for line in listed.stdout.splitlines()}
    assert len(budgets) == 1 and int(budgets.pop()) > 40000
    # A trial of the smoke sweep trains with the command line's budget and key.
    ran = cli("--trial", "0", "--steps", "400", "--set", "agent.sac.lr=1e-3")
    assert ran.returncode == 0, ran.stderr
    config = (out / "runs" / "cwyc-seed0" / "config.toml").read_text()
    assert "steps = 400" in config and "lr = 0.001" in config
    assert cwyc.read_summary(out / "runs" / "cwyc-seed0")["env_steps"] >= 400
    # The same --out with the spec's own settings is another sweep: refused, named.
    other = cli("--trial", "0")
    assert other.returncode == 2 and "holds another sweep" in other.stderr
    # Bad command-line values are errors naming them.
    bad = cli("--list", "--set", "agent.sac.lr")
    assert bad.returncode == 2 and "expected KEY=VALUE" in bad.stderr
    unknown = cli("--list", "--set", "agent.sac.no_such_key=1")
    assert unknown.returncode == 2 and "no_such_key" in unknown.stderr
    assert cli("--list", "--set", "steps=5").returncode == 2


# The [tune] table: Tune's metric, mode and ASHA. Your own world (test_own_env's point mass,
# 25-step episodes) reports competences from its first cycles, so trials differ early.
OWN_WORLD = {
    "env": "test_own_env:PointMass",
    "world": {"goal_spaces": {"reach": ["agent.x", "agent.y"], "push": ["box.x", "box.y"]},
              "coordinate_names": ["agent.x", "agent.y", "box.x", "box.y"],
              "delta": 0.15, "hold_steps": 2, "episode_len": 25},
    "overrides": {"agent.rollouts": 2, "agent.goal_margin": 0.05, "agent.sac.hidden": [16],
                  "agent.sac.train_iterations": 4, "agent.forward_model.iterations": 2,
                  "run.checkpoint_every": 1},
}
ASHA = {"metric": "competence/reach", "scheduler": "asha", "grace_period": 300,
        "reduction_factor": 2}


def test_the_tune_table_fills_its_defaults_and_goes_into_sweep_json():
    spec = sweep.load_spec({**SPEC, "tune": {"metric": "competence/heavy", "scheduler": "asha",
                                             "grace_period": 500}})
    assert spec.tune == {"metric": "competence/heavy", "mode": "max", "scheduler": "asha",
                         "time_attr": "env_steps", "max_t": STEPS, "grace_period": 500,
                         "reduction_factor": 4, "brackets": 1}
    assert spec.to_dict()["tune"] == spec.tune
    # Without the table, sweep.json is what it was before the table existed.
    assert "tune" not in sweep.load_spec(SPEC).to_dict()
    only_metric = sweep.load_spec({**SPEC, "tune": {"metric": "best_overall", "mode": "min"}})
    assert only_metric.tune == {"metric": "best_overall", "mode": "min"}
    cycles = sweep.load_spec({**SPEC, "tune": {**ASHA, "metric": "overall", "time_attr": "cycle",
                                               "max_t": 9, "grace_period": 3}})
    assert (cycles.tune["time_attr"], cycles.tune["max_t"]) == ("cycle", 9)
    own = sweep.load_spec({**SPEC, **OWN_WORLD, "presets": ["cwyc"], "tune": ASHA})
    assert own.tune["metric"] == "competence/reach" and own.tune["max_t"] == STEPS


@pytest.mark.parametrize(
    "tune, message",
    [
        ({"metrik": "overall"}, "tune: unknown key 'metrik'"),
        ({"metric": "competence/hammer"}, "tune.metric 'competence/hammer' is not reported by "
                                          "trial cwyc-seed0 (it reports overall, best_overall, "
                                          "competence/locomotion"),
        ({"metric": "env_steps"}, "tune.metric 'env_steps' is not reported"),
        ({"mode": "maximum"}, "tune.mode"),
        ({"scheduler": "hyperband"}, "unknown scheduler 'hyperband'"),
        ({"scheduler": "pbt"}, "cannot honestly continue"),
        ({"search_alg": "optuna"}, "tune.search_alg is refused"),
        ({"scheduler": "asha"}, "tune.grace_period is required"),
        ({"scheduler": "asha", "grace_period": 5000}, "tune.grace_period 5000 is above tune.max_t 2000"),
        ({"scheduler": "asha", "grace_period": 100, "reduction_factor": 1}, "tune.reduction_factor must be > 1"),
        ({"scheduler": "asha", "grace_period": 100, "reduction_factor": True}, "tune.reduction_factor must be a finite number"),
        ({"scheduler": "asha", "grace_period": 10, "time_attr": "cycle"}, "tune.max_t is required with time_attr = 'cycle'"),
        ({"scheduler": "asha", "grace_period": 10, "time_attr": "seconds"}, "tune.time_attr"),
        ({"grace_period": 100}, "tune.grace_period: a setting of scheduler = 'asha'"),
        ("asha", "tune must be a table"),
    ],
)
def test_a_bad_tune_table_is_refused_naming_the_problem(tune, message):
    with pytest.raises(cwyc.ConfigError, match=re.escape(message)):
        sweep.load_spec({**SPEC, "tune": tune})


def test_a_bad_tune_table_on_the_command_line_exits_2_before_ray(tmp_path):
    path = tmp_path / "bad.toml"
    write_spec(path, SPEC)
    path.write_text(path.read_text() + '[tune]\nmetric = "competence/hamer"\n')
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "cwyc.sweep", str(path), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "competence/hamer" in p.stderr and "bad.toml" in p.stderr, p.stderr
    assert not out.exists()


def test_asha_stops_a_poor_trial_early_from_the_metric_each_report_gives_tune(ray_local, tmp_path):
    # Four seeds; each trial asks for both CPUs, so they run one after the other, in order, and
    # each later trial meets the rungs the earlier ones set (300, 600, 1200 env steps).
    steps = 1500
    spec = {**SPEC, **OWN_WORLD, "presets": ["cwyc"], "seeds": 4, "steps": steps, "threads": 2,
            "tune": ASHA}
    out = tmp_path / "asha"
    results = sweep.run(spec, out, verbose=0)
    assert all(r.error is None for r in results), [r.error for r in results]
    rungs = [300, 600, 1200]
    histories = {}
    stopped = []
    for r in sorted(results, key=lambda r: r.config["trial"]["index"]):
        name = r.config["trial"]["name"]
        history = r.metrics_dataframe
        histories[name] = history
        summary = cwyc.read_summary(out / "runs" / name)
        # Every report reached Tune with the named metric, one per cycle, the last the run's.
        assert list(history["cycle"]) == list(range(1, summary["cycles"] + 1))
        assert history["competence/reach"].iloc[-1] == pytest.approx(
            summary["final_competence"]["reach"])
        if summary["finished"]:
            assert summary["env_steps"] >= steps
            continue
        stopped.append(name)
        # Stopped by ASHA at a rung: its last report is its first at or past the rung ...
        t = list(history["env_steps"])
        rung = max(m for m in rungs if t[-1] >= m)
        assert len(t) == 1 or t[-2] < rung, (name, t[-2:], rung)
        # ... below what an earlier trial had there.
        value = history["competence/reach"].iloc[-1]
        earlier = [h[h["env_steps"] >= rung]["competence/reach"].iloc[0]
                   for h in list(histories.values())[:-1]]
        assert any(e > value for e in earlier), (name, value, earlier)
        # It stopped as cwyc.train stops on an interrupt: checkpoint and summary of its last cycle.
        assert _newest_cycle(out / "runs" / name) == summary["cycles"] == len(history)
    assert stopped, "ASHA stopped no trial: " + ", ".join(
        f"{n}: {list(h['competence/reach'].round(2))}" for n, h in histories.items())
    assert len(stopped) < 4
    frame = table(out)
    assert set(frame[frame["trial"].isin(stopped)]["status"]) == {"stopped"}

"""cwyc.figures from the tiny run: every figure is written, from the logged numbers."""

import subprocess
import sys

import numpy as np
import pytest

import cwyc
from cwyc import figures

PNG = b"\x89PNG\r\n\x1a\n"
ALL = ["competence", "allocation", "planner", "weights", "subgoal_error", "value_map",
       "reachability"]


@pytest.fixture(scope="module")
def with_reachability(tiny_run):
    run_dir = tiny_run[0]
    m = cwyc.reachability(run_dir, "heavy", grid=3, starts=2, threads=2,
                          out=run_dir / "reachability.json")
    return run_dir, m


def test_reachability_map(with_reachability):
    run_dir, m = with_reachability
    assert m["task"] == "heavy" and m["grid"] == 3 and m["starts"] == 2
    success = np.asarray(m["success"])
    assert success.shape == (3, 3) and ((0 <= success) & (success <= 1)).all()
    assert m["coverage"] == pytest.approx(success.mean())
    assert cwyc.read_summary(run_dir)["env_steps"] == m["env_steps"]
    with pytest.raises(cwyc.ConfigError, match="unknown task"):
        cwyc.reachability(run_dir, "nope", grid=2, starts=1)


def test_evaluate(tiny_run):
    report = cwyc.evaluate(tiny_run[0], episodes=2, threads=2)
    assert report["env_steps"] == tiny_run[1]["env_steps"]
    assert set(report["tasks"]) == set(tiny_run[1]["final_competence"])
    assert all(t["episodes"] == 2 and 0 <= t["success"] <= 1 for t in report["tasks"].values())
    assert report == cwyc.evaluate(tiny_run[0], episodes=2, threads=1)
    assert report["policy"] == "learned"
    scripted = cwyc.evaluate(tiny_run[0], episodes=2, policy="scripted")
    assert scripted["policy"] == "scripted"
    for t in scripted["tasks"].values():
        assert all(0 <= link["handed_over"] <= link["reached"] for link in t["links"])
    with pytest.raises(cwyc.ConfigError):
        cwyc.evaluate(tiny_run[0], episodes=0)
    with pytest.raises(cwyc.ConfigError, match="unknown policy"):
        cwyc.evaluate(tiny_run[0], episodes=1, policy="magic")


def test_goal_value_map(tiny_run, tiny_log):
    w = tiny_log["weights"]
    net = w[w["cycle"] == w["cycle"].max()].sort_values("positives").iloc[-1]
    vm = cwyc.goal_value_map(tiny_run[0], net["current"], net["next"], grid=9)
    assert vm["value"].shape == (9, 9) and np.isfinite(vm["value"]).all()
    assert len(vm["xs"]) == 9 and vm["xs"][0] == pytest.approx(-vm["xs"][-1])
    arena = cwyc.Arena()
    goal = arena.tasks[arena.task_names.index(net["current"])]
    assert vm["varied"] == goal["goal_coordinates"]
    assert len(vm["state"]) == len(vm["coordinates"]) and len(vm["proposed"]) == 2
    assert vm["positives"] == net["positives"]
    assert vm["env_steps"] == tiny_run[1]["env_steps"]
    with pytest.raises(cwyc.ConfigError, match="nope"):
        cwyc.goal_value_map(tiny_run[0], "nope", "tool")


def test_every_figure_is_written(with_reachability, tmp_path):
    run_dir, _ = with_reachability
    written = figures.make_figures([str(run_dir)], str(tmp_path), value_grid=15)
    assert sorted(written) == sorted(ALL)
    for name in ALL:
        data = (tmp_path / f"{name}.png").read_bytes()
        assert data.startswith(PNG) and len(data) > 5000, name


def test_figures_are_drawn_from_the_logged_numbers(tiny_log):
    run = figures.Run(dir="x", log=tiny_log)
    x, mean, lo, hi = figures._band([tiny_log["competence"]], "overall")
    np.testing.assert_array_equal(x, tiny_log["competence"]["env_steps"])
    np.testing.assert_array_equal(mean, tiny_log["competence"]["overall"])
    # Two seeds: mean and min-max band on a common grid.
    comp = tiny_log["competence"]
    other = comp.assign(overall=comp["overall"] + 0.5)
    x, mean, lo, hi = figures._band([comp, other], "overall", points=50)
    np.testing.assert_allclose(hi - lo, 0.5, atol=1e-9)
    np.testing.assert_allclose(mean, lo + 0.25, atol=1e-9)
    top = figures._top_networks(run, 2)
    last = tiny_log["weights"]["cycle"].max()
    assert (top["cycle"] == last).all()
    w = tiny_log["weights"]
    assert top["positives"].iloc[0] == w[w["cycle"] == last]["positives"].max()


def test_subgoal_error_plot_needs_the_logged_measurement(tiny_run, tmp_path):
    run = figures.load_runs([str(tiny_run[0])])[0]
    groups = figures.group_runs([run])
    assert figures.plot_subgoal_error(groups, str(tmp_path / "s.png"))
    assert (tmp_path / "s.png").read_bytes().startswith(PNG)
    assert figures._delta(run) == 1.0
    # A log from before the measurement (no such fields): no figure rather than an empty one.
    old = run.log["weights"].drop(columns=["subgoal_error", "subgoal_within"])
    run.log["weights"] = old
    assert figures.plot_subgoal_error(groups, str(tmp_path / "t.png")) is None
    assert not (tmp_path / "t.png").exists()


def test_several_runs_and_presets_group(tiny_run, tmp_path):
    runs = figures.load_runs([str(tiny_run[0]), str(tiny_run[0])])
    groups = figures.group_runs(runs)
    assert [g.label for g in groups] == ["cwyc"] and len(groups[0].runs) == 2
    out = figures.plot_competence(groups, str(tmp_path / "c.png"))
    assert out and (tmp_path / "c.png").stat().st_size > 5000


def test_command_line(tiny_run, tmp_path):
    out = tmp_path / "figs"
    r = subprocess.run(
        [sys.executable, "-m", "cwyc.figures", str(tiny_run[0]), "--out", str(out),
         "--no-value-map"],
        capture_output=True, text=True, timeout=120,
    )
    assert r.returncode == 0, r.stderr
    for name in ["competence", "allocation", "planner", "weights"]:
        assert (out / f"{name}.png").stat().st_size > 5000
        assert f"{name}:" in r.stdout
    r = subprocess.run([sys.executable, "-m", "cwyc.figures", "--out", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "RUN_DIR" in r.stderr


def test_chosen_networks(tiny_run, tmp_path):
    written = figures.make_figures(
        [str(tiny_run[0])], str(tmp_path), networks=["tool->heavy", "locomotion->tool"],
        value_grid=9,
    )
    assert {"weights", "value_map"} <= set(written)
    run = figures.load_runs([str(tiny_run[0])])[0]
    picked = figures._top_networks(run, 3, ["tool->heavy", "locomotion->tool", "nope->x"])
    assert picked["network"].tolist() == ["tool->heavy", "locomotion->tool"]


def test_folders_without_a_log_are_skipped(tiny_run, tmp_path):
    (tmp_path / "figures").mkdir()
    runs = figures.load_runs([str(tiny_run[0]) + "/", str(tmp_path / "figures")])
    assert len(runs) == 1
    with pytest.raises(FileNotFoundError):
        figures.load_runs([str(tmp_path / "figures")])


def test_a_junk_newest_checkpoint_is_skipped_with_a_warning(tiny_run, tmp_path):
    # `echo hi > D/checkpoints/cycle-99999999`: no checkpoint; every analysis uses the newest
    # real one and says what it skipped (as resume does).
    import shutil
    import warnings

    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run[0], run_dir)
    (run_dir / "checkpoints" / "cycle-99999999").write_text("hi\n")
    skipped = r"cycle-99999999 is not a checkpoint \(not a directory\); skipped"
    with pytest.warns(RuntimeWarning, match=skipped):
        report = cwyc.evaluate(run_dir, episodes=1)
    assert report["env_steps"] == tiny_run[1]["env_steps"]
    with pytest.warns(RuntimeWarning, match=skipped):
        cwyc.reachability(run_dir, "heavy", grid=2, starts=1)
    # Without one, no warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cwyc.evaluate(tiny_run[0], episodes=1)


# -- one vocabulary (issue 38, item 6) --------------------------------------------------------


def test_command_line_defaults_out_to_the_run_figures_folder(tiny_run, tmp_path):
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run[0], run_dir)
    r = subprocess.run([sys.executable, "-m", "cwyc.figures", str(run_dir), "--no-value-map"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert (run_dir / "figures" / "competence.png").read_bytes().startswith(PNG)
    assert f"competence: {run_dir / 'figures' / 'competence.png'}" in r.stdout
    # Several runs have no one folder of their own: --out is asked for.
    r = subprocess.run([sys.executable, "-m", "cwyc.figures", str(run_dir), str(run_dir)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--out is required with several run directories" in r.stderr


def _captured(monkeypatch):
    figs = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: figs.append(fig) or path)
    return figs


def test_planner_arrows_point_from_the_predecessor_to_the_task_as_cwyc_graphs_dot(tiny_run, monkeypatch):
    """``cwyc graph`` writes ``"tool" -> "heavy"`` for B(heavy, tool): planner.png's arrow
    runs the same way, from the predecessor's node to the task's."""
    import pandas as pd
    from matplotlib.patches import FancyArrowPatch

    tasks = ["locomotion", "tool", "heavy"]
    b = pd.DataFrame(
        [[1.0, 0.0, 0.0, 0.0], [0.1, 0.9, 0.0, 0.0], [0.0, 0.0, 0.8, 0.2]],
        index=tasks, columns=["start", *tasks],
    )
    # Self-loops (B(heavy, heavy) = 0.2) are left out.
    assert figures.planner_edges(b) == [("start", "locomotion", 1.0), ("start", "tool", 0.1),
                                        ("locomotion", "tool", 0.9), ("tool", "heavy", 0.8)]
    figs = _captured(monkeypatch)
    monkeypatch.setattr(figures, "_mean_b", lambda g: b)
    groups = figures.group_runs(figures.load_runs([str(tiny_run[0])]))
    figures.plot_planner(groups, "unused.png")
    ax = figs[0].axes[0]
    nodes = {t.get_text(): t.get_position() for t in ax.texts if t.get_text() in ["start", *tasks]}
    arrows = [p._posA_posB for p in ax.patches if isinstance(p, FancyArrowPatch)]
    assert len(arrows) == 4
    assert (nodes["tool"], nodes["heavy"]) in [tuple(map(tuple, a)) for a in arrows]
    assert (nodes["heavy"], nodes["tool"]) not in [tuple(map(tuple, a)) for a in arrows]


def _value_map(proposed, half=5.0):
    xs = np.linspace(-4.5, 4.5, 10)
    value = -np.add.outer(xs**2, (xs - 2.5) ** 2).astype(np.float32)  # max at x = 2.5, y = 0.5
    return {"xs": xs.tolist(), "ys": xs.tolist(), "value": value, "proposed": proposed,
            "varied": ["tool.x", "tool.y"], "state": [0.0] * 4, "coordinates": ["agent.x", "agent.y", "tool.x", "tool.y"],
            "positives": 7, "env_steps": 100, "current": "tool", "next": "heavy"}


def test_value_map_explains_a_proposed_goal_away_from_the_grid_max(tiny_run, monkeypatch):
    best = _value_map([0.0, 0.0])
    r, c = np.unravel_index(int(np.argmax(best["value"])), best["value"].shape)
    at_max = [best["xs"][c], best["ys"][r]]
    assert figures.value_map_note(_value_map(at_max), 5.0) is None
    note = figures.value_map_note(_value_map([-4.0, -4.0]), 5.0)
    assert note is not None and "grid max" in note and "Eq. S10" in note and "outside" not in note
    assert "outside the arena" in figures.value_map_note(_value_map([9.0, -4.0]), 5.0)
    # The figure carries it, in the panel of that network.
    import cwyc.training

    figs = _captured(monkeypatch)
    monkeypatch.setattr(cwyc.training, "goal_value_map", lambda *a, **k: _value_map([-4.0, -4.0]))
    groups = figures.group_runs(figures.load_runs([str(tiny_run[0])]))
    assert figures.plot_value_map(groups, "unused.png", top=1, grid=10)
    texts = [t.get_text() for t in figs[0].axes[0].texts]
    assert note in texts

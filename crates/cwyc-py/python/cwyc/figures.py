"""The paper's figures from run directories, as PNG files (matplotlib, Agg backend).

Command line::

    python -m cwyc.figures RUN_DIR                  # into RUN_DIR/figures
    python -m cwyc.figures RUN_DIR [RUN_DIR ...] --out DIR
    python -m cwyc.figures SWEEP_DIR --out DIR

Runs of one preset (several seeds) are drawn as the mean with a min–max band; runs of
several presets are overlaid, one colour per preset. A sweep directory (``cwyc.sweep``'s
``--out``, holding ``sweep.json``) stands for its trials' run directories, grouped by the
sweep's groups (preset and variant) instead of by preset; trials not started yet are skipped. Written files (see :func:`make_figures`):

``competence.png``
    Fig. 3a: competence per task and overall over env steps, with the arena's maximal overall
    competence (0.7 in tool-use) as a dashed line.
``allocation.png``
    Fig. 1c: the task selector's probability per task over env steps (stacked), per preset.
``planner.png``
    Fig. 3b/c: the task graph and the matrix B of the last cycle, per preset (mean over seeds);
    arrows go from the predecessor to the task, in the order a chain runs, as in
    ``cwyc graph``'s DOT.
``weights.png``
    Fig. 4a / S1: ``min(|w¹|, |w²|)`` of the goal-proposal networks with the most positives
    (or those named with ``--network CURRENT->NEXT``), as coordinate × coordinate matrices
    (first run of each preset, last logged weights).
``subgoal_error.png``
    The original's poster: each of those networks' distance between its (noiseless) subgoal
    and the ideal one against its stored positives, every run.
``value_map.png``
    Fig. 5: ``G_{current→next}`` over the arena for those networks, from the newest checkpoint
    (equi-value lines, the objects' positions, the grid's best point and G's proposed goal).
``reachability.png``
    Fig. 4b: drawn for the runs that have a ``reachability.json`` (``cwyc reachability --out
    RUN_DIR/reachability.json`` or :func:`cwyc.reachability`).

A figure whose data is missing (e.g. no weights logged for the ``sac`` preset) is skipped.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, Sequence

try:
    import tomllib as _toml
except ModuleNotFoundError:  # Python < 3.11
    import tomli as _toml  # type: ignore[no-redef]

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.patches import FancyArrowPatch  # noqa: E402
from matplotlib.ticker import FuncFormatter, MaxNLocator  # noqa: E402

from . import _args  # noqa: E402
from ._cwyc import ConfigError  # noqa: E402
from .log import RunLog, planner_matrix, read_log, weight_matrix  # noqa: E402

__all__ = [
    "Run",
    "load_runs",
    "group_runs",
    "make_figures",
    "plot_competence",
    "plot_allocation",
    "plot_planner",
    "plot_weights",
    "plot_subgoal_error",
    "plot_value_map",
    "plot_reachability",
    "main",
]

DPI = 110


@dataclass
class Run:
    """One run directory, its log and (if written) summary."""

    dir: str
    log: RunLog
    summary: Optional[dict[str, Any]] = None
    reachability: Optional[dict[str, Any]] = None
    #: The sweep group (preset and variant) of a sweep's trial; ``None`` outside a sweep.
    group: Optional[str] = None

    @property
    def preset(self) -> str:
        return str(self.log.meta.get("preset") or (self.summary or {}).get("preset") or "?")

    @property
    def env_preset(self) -> str:
        meta = self.log.meta.get("env_preset")
        return str(meta or (self.summary or {}).get("env_preset") or "?")

    @property
    def seed(self) -> int:
        return int(self.log.meta.get("seed", (self.summary or {}).get("seed", 0)))

    @property
    def tasks(self) -> list[str]:
        return self.log.tasks


@dataclass
class Group:
    """The runs of one preset (and arena): one line with a band in every figure."""

    label: str
    runs: list[Run] = field(default_factory=list)


def load_runs(run_dirs: Sequence[str]) -> list[Run]:
    """Reads the log, ``summary.json`` and ``reachability.json`` of each run directory.

    Directories without a ``log.mcap`` (e.g. the figures folder itself, matched by a glob
    like ``runs/fig3/*/``) are skipped with a note on stderr; none at all is an error.
    """
    runs = []
    groups: dict[str, str] = {}
    expanded: list[str] = []
    for d in run_dirs:
        if os.path.isfile(os.path.join(d, "sweep.json")):
            from .sweep import read_sweep

            for t in read_sweep(d)["trials"]:
                run_dir = os.path.join(d, "runs", t["name"])
                groups[run_dir] = t["group"]
                expanded.append(run_dir)
        else:
            expanded.append(d)
    for d in expanded:
        if d in groups and not os.path.exists(os.path.join(d, "log.mcap")):
            print(f"{d}: not started, skipped", file=sys.stderr)
            continue
        if os.path.isdir(d) and not os.path.exists(os.path.join(d, "log.mcap")):
            print(f"{d}: no log.mcap, skipped", file=sys.stderr)
            continue
        log = read_log(d)
        summary = reachability = None
        p = os.path.join(d, "summary.json")
        if os.path.exists(p):
            with open(p, encoding="utf-8") as f:
                summary = json.load(f)
        p = os.path.join(d, "reachability.json")
        if os.path.exists(p):
            with open(p, encoding="utf-8") as f:
                reachability = json.load(f)
        runs.append(Run(dir=d, log=log, summary=summary, reachability=reachability,
                        group=groups.get(d)))
    if not runs:
        raise FileNotFoundError(f"no run log (log.mcap) in {', '.join(map(str, run_dirs))}")
    return runs


def group_runs(runs: Sequence[Run]) -> list[Group]:
    """Groups runs by their sweep group, else by preset (by ``preset@arena`` when the arenas
    differ), in first-seen order."""
    envs = {r.env_preset for r in runs}
    groups: dict[str, Group] = {}
    for r in runs:
        label = r.group or r.preset
        if len(envs) > 1:
            label = f"{label}@{r.env_preset}"
        groups.setdefault(label, Group(label)).runs.append(r)
    for g in groups.values():
        g.runs.sort(key=lambda r: r.seed)
    return list(groups.values())


def _colors(n: int) -> list[Any]:
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


def _task_colors(tasks: Sequence[str]) -> dict[str, Any]:
    return dict(zip(tasks, _colors(len(tasks))))


def _band(frames: Sequence[pd.DataFrame], column: str, points: int = 200):
    """Mean, min and max of ``column`` over runs on a common env-step grid (linear
    interpolation). The grid spans every run; at each point only the runs that reached it
    count (a shorter or killed run drops out), so the band may narrow to one line."""
    frames = [f for f in frames if not f.empty and column in f.columns]
    if not frames:
        return None
    if len(frames) == 1:
        f = frames[0]
        x = f["env_steps"].to_numpy(dtype=float)
        y = f[column].to_numpy(dtype=float)
        return x, y, y, y
    start = min(float(f["env_steps"].iloc[0]) for f in frames)
    end = max(float(f["env_steps"].iloc[-1]) for f in frames)
    x = np.linspace(start, end, points) if end > start else np.array([start])
    ys = np.full((len(frames), len(x)), np.nan)
    for i, f in enumerate(frames):
        fx = f["env_steps"].to_numpy(dtype=float)
        inside = (x >= fx[0]) & (x <= fx[-1])
        ys[i, inside] = np.interp(x[inside], fx, f[column].to_numpy(dtype=float))
    keep = ~np.isnan(ys).all(axis=0)
    x, ys = x[keep], ys[:, keep]
    return x, np.nanmean(ys, axis=0), np.nanmin(ys, axis=0), np.nanmax(ys, axis=0)


def _steps_axis(ax) -> None:
    """An env-step x axis: at most 6 ticks, thousands as ``k`` and millions as ``M``."""

    def fmt(v: float, _pos: Any) -> str:
        if abs(v) >= 1e6:
            return f"{v / 1e6:g}M"
        if abs(v) >= 1e4:
            return f"{v / 1e3:g}k"
        return f"{v:g}"

    ax.xaxis.set_major_locator(MaxNLocator(6))
    ax.xaxis.set_major_formatter(FuncFormatter(fmt))
    ax.set_xlabel("env steps")


def _seeds(g: Group) -> str:
    n = len(g.runs)
    return f"{g.label} ({n} seed{'s' if n != 1 else ''})"


def _save(fig, path: str) -> str:
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_competence(groups: Sequence[Group], path: str) -> Optional[str]:
    """Fig. 3a: overall competence (top left, with the maximal achievable) and per task."""
    tasks: list[str] = []
    for g in groups:
        for r in g.runs:
            tasks += [t for t in r.tasks if t not in tasks]
    if not tasks or all(r.log["competence"].empty for g in groups for r in g.runs):
        return None
    panels = ["overall"] + tasks
    ncol = 3
    nrow = (len(panels) + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.0 * nrow), squeeze=False)
    colors = _colors(len(groups))
    for i, name in enumerate(panels):
        ax = axes[i // ncol][i % ncol]
        for g, c in zip(groups, colors):
            band = _band([r.log["competence"] for r in g.runs], name)
            if band is None:
                continue
            x, mean, lo, hi = band
            ax.plot(x, mean, color=c, label=_seeds(g), marker="." if len(x) < 3 else None)
            if len(g.runs) > 1:
                ax.fill_between(x, lo, hi, color=c, alpha=0.2, linewidth=0)
        if name == "overall":
            maxc = {r.log.meta.get("max_competence") for g in groups for r in g.runs}
            maxc.discard(None)
            for m in maxc:
                ax.axhline(m, color="gray", linestyle="--", linewidth=1, label=f"max {m:.2f}")
            ax.set_title("overall competence")
        else:
            ax.set_title(f"competence: {name}")
        ax.set_ylim(-0.03, 1.03)
        _steps_axis(ax)
        ax.grid(alpha=0.3)
    for j in range(len(panels), nrow * ncol):
        axes[j // ncol][j % ncol].axis("off")
    axes[0][0].legend(fontsize=8, loc="upper left")
    fig.suptitle("Task competence (Fig. 3a): mean over seeds, band min–max")
    fig.tight_layout()
    return _save(fig, path)


def plot_allocation(groups: Sequence[Group], path: str) -> Optional[str]:
    """Fig. 1c: the selector's probability per task over env steps (stacked), one panel per
    preset, averaged over seeds."""
    groups = [g for g in groups if any(not r.log["allocation"].empty for r in g.runs)]
    if not groups:
        return None
    fig, axes = plt.subplots(len(groups), 1, figsize=(8, 2.8 * len(groups)), squeeze=False)
    for ax, g in zip(axes[:, 0], groups):
        tasks = g.runs[0].tasks
        colors = _task_colors(tasks)
        curves = []
        x = None
        for t in tasks:
            band = _band([r.log["allocation"] for r in g.runs], f"probability.{t}")
            if band is None:
                continue
            x, mean, _, _ = band
            curves.append((t, mean))
        if x is None:
            continue
        ax.stackplot(
            x, [m for _, m in curves], labels=[t for t, _ in curves],
            colors=[colors[t] for t, _ in curves], alpha=0.85,
        )
        ax.set_xlim(x[0], x[-1] if x[-1] > x[0] else x[0] + 1)
        ax.set_ylim(0, 1)
        ax.set_ylabel("p(task)")
        _steps_axis(ax)
        ax.set_title(f"resource allocation: {_seeds(g)}")
        ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.suptitle("Resource allocation (Fig. 1c): task selector probabilities")
    fig.tight_layout()
    return _save(fig, path)


def _mean_b(g: Group) -> Optional[pd.DataFrame]:
    mats = [planner_matrix(r.log["planner"]) for r in g.runs if not r.log["planner"].empty]
    if not mats:
        return None
    out = mats[0].copy()
    out.loc[:, :] = np.mean([m.to_numpy() for m in mats], axis=0)
    return out


def planner_edges(b: pd.DataFrame, threshold: float = 0.05) -> list[tuple[str, str, float]]:
    """The arrows of ``planner.png``'s task graph: ``(predecessor, task, B(task, predecessor))``
    for every ``B ≥ threshold`` (self-loops left out). They point from the predecessor to the
    task, the order in which a chain runs (``start -> tool -> heavy``), as the edges of
    ``cwyc graph``'s DOT (``"tool" -> "heavy"``)."""
    edges = []
    for t in b.index:
        for c in b.columns:
            p = float(b.loc[t, c])
            if c == t or not np.isfinite(p) or p < threshold:
                continue
            edges.append((str(c), str(t), p))
    return edges


def _draw_graph(ax, b: pd.DataFrame, colors: dict[str, Any], threshold: float = 0.05) -> None:
    """Nodes on a circle (``start`` on the left, tasks clockwise in task order); an arrow from
    each predecessor to its task for every ``B ≥ threshold`` (:func:`planner_edges`), width
    and opacity ∝ probability."""
    tasks = list(b.index)
    n = len(tasks) + 1
    angles = np.pi - 2 * np.pi * np.arange(n) / n
    pos = {name: (float(np.cos(a)), float(np.sin(a))) for name, a in zip(["start", *tasks], angles)}
    for tail, head, p in planner_edges(b, threshold):
        if tail not in pos or head not in pos:
            continue
        ax.add_patch(FancyArrowPatch(
            pos[tail], pos[head], arrowstyle="-|>", mutation_scale=14,
            linewidth=0.4 + 4.0 * p, color="0.15", alpha=0.25 + 0.75 * p,
            connectionstyle="arc3,rad=0.15", shrinkA=22, shrinkB=22, zorder=2,
        ))
        if p >= 0.3:
            (x0, y0), (x1, y1) = pos[tail], pos[head]
            mx, my = (x0 + x1) / 2, (y0 + y1) / 2
            # The arc bends to the right of the direction of travel.
            dx, dy = x1 - x0, y1 - y0
            ax.text(mx + 0.15 * dy * 0.5, my - 0.15 * dx * 0.5, f"{p:.2f}", fontsize=7,
                    ha="center", va="center", zorder=5,
                    bbox=dict(boxstyle="round,pad=0.1", fc="w", ec="none", alpha=0.8))
    for name, (x, y) in pos.items():
        ax.text(x, y, name, ha="center", va="center", fontsize=8, zorder=4,
                bbox=dict(boxstyle="round,pad=0.4", fc=colors.get(name, "0.85"), ec="k",
                          alpha=0.9))
    ax.set_xlim(-1.4, 1.4)
    ax.set_ylim(-1.3, 1.3)
    ax.set_aspect("equal")
    ax.axis("off")


def plot_planner(groups: Sequence[Group], path: str) -> Optional[str]:
    """Fig. 3b/c: task graph (arrows from the predecessor to the task, as ``cwyc graph``'s DOT;
    width ∝ probability, labelled from 0.3) and the matrix B of the last cycle (rows: task, columns: predecessor; self-loops
    gray)."""
    mats = [(g, _mean_b(g)) for g in groups]
    mats = [(g, b) for g, b in mats if b is not None]
    if not mats:
        return None
    fig, axes = plt.subplots(len(mats), 2, figsize=(11, 4.2 * len(mats)), squeeze=False)
    for (g, b), (ax_g, ax_b) in zip(mats, axes):
        colors = _task_colors(list(b.index))
        _draw_graph(ax_g, b, colors)
        steps = int(g.runs[0].log["planner"]["env_steps"].iloc[-1])
        ax_g.set_title(f"task graph: {_seeds(g)}, {steps} env steps")
        data = b.to_numpy(dtype=float)
        masked = np.ma.masked_array(
            data, mask=[[c == t for c in b.columns] for t in b.index]
        )
        cmap = plt.get_cmap("viridis").with_extremes(bad="0.7")
        im = ax_b.imshow(masked, cmap=cmap, vmin=0, vmax=1)
        ax_b.set_xticks(range(len(b.columns)), b.columns, rotation=45, ha="right", fontsize=8)
        ax_b.set_yticks(range(len(b.index)), b.index, fontsize=8)
        ax_b.set_xlabel("predecessor")
        ax_b.set_ylabel("task")
        for i in range(data.shape[0]):
            for j in range(data.shape[1]):
                if not masked.mask[i][j]:
                    v = data[i, j]
                    ax_b.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=7,
                              color="k" if v > 0.5 else "w")
        ax_b.set_title("planner matrix B (last cycle)")
        fig.colorbar(im, ax=ax_b, fraction=0.046)
    fig.tight_layout()
    return _save(fig, path)


def _top_networks(
    run: Run, top: int, networks: Optional[Sequence[str]] = None
) -> pd.DataFrame:
    """The last logged weights of the ``top`` networks with most positives, or of the named
    ``networks`` (``"current->next"``, in that order) when given."""
    w = run.log["weights"]
    if w.empty:
        return w
    last = w[w["cycle"] == w["cycle"].max()]
    if networks:
        picked = [last[last["network"] == n] for n in networks]
        return pd.concat([p for p in picked if not p.empty] or [last.head(0)])
    ranked = last.sort_values(["positives", "network"], ascending=[False, True])
    with_data = ranked[ranked["positives"] > 0]
    # Networks without positives carry only their initial weights: draw one only if no
    # network has learned anything yet.
    return with_data.head(top) if not with_data.empty else ranked.head(1)


def plot_weights(
    groups: Sequence[Group], path: str, top: int = 3, networks: Optional[Sequence[str]] = None
) -> Optional[str]:
    """Fig. 4a / S1: ``min(|w¹|, |w²|)`` per coordinate pair for the ``top`` networks with
    the most positives (first run of each preset, last logged weights)."""
    rows = [(g, _top_networks(g.runs[0], top, networks)) for g in groups]
    rows = [(g, nets) for g, nets in rows if not nets.empty]
    if not rows:
        return None
    ncol = max(len(n) for _, n in rows)
    fig, axes = plt.subplots(len(rows), ncol, figsize=(4.6 * ncol, 4.4 * len(rows)),
                             squeeze=False)
    for (g, nets), ax_row in zip(rows, axes):
        meta = g.runs[0].log.meta
        coords = list(meta.get("coordinates", []))
        pairs = meta.get("pairs", [])
        for ax, (_, net) in zip(ax_row, nets.iterrows()):
            m = weight_matrix(net["min_abs"], pairs, len(coords))
            im = ax.imshow(m, cmap="magma", vmin=0, vmax=max(float(m.max()), 1e-6))
            ax.set_xticks(range(len(coords)), coords, rotation=90, fontsize=6)
            ax.set_yticks(range(len(coords)), coords, fontsize=6)
            ax.set_title(
                f"{g.label}: G {net['network']}\n{net['positives']} positives, "
                f"{int(net['env_steps'])} env steps",
                fontsize=9,
            )
            fig.colorbar(im, ax=ax, fraction=0.046)
            if not m.any():
                ax.text(0.5, 0.5, "all zero", transform=ax.transAxes, ha="center",
                        va="center", color="w", fontsize=10)
        for ax in ax_row[len(nets):]:
            ax.axis("off")
    fig.suptitle("Goal-proposal weights min(|w¹|, |w²|) (Fig. 4a / S1)")
    fig.tight_layout()
    return _save(fig, path)


def plot_subgoal_error(
    groups: Sequence[Group], path: str, top: int = 3, networks: Optional[Sequence[str]] = None
) -> Optional[str]:
    """The poster's plot of G learning from few positives: the mean distance between each
    network's noiseless subgoal and the ideal one (the next task's coordinates, over 32 fixed
    states in which the current task starts its segment of a working chain), against the network's stored positives, for the ``top``
    networks with most positives (or the named ``networks``), every run of every preset; the
    current task's δ dashed. Logs written before the measurement existed have no data."""
    names: list[str] = []
    for g in groups:
        for n in _top_networks(g.runs[0], top, networks)["network"]:
            if n not in names:
                names.append(n)
    curves = []
    for name in names:
        for g in groups:
            for r in g.runs:
                w = r.log["weights"]
                if w.empty or "subgoal_error" not in w:
                    continue
                d = w[(w["network"] == name) & w["subgoal_error"].notna()]
                if not d.empty:
                    curves.append((name, g, r, d))
    if not curves:
        return None
    names = [n for n in names if any(c[0] == n for c in curves)]
    colors = _colors(len(groups))
    fig, axes = plt.subplots(1, len(names), figsize=(4.6 * len(names), 3.8), squeeze=False)
    for ax, name in zip(axes[0], names):
        labelled = set()
        for n, g, r, d in curves:
            if n != name:
                continue
            gi = groups.index(g)
            label = g.label if gi not in labelled else None
            labelled.add(gi)
            ax.plot(d["positives"], d["subgoal_error"], color=colors[gi], lw=1.2,
                    alpha=0.85, label=label, drawstyle="steps-post")
        delta = _delta(groups[0].runs[0])
        if delta is not None:
            ax.axhline(delta, color="k", ls="--", lw=0.8, label="δ")
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlim(left=0)
        ax.set_xlabel("positives stored")
        ax.set_ylabel("distance to the ideal subgoal")
        ax.set_title(f"G {name}", fontsize=10)
        ax.legend(fontsize=7)
    fig.suptitle("Goal proposal: subgoal error against positives")
    fig.tight_layout()
    return _save(fig, path)


def _delta(run: Run) -> Optional[float]:
    """The tasks' precision δ (``env.tasks.delta``) from the run's config, if it says."""
    try:
        parsed = _toml.loads(run.log.meta.get("config", "") or "")
        return float(parsed["env"]["tasks"]["delta"])
    except (KeyError, TypeError, ValueError, _toml.TOMLDecodeError):
        return None


def _object_positions(state: Sequence[float], coords: Sequence[str]) -> dict[str, tuple]:
    idx = {c: i for i, c in enumerate(coords)}
    out = {}
    for c in coords:
        if c.endswith(".x") and c[:-2] + ".y" in idx:
            name = c[:-2]
            out[name] = (state[idx[c]], state[idx[name + ".y"]])
    return out


def value_map_note(vm: Mapping[str, Any], half: float) -> Optional[str]:
    """What ``value_map.png`` says in a panel whose proposed goal is not at the lattice's best
    point (more than one cell away), and why they differ: the proposal is the goal part of
    G's maximiser over the whole state (Eq. S10: every coordinate free), with exploration
    noise and not clipped to the arena, while the map varies only the goal coordinates with
    the rest of ``s`` fixed (``None``: they agree, or G is constant)."""
    xs, ys, v = np.asarray(vm["xs"]), np.asarray(vm["ys"]), np.asarray(vm["value"])
    proposed = list(vm.get("proposed") or [])
    if len(proposed) < 2 or v.size == 0 or float(np.ptp(v)) <= 1e-6 * max(1.0, float(np.abs(v).max())):
        return None
    r, c = np.unravel_index(int(np.argmax(v)), v.shape)
    best = (float(xs[c]), float(ys[r]))
    cell = max(float(xs[1] - xs[0]) if len(xs) > 1 else 0.0, float(ys[1] - ys[0]) if len(ys) > 1 else 0.0)
    gap = float(np.hypot(proposed[0] - best[0], proposed[1] - best[1]))
    if gap <= cell:
        return None
    outside = max(abs(proposed[0]), abs(proposed[1])) > half
    return (
        f"proposed goal (X) is {gap:.2f} from the grid max (star): the proposal is the goal part\n"
        "of G's maximiser over the whole state (Eq. S10), with exploration noise, unclipped"
        + (" (here outside the arena)" if outside else "")
        + ";\nthe map moves only the goal coordinates, the rest of s fixed"
    )


def plot_value_map(
    groups: Sequence[Group],
    path: str,
    top: int = 2,
    grid: int = 41,
    networks: Optional[Sequence[str]] = None,
) -> Optional[str]:
    """Fig. 5: ``G_{current→next}`` over the arena for the ``top`` networks with the most
    positives (first run of each preset with a checkpoint), from the newest checkpoint."""
    from .training import goal_value_map

    maps = []
    for g in groups:
        run = g.runs[0]
        for _, net in _top_networks(run, top, networks).iterrows():
            try:
                vm = goal_value_map(run.dir, net["current"], net["next"], grid=grid)
            except Exception as e:  # no checkpoint, fixed goal proposal, goal space not 2-d
                print(f"value map {g.label} {net['network']}: skipped ({e})", file=sys.stderr)
                continue
            maps.append((g, run, vm))
    if not maps:
        return None
    ncol = min(3, len(maps))
    nrow = (len(maps) + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.0 * ncol, 4.6 * nrow), squeeze=False)
    for k, (g, run, vm) in enumerate(maps):
        ax = axes[k // ncol][k % ncol]
        xs, ys, v = np.asarray(vm["xs"]), np.asarray(vm["ys"]), np.asarray(vm["value"])
        half = float(run.log.meta.get("half_size") or max(abs(xs[0]), abs(xs[-1])))
        flat = float(np.ptp(v)) <= 1e-6 * max(1.0, float(np.abs(v).max()))
        if flat:
            ax.imshow(v, origin="lower", extent=[-half, half, -half, half], cmap="viridis")
            ax.text(0.5, 0.9, f"G is constant ({float(v.mean()):.3g}): nothing learned yet",
                    transform=ax.transAxes, ha="center", va="center", fontsize=9, zorder=6,
                    bbox=dict(boxstyle="round", fc="w", alpha=0.8))
        else:
            cf = ax.contourf(xs, ys, v, levels=20, cmap="viridis")
            ax.contour(xs, ys, v, levels=8, colors="w", linewidths=0.6, alpha=0.7)
            fig.colorbar(cf, ax=ax, fraction=0.046)
        varied = vm["varied"][0][:-2] if vm.get("varied") else vm["current"]
        for name, (x, y) in _object_positions(vm["state"], vm["coordinates"]).items():
            if name == varied:
                continue
            ax.scatter([x], [y], marker="s", s=40, color="r", edgecolor="k", zorder=3)
            ax.annotate(name, (x, y), textcoords="offset points", xytext=(5, 5), fontsize=7,
                        bbox=dict(boxstyle="round,pad=0.15", fc="w", ec="none", alpha=0.75))
        if not flat:
            r, c = np.unravel_index(int(np.argmax(v)), v.shape)
            ax.scatter([xs[c]], [ys[r]], marker="*", s=140, color="yellow", edgecolor="k",
                       zorder=4, label="grid max")
        if len(vm.get("proposed", [])) >= 2:
            ax.scatter([vm["proposed"][0]], [vm["proposed"][1]], marker="X", s=90,
                       color="orange", edgecolor="k", zorder=5, label="proposed goal")
        note = value_map_note(vm, half)
        if note is not None:
            ax.text(0.02, 0.02, note, transform=ax.transAxes, ha="left", va="bottom", fontsize=6.5,
                    zorder=6, bbox=dict(boxstyle="round", fc="w", alpha=0.85))
        ax.legend(fontsize=7, loc="upper right")
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_aspect("equal")
        if vm.get("varied"):
            ax.set_xlabel(vm["varied"][0])
            ax.set_ylabel(vm["varied"][1])
        ax.set_title(f"{g.label}: G {vm['current']}->{vm['next']} ({vm['positives']} positives)"
                     f"\nover {varied} position, {vm['env_steps']} env steps", fontsize=9)
    for j in range(len(maps), nrow * ncol):
        axes[j // ncol][j % ncol].axis("off")
    fig.suptitle("Goal-proposal value over the arena (Fig. 5); squares: other objects")
    fig.tight_layout()
    return _save(fig, path)


def plot_reachability(groups: Sequence[Group], path: str) -> Optional[str]:
    """Fig. 4b: success rate of bringing the task's object to each point of the arena, for
    every run with a ``reachability.json``."""
    maps = [(g, r) for g in groups for r in g.runs if r.reachability]
    if not maps:
        return None
    fig, axes = plt.subplots(1, len(maps), figsize=(4.6 * len(maps), 4.2), squeeze=False)
    for ax, (g, r) in zip(axes[0], maps):
        m = r.reachability
        xs, ys = np.asarray(m["xs"]), np.asarray(m["ys"])
        step = (xs[1] - xs[0]) if len(xs) > 1 else 1.0
        extent = [xs[0] - step / 2, xs[-1] + step / 2, ys[0] - step / 2, ys[-1] + step / 2]
        im = ax.imshow(np.asarray(m["success"]), origin="lower", extent=extent,
                       cmap="viridis", vmin=0, vmax=1)
        fig.colorbar(im, ax=ax, fraction=0.046)
        half = r.log.meta.get("half_size")
        if half:
            ax.set_xlim(-half, half)
            ax.set_ylim(-half, half)
        ax.set_title(f"{g.label} seed {r.seed}: {m['task']}\ncoverage {m['coverage']:.2f}, "
                     f"{m['env_steps']} env steps, {m['starts']} starts", fontsize=9)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    fig.suptitle("Reachability (Fig. 4b)")
    fig.tight_layout()
    return _save(fig, path)


def make_figures(
    run_dirs: Sequence[str],
    out: str,
    *,
    top: int = 3,
    networks: Optional[Sequence[str]] = None,
    value_map: bool = True,
    value_grid: int = 41,
) -> dict[str, str]:
    """Draws every figure the runs have data for into ``out``; returns name → file.

    ``top`` is an integer ≥ 1, ``value_grid`` within ``cwyc.LIMITS["value_grid"]``
    ([1, 1000]); bad arguments raise :class:`~cwyc.ConfigError` naming them.
    """
    if isinstance(run_dirs, (str, os.PathLike)):
        run_dirs = [run_dirs]
    run_dirs = [_args.path(d, "run_dirs") for d in run_dirs]
    if not run_dirs:
        raise ConfigError("run_dirs: no run directories given")
    out = _args.path(out, "out")
    top = _args.integer(top, "top", 1, 10**6)
    value_map = _args.boolean(value_map, "value_map")
    value_grid = _args.integer(value_grid, "value_grid", *_args.bounds("value_grid"))
    if networks is not None:
        if isinstance(networks, str):
            networks = [networks]
        networks = [_args.string(n, "networks") for n in networks]
    os.makedirs(out, exist_ok=True)
    groups = group_runs(load_runs(run_dirs))
    written: dict[str, str] = {}
    jobs = [
        ("competence", lambda p: plot_competence(groups, p)),
        ("allocation", lambda p: plot_allocation(groups, p)),
        ("planner", lambda p: plot_planner(groups, p)),
        ("weights", lambda p: plot_weights(groups, p, top=top, networks=networks)),
        ("subgoal_error", lambda p: plot_subgoal_error(groups, p, top=top,
                                                       networks=networks)),
        ("reachability", lambda p: plot_reachability(groups, p)),
    ]
    if value_map:
        jobs.append(("value_map", lambda p: plot_value_map(groups, p, top=min(top, 2),
                                                           networks=networks,
                                                           grid=value_grid)))
    for name, draw in jobs:
        p = draw(os.path.join(out, f"{name}.png"))
        if p is not None:
            written[name] = p
    return written


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m cwyc.figures RUN_DIR [RUN_DIR ...] --out DIR``."""
    ap = argparse.ArgumentParser(
        prog="python -m cwyc.figures",
        description="Draw the CWYC paper's figures (PNG) from run directories. Runs of one "
        "preset are averaged (band: min-max over seeds); presets are overlaid.",
    )
    ap.add_argument("run_dirs", nargs="+", metavar="RUN_DIR",
                    help="run directories, or sweep directories (with sweep.json)")
    ap.add_argument("--out", metavar="DIR",
                    help="output folder (default, for one RUN_DIR: RUN_DIR/figures)")
    ap.add_argument("--top", type=int, default=3,
                    help="goal-proposal networks to draw (most positives first)")
    ap.add_argument("--network", action="append", metavar="CURRENT->NEXT",
                    help="draw this goal-proposal network (repeatable; default: the --top "
                    "networks with most positives), e.g. --network 'tool->heavy'")
    ap.add_argument("--no-value-map", action="store_true",
                    help="skip Fig. 5 (it loads each preset's newest checkpoint)")
    ap.add_argument("--value-grid", type=int, default=41, help="points per side of Fig. 5")
    args = ap.parse_args(argv)
    if args.out is None:
        if len(args.run_dirs) != 1:
            ap.error("--out is required with several run directories")
        args.out = os.path.join(args.run_dirs[0], "figures")
    written = make_figures(args.run_dirs, args.out, top=args.top, networks=args.network,
                           value_map=not args.no_value_map, value_grid=args.value_grid)
    for name, p in written.items():
        print(f"{name}: {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

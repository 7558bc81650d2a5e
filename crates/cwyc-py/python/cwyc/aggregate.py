"""One table of a sweep's trials: ``python -m cwyc.aggregate DIR [--out FILE]``.

``DIR`` is a sweep directory (``cwyc.sweep``'s ``--out``, with ``sweep.json``) or any folder of
run directories. One CSV row per trial, in the sweep's order: its name, group, preset, seed,
variant, status (``finished``, ``stopped``: trained but not to its budget, ``not started``),
cycles, env steps, budget, wall time, throughput, final and best overall competence, the
arena's maximum, and final and best competence per task (``final/<task>``, ``best/<task>``),
all from the run's ``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any, Optional, Sequence, Union

import pandas as pd

from . import _args
from ._cwyc import CwycError, RunDirError

PathLike = Union[str, "os.PathLike[str]"]

__all__ = ["table", "aggregate", "main"]


def _rows(directory: str) -> list[tuple[dict[str, Any], str]]:
    """``(trial fields, run dir)`` of a sweep directory, or of every run directory in it."""
    if os.path.exists(os.path.join(directory, "sweep.json")):
        from .sweep import read_sweep

        sweep = read_sweep(directory)
        return [
            (
                {"trial": t["name"], "group": t["group"], "preset": t["preset"],
                 "seed": t["seed"], "variant": json.dumps(t["variant"], sort_keys=True)},
                os.path.join(directory, "runs", t["name"]),
            )
            for t in sweep["trials"]
        ]
    out = []
    for name in sorted(os.listdir(directory)):
        d = os.path.join(directory, name)
        if os.path.isfile(os.path.join(d, "summary.json")):
            out.append(({"trial": name}, d))
    if not out:
        raise RunDirError(f"{directory}: no sweep.json and no run directory with a summary.json")
    return out


def table(directory: PathLike) -> pd.DataFrame:
    """The trials of ``directory`` as a DataFrame (one row each; see the module doc)."""
    directory = _args.path(directory, "directory")
    if not os.path.isdir(directory):
        raise RunDirError(f"{directory}: not a directory")
    records = []
    for fields, run_dir in _rows(directory):
        row: dict[str, Any] = dict(fields)
        path = os.path.join(run_dir, "summary.json")
        summary = None
        if os.path.exists(path):
            try:
                with open(path, encoding="utf-8") as f:
                    summary = json.load(f)
            except (OSError, ValueError) as e:
                raise RunDirError(f"{path}: {e}") from None
        if summary is None:
            row["status"] = "not started"
        else:
            row.setdefault("preset", summary["preset"])
            row.setdefault("seed", summary["seed"])
            row["status"] = "finished" if summary["finished"] else "stopped"
            for k in ("cycles", "env_steps", "steps_budget", "wall_time_s", "steps_per_s",
                      "final_overall", "best_overall", "max_competence"):
                row[k] = summary[k]
            for task, v in summary["final_competence"].items():
                row[f"final/{task}"] = v
            for task, v in summary["best_competence"].items():
                row[f"best/{task}"] = v
        row["run_dir"] = run_dir
        records.append(row)
    return pd.DataFrame.from_records(records)


def aggregate(directory: PathLike, out: Optional[PathLike] = None) -> str:
    """Writes :func:`table` as CSV to ``out`` (default ``<directory>/trials.csv``); returns
    the path."""
    frame = table(directory)
    path = _args.path(out, "out") if out is not None else os.path.join(
        _args.path(directory, "directory"), "trials.csv")
    tmp = path + ".tmp"
    try:
        frame.to_csv(tmp, index=False)
        os.replace(tmp, path)
    except OSError as e:
        raise CwycError(f"out: cannot write {path}: {e}") from None
    return path


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cwyc.aggregate",
                                 description="One CSV row per trial of a sweep directory.")
    ap.add_argument("directory", metavar="DIR")
    ap.add_argument("--out", metavar="FILE", help="the CSV (default: DIR/trials.csv)")
    args = ap.parse_args(argv)
    try:
        path = aggregate(args.directory, args.out)
    except CwycError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())

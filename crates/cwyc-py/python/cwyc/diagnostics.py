"""Diagnostics of a run against the ground truth of its world.

:func:`surprise_score` scores the agent's surprise (the log's ``/surprise`` topic, Eq. S14) of
one task against the enabling events a world reports itself, with the rule of core's
hierarchy tests (``SurpriseScore`` in ``crates/cwyc-core/tests/worlds``): an event counts as
recalled when a surprise flag of the task lies within ``window`` steps of it, and a flag as
precise when it lies within ``window`` steps of some event of its rollout.

The events are matched to the logged rollouts by the **episode seed**: the driver resets the
environment of rollout ``worker`` of cycle ``c`` with a seed derived from the run's seed,
``c`` and ``worker`` (:func:`episode_seeds`), and a Gymnasium world receives it as
``reset(seed=...)``. A world that records, per reset seed, the steps of the episode in which
an event happened gives exactly the events of each logged rollout; nothing about the episodes
is guessed.
"""

from __future__ import annotations

import operator
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Optional, Sequence

import numpy as np
import pandas as pd

from . import _args, _cwyc
from ._cwyc import ConfigError, LogError
from .log import read_log

__all__ = ["SurpriseScore", "surprise_score", "episode_seeds"]

_COUNTS = ["events", "events_flagged", "flags", "flags_near_event", "flags_after"]


def episode_seeds(seed: int, rollouts: Iterable[tuple[int, int]]) -> list[int]:
    """The reset seeds of logged training rollouts.

    Args:
        seed: The run's seed (``read_log(run).meta["seed"]``).
        rollouts: ``(cycle, worker)`` pairs as the log's ``rollouts`` frame has them
            (``cycle`` 1-based: the cycle just finished; ``worker`` the rollout's index in it).

    Returns:
        For each pair, the seed the driver passed to the environment's ``reset`` for that
        rollout.

    Raises:
        ConfigError: a seed, cycle or worker that is not an integer in range (cycles start
            at 1).
    """
    s = _args.integer(seed, "seed", 0, 2**64 - 1)
    if isinstance(rollouts, (str, bytes, Mapping)) or not isinstance(rollouts, Iterable):
        raise ConfigError(
            f"rollouts must be an iterable of (cycle, worker) pairs, got {_args.describe(rollouts)}"
        )
    pairs = []
    for i, pair in enumerate(rollouts):
        try:
            cycle, worker = pair
        except (TypeError, ValueError):
            raise ConfigError(
                f"rollouts[{i}] must be a (cycle, worker) pair, got {_args.describe(pair)}"
            ) from None
        pairs.append(
            (
                _args.integer(cycle, f"rollouts[{i}] cycle", 1, 2**64 - 1),
                _args.integer(worker, f"rollouts[{i}] worker", 0, 2**64 - 1),
            )
        )
    return list(_cwyc.episode_seeds(s, pairs))


@dataclass(frozen=True)
class SurpriseScore:
    """Recall and precision of one task's surprise against a world's events.

    Attributes:
        task: The scored task (the one the events enable).
        window: Steps either side of an event within which a flag counts.
        after_env_steps: Only cycles that ended after this many env steps were scored
            (``None``: all).
        rollouts: Rollouts scored.
        events: Events in them.
        events_flagged: Events with a flag of ``task`` within ``window`` steps.
        flags: Surprise flags of ``task`` in them.
        flags_near_event: Flags within ``window`` steps of an event of their rollout.
        flags_after: Flags not near an event but more than ``window`` steps after their
            rollout's first event (e.g. the enabled object moving with the agent afterwards).
        recall: ``events_flagged / events`` (``None`` without events).
        precision: ``flags_near_event / flags`` (``None`` without flags).
        per_cycle: One row per scored cycle: ``cycle, env_steps, rollouts``, the counts above
            and ``recall, precision`` (NaN where undefined).
        per_rollout: One row per scored rollout: ``cycle, env_steps, worker, seed`` (its reset
            seed), ``steps``, ``event_steps`` and ``flag_steps`` (tuples), and the counts.
    """

    task: str
    window: int
    after_env_steps: Optional[int]
    rollouts: int
    events: int
    events_flagged: int
    flags: int
    flags_near_event: int
    flags_after: int
    recall: Optional[float]
    precision: Optional[float]
    per_cycle: pd.DataFrame = field(repr=False)
    per_rollout: pd.DataFrame = field(repr=False)

    def windows(self, every: int) -> pd.DataFrame:
        """The per-cycle counts summed over consecutive blocks of ``every`` scored cycles
        (the rows of core's hierarchy CSVs are blocks of 25), with recall and precision of
        each block. Columns: ``first_cycle, cycle`` (the block's last), ``env_steps`` (at its
        end), ``rollouts``, the counts, ``recall, precision``."""
        n = _args.integer(every, "every", 1)
        df = self.per_cycle.reset_index(drop=True)
        if df.empty:
            return _with_rates(
                pd.DataFrame(columns=["first_cycle", "cycle", "env_steps", "rollouts", *_COUNTS])
            )
        block = df.index // n
        out = df.groupby(block).agg(
            first_cycle=("cycle", "first"),
            cycle=("cycle", "last"),
            env_steps=("env_steps", "last"),
            rollouts=("rollouts", "sum"),
            **{c: (c, "sum") for c in _COUNTS},
        )
        return _with_rates(out.reset_index(drop=True))


def _ratio(num: int, den: int) -> Optional[float]:
    return num / den if den > 0 else None


def _with_rates(df: pd.DataFrame) -> pd.DataFrame:
    df = df.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        ev = df["events"].to_numpy(dtype=np.float64)
        fl = df["flags"].to_numpy(dtype=np.float64)
        df["recall"] = np.where(ev > 0, df["events_flagged"].to_numpy(dtype=np.float64) / ev, np.nan)
        df["precision"] = np.where(fl > 0, df["flags_near_event"].to_numpy(dtype=np.float64) / fl, np.nan)
    return df


def _steps_of(value: Any, what: str) -> list[int]:
    """A world's event steps of one episode as ints (not bools, floats or strings)."""
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Iterable):
        raise ConfigError(f"{what} must be a list of steps, got {_args.describe(value)}")
    out = []
    for e in value:
        if isinstance(e, (bool, np.bool_)):
            raise ConfigError(f"{what}: a step must be an integer, got {_args.describe(e)}")
        try:
            out.append(operator.index(e))
        except TypeError:
            raise ConfigError(f"{what}: a step must be an integer, got {_args.describe(e)}") from None
    return out


def _score_rollout(events: Sequence[int], flags: Sequence[int], steps: int, window: int) -> dict[str, int]:
    """Core's ``SurpriseScore::add`` for one rollout of ``steps`` transitions."""
    flagged = 0
    for e in events:
        lo, hi = max(e - window, 0), min(e + window + 1, steps)
        flagged += int(any(lo <= t < hi for t in flags))
    first = min(events) if events else None
    near = after = 0
    for t in flags:
        near_one = any(abs(t - e) <= window for e in events)
        near += int(near_one)
        after += int(not near_one and first is not None and t > first + window)
    return {
        "events": len(events),
        "events_flagged": flagged,
        "flags": len(flags),
        "flags_near_event": near,
        "flags_after": after,
    }


def surprise_score(
    run: Any,
    task: str,
    events: Mapping[int, Iterable[int]],
    window: int = 2,
    after_env_steps: Optional[int] = None,
) -> SurpriseScore:
    """Scores the surprise of ``task`` in a run's training rollouts against a world's events.

    The rule of core's hierarchy tests: per rollout, an event at step ``e`` is recalled when
    ``task`` has a surprise flag at a step ``t`` with ``|t − e| ≤ window`` (and ``t`` within
    the rollout); a flag is near an event when some event of its rollout lies within
    ``window`` steps of it. Recall and precision pool the counts of all scored rollouts.

    Args:
        run: A run directory or its ``log.mcap`` (a run still training: the cycles logged so
            far).
        task: The task whose surprise is scored, one of ``read_log(run).meta["tasks"]``.
        events: The world's ground truth, reset seed → the steps of that episode in which an
            event happened (0-based: step ``t`` is the ``t``-th ``step`` call after the reset,
            whose observation shows the event). Every scored rollout's seed must be there (an
            empty list for an episode without one).
        window: Steps either side of an event (default 2, as core's tests).
        after_env_steps: Score only the cycles that ended after this many env steps
            (the rollouts' ``env_steps`` column is larger); default all cycles.

    Returns:
        A :class:`SurpriseScore`.

    Raises:
        FileNotFoundError: no log there.
        LogError: the log is damaged, or has no ``/meta`` message.
        ConfigError: an argument of the wrong type or out of range, an unknown task, a scored
            rollout whose seed ``events`` lacks, or an event outside its rollout's steps (the
            message names the cycle, worker and seed).
    """
    task = _args.string(task, "task")
    window = _args.integer(window, "window", 0)
    after = _args.optional_integer(after_env_steps, "after_env_steps", 0)
    if not isinstance(events, Mapping):
        raise ConfigError(
            f"events must be a mapping from reset seed to a list of steps, got {_args.describe(events)}"
        )
    log = read_log(run, topics=["rollouts", "surprise"])
    if not log.meta:
        raise LogError(f"log {log.path}: no /meta message, so the run's seed and tasks are unknown")
    tasks = list(log.meta.get("tasks", []))
    if task not in tasks:
        raise ConfigError(f"task: unknown task {task!r} (the run's tasks: {', '.join(tasks)})")
    seed = log.meta["seed"]
    rollouts = log["rollouts"]
    if after is not None:
        rollouts = rollouts[rollouts["env_steps"] > after]
    surprise = log["surprise"]
    surprise = surprise[surprise["task"] == task]
    flags_of = {
        (int(c), int(w)): tuple(int(t) for t in s)
        for c, w, s in zip(surprise["cycle"], surprise["worker"], surprise["steps"])
    }
    cycles = [int(c) for c in rollouts["cycle"]]
    workers = [int(w) for w in rollouts["worker"]]
    seeds = episode_seeds(seed, zip(cycles, workers)) if cycles else []
    rows = []
    for c, w, s, env_steps, steps in zip(
        cycles, workers, seeds, rollouts["env_steps"], rollouts["steps"]
    ):
        steps = int(steps)
        where = f"cycle {c}, worker {w} (reset seed {s})"
        if s not in events:
            raise ConfigError(
                f"events: no entry for the rollout of {where}: record every reset of the world "
                "during training, an empty list for an episode without an event (are the events "
                "those of this run?)"
            )
        ev = _steps_of(events[s], f"events[{s}] ({where})")
        bad = [e for e in ev if not 0 <= e < steps]
        if bad:
            raise ConfigError(
                f"events[{s}] ({where}): step {bad[0]} is outside the rollout's {steps} steps "
                "(0-based steps of the episode; are the events those of this run?)"
            )
        fl = flags_of.get((c, w), ())
        rows.append(
            {
                "cycle": c,
                "env_steps": int(env_steps),
                "worker": w,
                "seed": s,
                "steps": steps,
                "event_steps": tuple(ev),
                "flag_steps": fl,
                **_score_rollout(ev, fl, steps, window),
            }
        )
    columns = ["cycle", "env_steps", "worker", "seed", "steps", "event_steps", "flag_steps", *_COUNTS]
    per_rollout = pd.DataFrame(rows, columns=columns)
    if rows:
        per_cycle = (
            per_rollout.groupby("cycle", sort=True)
            .agg(
                env_steps=("env_steps", "last"),
                rollouts=("worker", "size"),
                **{k: (k, "sum") for k in _COUNTS},
            )
            .reset_index()
        )
    else:
        per_cycle = pd.DataFrame(columns=["cycle", "env_steps", "rollouts", *_COUNTS])
    per_cycle = _with_rates(per_cycle)
    totals = {k: int(per_rollout[k].sum()) for k in _COUNTS}
    return SurpriseScore(
        task=task,
        window=window,
        after_env_steps=after,
        rollouts=len(rows),
        recall=_ratio(totals["events_flagged"], totals["events"]),
        precision=_ratio(totals["flags_near_event"], totals["flags"]),
        per_cycle=per_cycle,
        per_rollout=per_rollout,
        **totals,
    )

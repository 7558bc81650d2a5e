"""Live metrics of a training run: callbacks for ``cwyc.train(callback=...)`` that write the
training status to TensorBoard (:func:`tensorboard`) or Weights & Biases (:func:`wandb`).

Both write every tag of :func:`cwyc.log.scalars` (competence, allocation, the planner's B,
losses, timing and the goal proposal's statistics) with the step = env steps: the status of a
cycle carries the records the cycle wrote to the run log, so the live tags, steps and values
are those of the export of the run (``python -m cwyc.log RUN --tensorboard DIR``).

The writers are optional extras: ``pip install "cwyc[tensorboard]"`` (tensorboardX writes the
event files, TensorBoard shows them) and ``pip install "cwyc[wandb]"``.

Example::

    with cwyc.callbacks.tensorboard("tb/cwyc-1") as tb:
        cwyc.train("cwyc", steps=200_000, run_dir="runs/cwyc-1", callback=tb)
"""

from __future__ import annotations

import importlib
import math
import os
from collections.abc import Mapping
from types import ModuleType
from typing import Any, Optional, Union

from . import _args
from ._cwyc import ConfigError, CwycError
from . import log as _log
from .log import competence_tag

PathLike = Union[str, "os.PathLike[str]"]

__all__ = [
    "tensorboard",
    "wandb",
    "scalars",
    "TensorBoardCallback",
    "WandbCallback",
    "MissingExtraError",
]

# The status's keys that hold the record of a log topic, as the cycle logged it.
_RECORDS = {"allocation": "/allocation", "planner": "/planner", "losses": "/losses",
            "timing": "/timing"}


class MissingExtraError(CwycError, ImportError):
    """An optional dependency of cwyc is not installed; the message names the extra that
    installs it (``pip install "cwyc[tensorboard]"``). Also an :class:`ImportError`."""


def _require(module: str, extra: str, what: str) -> ModuleType:
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise MissingExtraError(
            f"{what} needs the package {module!r}, which is not installed: "
            f"pip install \"cwyc[{extra}]\" ({e})"
        ) from None


def _summary_writer(logdir: str, flush_secs: int, name: str = "logdir") -> Any:
    """A ``tensorboardX.SummaryWriter`` on ``logdir`` (its event file is created now); an
    error names the argument ``name``."""
    tbx = _require("tensorboardX", "tensorboard", "TensorBoard logging")
    try:
        return tbx.SummaryWriter(logdir=logdir, flush_secs=flush_secs)
    except OSError as e:
        raise CwycError(f"{name}: cannot write {logdir}: {e}") from None


def _number(value: Any, what: str) -> Optional[float]:
    """A status value as a float (``None`` for a missing value: JSON writes NaN as null)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"status: {what} must be a number, got {_args.describe(value)}")
    v = float(value)
    return None if math.isnan(v) else v


def _step(status: Any) -> int:
    if not isinstance(status, Mapping):
        raise ConfigError(f"status must be the training status (a dict), got {_args.describe(status)}")
    if "env_steps" not in status:
        raise ConfigError("status: no env_steps (not the status of a training cycle)")
    return _args.integer(status["env_steps"], "status: env_steps", 0)


def scalars(status: Mapping[str, Any]) -> dict[str, float]:
    """The scalars of one training status (the dict ``cwyc.train`` passes to its callback) as
    ``{tag: value}``, with the tags of :func:`cwyc.log.scalars`, the values of the records the
    cycle logged: ``competence/<task>``, ``competence/overall``, ``competence/best_overall``,
    ``allocation/...`` (the status's ``allocation``), ``planner/B/<task>/<pred>``
    (``planner``), ``loss/...`` (``losses``), ``timing/<field>`` (``timing``) and, in the
    cycles that logged G's weights, ``goal_proposal/<current>/<next>/{positives,
    subgoal_error, subgoal_within}`` (``goal_proposal``). A key the status lacks (a status of
    an older cwyc, one made by hand) gives no tags; a value that is missing (``None``; NaN) is
    left out. Plug it into any other logger.

    Raises:
        ConfigError: ``status`` is not such a dict (no ``env_steps``, a non-numeric value, a
            record without its topic's layout).
    """
    _step(status)
    out: dict[str, float] = {}

    def put(tag: str, value: Any) -> None:
        v = _number(value, tag)
        if v is not None:
            out[tag] = v

    competence = status.get("competence", {})
    if not isinstance(competence, Mapping):
        raise ConfigError(f"status: competence must be a dict, got {_args.describe(competence)}")
    for task, value in competence.items():
        put(competence_tag(task), value)
    for key in ("overall", "best_overall"):
        if key in status:
            put(competence_tag(key), status[key])
    records = [(key, topic) for key, topic in _RECORDS.items() if status.get(key) is not None]
    if status.get("goal_proposal") is not None:
        records.append(("goal_proposal", None))
    for key, topic in records:
        try:
            tags = (_log._goal_scalars(status[key]) if topic is None
                    else _log._message_scalars(topic, status[key]))
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
            raise ConfigError(
                f"status: {key} is not the record of {topic or '/goal_proposal/weights'}: "
                f"{type(e).__name__}: {e}"
            ) from None
        for tag, value in tags.items():
            put(tag, value)
    return out


class _Callback:
    """Shared by the writers: call with a status, ``close()``, a context manager."""

    _closed = False

    def __call__(self, status: Mapping[str, Any]) -> None:
        if self._closed:
            raise CwycError(f"{type(self).__name__}: called after close()")
        step = _step(status)
        self._write(scalars(status), step)

    def _write(self, values: dict[str, float], step: int) -> None:  # pragma: no cover
        raise NotImplementedError

    def close(self) -> None:
        """Flushes and closes the writer; later calls of ``close`` do nothing."""
        if not self._closed:
            self._closed = True
            self._close(None)

    def _close(self, exc: Optional[BaseException]) -> None:  # pragma: no cover
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self._closed:
            self._closed = True
            self._close(exc)


class TensorBoardCallback(_Callback):
    """Writes each status's :func:`scalars` to a TensorBoard event file in ``logdir`` with
    ``global_step`` = env steps (see :func:`tensorboard`).

    Attributes:
        logdir: The event file's folder.
        writer: The ``tensorboardX.SummaryWriter`` (add your own summaries to it).
    """

    def __init__(self, logdir: PathLike, *, flush_secs: int = 10) -> None:
        self.logdir = _args.path(logdir, "logdir")
        flush_secs = _args.integer(flush_secs, "flush_secs", 1)
        if os.path.exists(self.logdir) and not os.path.isdir(self.logdir):
            raise ConfigError(f"logdir: {self.logdir} is a file, not a folder")
        self.writer = _summary_writer(self.logdir, flush_secs)

    def _write(self, values: dict[str, float], step: int) -> None:
        for tag, value in values.items():
            self.writer.add_scalar(tag, value, step)

    def flush(self) -> None:
        """Writes what is buffered to the event file now."""
        self.writer.flush()

    def _close(self, exc: Optional[BaseException]) -> None:
        self.writer.close()


class WandbCallback(_Callback):
    """Logs each status's :func:`scalars` to a W&B run with ``step`` = env steps (see
    :func:`wandb`).

    Attributes:
        run: The ``wandb`` run (``wandb.init``'s result).
    """

    def __init__(self, project: str, **init_kwargs: Any) -> None:
        project = _args.string(project, "project")
        wb = _require("wandb", "wandb", "W&B logging")
        self.run = wb.init(project=project, **init_kwargs)

    def _write(self, values: dict[str, float], step: int) -> None:
        self.run.log(values, step=step)

    def _close(self, exc: Optional[BaseException]) -> None:
        # A run left by an exception (Ctrl-C included) is marked failed.
        self.run.finish(exit_code=0 if exc is None else 1)


def tensorboard(logdir: PathLike, *, flush_secs: int = 10) -> TensorBoardCallback:
    """A callback for ``cwyc.train(callback=...)`` that writes the training status live to a
    TensorBoard event file in ``logdir`` (created if missing; an existing folder gets a new
    file beside the old ones, which TensorBoard shows as one run).

    Every call writes :func:`scalars` of the status with ``global_step`` = env steps; the
    buffer reaches the file every ``flush_secs`` seconds and at ``close()`` (or the end of a
    ``with`` block). View with ``tensorboard --logdir <logdir's parent>``.

    Raises:
        MissingExtraError: tensorboardX is not installed (``pip install "cwyc[tensorboard]"``).
        ConfigError: ``logdir`` is not a path or is a file; a bad ``flush_secs``.
        CwycError: ``logdir`` cannot be created or written.
    """
    return TensorBoardCallback(logdir, flush_secs=flush_secs)


def wandb(project: str, **init_kwargs: Any) -> WandbCallback:
    """A callback for ``cwyc.train(callback=...)`` that logs the training status live to a
    Weights & Biases run: ``wandb.init(project=project, **init_kwargs)`` now, then each call
    ``run.log(scalars(status), step=env_steps)``; ``close()`` (or the end of a ``with``
    block) finishes the run (exit code 1 when the block raised). ``init_kwargs`` are
    ``wandb.init``'s (``name``, ``config``, ``mode="offline"``, ``dir``, ...).

    Raises:
        MissingExtraError: wandb is not installed (``pip install "cwyc[wandb]"``).
        ConfigError: ``project`` is not a str.
    """
    return WandbCallback(project, **init_kwargs)

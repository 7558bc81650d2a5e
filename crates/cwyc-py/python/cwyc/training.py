"""Training runs from Python: :func:`train`, :func:`resolve_config`, :func:`read_summary`,
and the analyses of a run's newest checkpoint (:func:`evaluate`, :func:`reachability`,
:func:`goal_value_map`)."""

from __future__ import annotations

import json
import math
import os
from typing import Any, Mapping, Optional, Union

from . import _cwyc

PathLike = Union[str, "os.PathLike[str]"]

__all__ = [
    "train",
    "resolve_config",
    "presets",
    "read_summary",
    "evaluate",
    "reachability",
    "goal_value_map",
    "toml_literal",
    "override_sets",
]


def toml_literal(value: Any) -> str:
    """``value`` written as a TOML literal (bool, int, float, str, list/tuple, dict).

    >>> toml_literal([32, 32]), toml_literal(True), toml_literal("a\\"b"), toml_literal(1e-3)
    ('[32, 32]', 'true', '"a\\\\"b"', '0.001')
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        text = repr(value)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(value, str):
        # JSON string escapes are valid TOML basic-string escapes.
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    if isinstance(value, Mapping):
        items = ", ".join(f"{_toml_key(k)} = {toml_literal(v)}" for k, v in value.items())
        return "{ " + items + " }" if items else "{}"
    if hasattr(value, "item"):  # numpy scalars
        return toml_literal(value.item())
    raise TypeError(f"cannot write {type(value).__name__} {value!r} as a TOML value")


def _toml_key(key: Any) -> str:
    key = str(key)
    if key and all(c.isalnum() or c in "_-" for c in key):
        return key
    return json.dumps(key)


def override_sets(overrides: Optional[Mapping[str, Any]]) -> list[str]:
    """``{"agent.sac": {"lr": 1e-3}, "steps": 10}`` → ``["agent.sac.lr=0.001", "steps=10"]``.

    Keys are dotted config paths; nested dicts are flattened into dotted keys (so they merge
    into the preset's table instead of replacing it); values become TOML literals.
    """
    sets: list[str] = []

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, Mapping) and value:
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        else:
            sets.append(f"{prefix}={toml_literal(value)}")

    for key, value in (overrides or {}).items():
        if not isinstance(key, str) or not key:
            raise TypeError(f"override keys must be non-empty strings, got {key!r}")
        walk(key, value)
    return sets


def _config_layer(config: Optional[PathLike]) -> Optional[tuple[str, str]]:
    if config is None:
        return None
    path = os.fspath(config)
    with open(path, encoding="utf-8") as f:
        return (path, f.read())


def _sets(
    overrides: Optional[Mapping[str, Any]], seed: Optional[int], steps: Optional[int]
) -> list[str]:
    sets = override_sets(overrides)
    if seed is not None:
        sets.append(f"seed={int(seed)}")
    if steps is not None:
        sets.append(f"steps={int(steps)}")
    return sets


def train(
    preset: Optional[str] = None,
    *,
    steps: Optional[int] = None,
    seed: Optional[int] = None,
    run_dir: Optional[PathLike] = None,
    env: Optional[str] = None,
    overrides: Optional[Mapping[str, Any]] = None,
    config: Optional[PathLike] = None,
    resume: str = "never",
    threads: Optional[int] = None,
    progress: bool = False,
    max_cycles: Optional[int] = None,
) -> dict[str, Any]:
    """Trains the CWYC agent (or a baseline) and returns the run's summary.

    The Rust training loop runs with the GIL released, so other Python threads keep running.

    Args:
        preset: Agent preset (:func:`presets` lists them); ``None`` means ``"cwyc"``, or, when
            resuming a run directory that has a ``config.toml``, that run's own config.
        steps: Budget in environment steps (the preset's default if ``None``).
        seed: Seed (the preset's default, 0, if ``None``).
        run_dir: Run directory (default ``runs/<preset>-<env>-seed<seed>``); it receives
            ``config.toml``, ``log.mcap``, ``checkpoints/`` and ``summary.json``.
        env: Arena preset (``"tool-use"`` if ``None``; see :func:`cwyc.arena_presets`).
        overrides: Config keys to set, dotted paths to values, e.g.
            ``{"agent.sac.hidden": [64, 64], "env.episode_len": 300}``; nested dicts are
            flattened. Applied after ``config`` and before ``seed``/``steps``.
        config: A TOML file merged over the preset (as ``cwyc train --config``).
        resume: ``"never"`` (a directory holding a run is an error), ``"auto"`` (continue if
            there is a checkpoint, else start) or ``"required"`` (a missing checkpoint is an
            error). On resume only ``steps`` and ``run.*`` may differ from the stored config.
        threads: Threads for rollouts and SAC updates (default: all cores). Results do not
            depend on it.
        progress: Show a progress bar (or progress lines) on stderr.
        max_cycles: Stop after this many cycles of this call, with a checkpoint, as if
            interrupted (the summary then says ``finished: False``).

    Returns:
        The summary (as in ``summary.json``) plus ``run_dir``.

    Raises:
        ConfigError: unknown preset, unknown config key or invalid value (the key is named).
        RunDirError: the directory holds another run, or has no checkpoint to resume.
        CheckpointError: a corrupt checkpoint, or one of another version.
        TrainingError: a learning component failed (e.g. a non-finite loss).
        KeyboardInterrupt: on Ctrl-C (SIGINT), after the current cycle has finished and a
            checkpoint has been written; ``train(..., resume="auto")`` continues the run.
    """
    run_dir_s = None if run_dir is None else os.fspath(run_dir)
    path, text = _cwyc.train(
        preset=preset,
        env=env,
        config=_config_layer(config),
        sets=_sets(overrides, seed, steps),
        run_dir=run_dir_s,
        resume=resume,
        threads=threads,
        progress=progress,
        max_cycles=max_cycles,
    )
    summary = json.loads(text)
    summary["run_dir"] = path
    return summary


def resolve_config(
    preset: Optional[str] = None,
    *,
    env: Optional[str] = None,
    overrides: Optional[Mapping[str, Any]] = None,
    config: Optional[PathLike] = None,
    seed: Optional[int] = None,
    steps: Optional[int] = None,
) -> str:
    """The fully resolved experiment config as TOML (as ``cwyc config``), without training.

    Raises :class:`ConfigError` exactly as :func:`train` would.
    """
    return _cwyc.resolve_config(
        preset=preset, env=env, config=_config_layer(config), sets=_sets(overrides, seed, steps)
    )


def presets() -> list[tuple[str, str]]:
    """The agent presets (``cwyc``, ``sac``, ``crafted`` and the ablations) with descriptions."""
    return _cwyc.presets()


def read_summary(run_dir: PathLike) -> dict[str, Any]:
    """``summary.json`` of a run directory (written when a training call stops)."""
    with open(os.path.join(os.fspath(run_dir), "summary.json"), encoding="utf-8") as f:
        return json.load(f)


def evaluate(
    run_dir: PathLike,
    episodes: int = 20,
    *,
    stochastic: bool = False,
    threads: Optional[int] = None,
    policy: str = "learned",
) -> dict[str, Any]:
    """Per-task success and chain hand-overs from the run's newest checkpoint (``cwyc eval``).

    Each task is the forced final task of ``episodes`` rollouts (planner and goal proposal as
    learned; with ``policy="learned"`` the SAC policies act by their modes unless
    ``stochastic``, with ``policy="scripted"`` the arena's scripted controller is driven to the
    chain's subgoals), from start states derived from the run's seed, the same for every
    checkpoint. Keys: ``checkpoint, preset, env_steps, policy, overall`` and ``tasks`` (per task
    ``success, mean_steps_when_solved, episodes, responsive_episodes, success_when_responsive,
    chains`` and ``links``: per chain link ``from, to, reached, handed_over, rate, median_steps,
    mean_steps, reached_when_responsive, handed_over_when_responsive``).
    """
    return json.loads(
        _cwyc.evaluate(os.fspath(run_dir), episodes=episodes, stochastic=stochastic,
                       threads=threads, policy=policy)
    )


def reachability(
    run_dir: PathLike,
    task: str = "heavy",
    *,
    grid: int = 10,
    starts: int = 20,
    threads: Optional[int] = None,
    out: Optional[PathLike] = None,
) -> dict[str, Any]:
    """The reachability map of ``task`` (paper Fig. 4b) from the run's newest checkpoint.

    Same as ``cwyc reachability``: for each of ``grid × grid`` points over the arena, the
    fraction of ``starts`` start states from which the agent brought the task's object there.
    Keys: ``task, env_steps, grid, starts, xs, ys, success`` (``success[row][col]`` at
    ``(xs[col], ys[row])``) and ``coverage``. With ``out``, the JSON is also written there
    (``cwyc.figures`` draws ``<run_dir>/reachability.json``).
    """
    text = _cwyc.reachability_map(
        os.fspath(run_dir), task=task, grid=grid, starts=starts, threads=threads
    )
    if out is not None:
        with open(os.fspath(out), "w", encoding="utf-8") as f:
            f.write(text)
    return json.loads(text)


def goal_value_map(
    run_dir: PathLike, current: str, next: str, *, grid: int = 41, start: int = 0
) -> dict[str, Any]:
    """``G_{current→next}`` over the arena (paper Fig. 5) from the run's newest checkpoint.

    The state ``s`` is the start state of an episode derived from the run's seed and
    ``start``; the goal coordinates of task ``current`` (the ones G proposes) are moved over a
    ``grid × grid`` lattice of cell centres spanning the arena. Keys: ``xs, ys`` (lattice),
    ``value`` (``(grid, grid)`` float32 array, ``value[row, col]`` at ``(xs[col], ys[row])``),
    ``proposed`` (the goal G proposes from ``s``, Eq. S10), ``state`` and ``coordinates`` (the
    base observation and its names), ``varied`` (the two moved coordinates), ``positives``
    (stored positives of the network), ``env_steps``, ``current``, ``next``.

    Raises:
        ConfigError: unknown or equal tasks, a current task without a 2-d goal space, or a run
            whose goal proposal is not learned (the ``crafted``/``random-goals`` presets).
        RunDirError: no checkpoint.
    """
    import numpy as np

    text = _cwyc.goal_value_map(os.fspath(run_dir), current, next, grid=grid, start=start)
    out = json.loads(text)
    out["value"] = np.asarray(out["value"], dtype=np.float32)
    return out

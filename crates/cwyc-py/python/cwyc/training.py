"""Training runs from Python: :func:`train`, :func:`resolve_config`, :func:`read_summary`,
and the analyses of a run's newest checkpoint (:func:`evaluate`, :func:`reachability`,
:func:`goal_value_map`)."""

from __future__ import annotations

import json
import math
import os
from typing import Any, Callable, Mapping, Optional, Union

import numpy as np

from . import _args, _cwyc
from ._cwyc import ConfigError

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


#: Seeds of runs: unsigned 64-bit integers.
_SEED_MAX = 2**64 - 1


def toml_literal(value: Any) -> str:
    """``value`` written as a TOML literal (bool, int, float, str, list/tuple, dict, NumPy
    scalars and arrays). Anything else is a :class:`ConfigError`.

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
        _utf8(value, "value")
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    if isinstance(value, Mapping):
        items = ", ".join(f"{_toml_key(k)} = {toml_literal(v)}" for k, v in value.items())
        return "{ " + items + " }" if items else "{}"
    if isinstance(value, np.ndarray):
        return toml_literal(value.tolist())
    if isinstance(value, np.generic) and value.dtype.kind in "biuf":  # numpy scalars
        return toml_literal(value.item())
    raise ConfigError(f"cannot write {_args.describe(value)} as a TOML value")


def _utf8(text: str, what: str) -> None:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as e:
        raise ConfigError(f"{what} {text[:60]!r} is not valid Unicode: {e}") from None


def _toml_key(key: Any) -> str:
    if not isinstance(key, str) or not key:
        raise ConfigError(f"keys must be non-empty strings, got {_args.describe(key)}")
    _utf8(key, "key")
    if all(c.isascii() and (c.isalnum() or c in "_-") for c in key):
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
                if not isinstance(k, str) or not k:
                    raise ConfigError(
                        f"overrides: keys must be non-empty strings, got {_args.describe(k)} in {prefix!r}"
                    )
                walk(f"{prefix}.{k}", v)
        else:
            try:
                sets.append(f"{prefix}={toml_literal(value)}")
            except ConfigError as e:
                raise ConfigError(f"overrides: {prefix}: {e}") from None
            except RecursionError:
                raise ConfigError(f"overrides: {prefix}: the value is nested too deeply (or contains itself)") from None

    for key, value in _args.mapping(overrides, "overrides").items():
        if not isinstance(key, str) or not key:
            raise ConfigError(f"overrides: keys must be non-empty strings, got {_args.describe(key)}")
        _utf8(key, "overrides: key")
        walk(key, value)
    return sets


def _config_layer(config: Optional[PathLike]) -> Optional[tuple[str, str]]:
    path = _args.optional_path(config, "config")
    if path is None:
        return None
    try:
        with open(path, encoding="utf-8") as f:
            return (path, f.read())
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"config: cannot read {path}: {e}") from None


def _sets(
    overrides: Optional[Mapping[str, Any]], seed: Optional[int], steps: Optional[int]
) -> list[str]:
    seed = _args.optional_integer(seed, "seed", 0, _SEED_MAX)
    steps = _args.optional_integer(steps, "steps", 1, _SEED_MAX)
    sets = override_sets(overrides)
    if seed is not None:
        sets.append(f"seed={seed}")
    if steps is not None:
        sets.append(f"steps={steps}")
    return sets


def _names(preset: Any, env: Any) -> tuple[Optional[str], Optional[str]]:
    """``preset`` and ``env``: ``None`` or the name of a built-in agent / arena preset."""
    preset = _args.optional_string(preset, "preset")
    env = _args.optional_string(env, "env")
    if preset is not None:
        known = [n for n, _ in _cwyc.presets()]
        if preset not in known:
            raise ConfigError(f"preset: unknown agent preset {preset!r} (known: {', '.join(known)})")
    if env is not None:
        known = [n for n, _ in _cwyc.arena_presets()]
        if env not in known:
            raise ConfigError(f"env: unknown arena preset {env!r} (known: {', '.join(known)})")
    return preset, env


def _threads(threads: Any) -> Optional[int]:
    return _args.optional_integer(threads, "threads", *_args.bounds("threads"))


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
    callback: Optional[Callable[[dict[str, Any]], Any]] = None,
    report_every: int = 1,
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
        callback: Called with the training status after every ``report_every``-th cycle and
            after the budget's last cycle: a dict with ``cycle, env_steps, steps_budget,
            wall_time_s, competence`` (task → success rate), ``overall, best_overall`` and
            ``checkpoint`` (the checkpoint written after this cycle, or ``None``). It runs on
            the calling thread with the GIL held; training waits for it and cannot be changed
            by it. An exception it raises stops training (a checkpoint is written first) and is
            raised from ``train`` (``cwyc.sweep`` reports to Ray Tune this way).
        report_every: Cycles between ``callback`` calls (an integer ≥ 1).

    Returns:
        The summary (as in ``summary.json``) plus ``run_dir``.

    Every argument is checked before anything is written: ``steps`` (an integer ≥ 1),
    ``seed`` (an integer in [0, 2⁶⁴ − 1]), ``threads`` (``cwyc.LIMITS["threads"]``),
    ``max_cycles`` (an integer ≥ 0) must be integers (not bools, floats or strings),
    ``progress`` a bool, ``overrides`` a dict.

    Raises:
        ConfigError: an argument of the wrong type or out of range, unknown preset, unknown
            config key or invalid value (the argument or key is named).
        RunDirError: the directory holds another run, or has no checkpoint to resume.
        CheckpointError: a corrupt checkpoint, or one of another version.
        TrainingError: a learning component failed (e.g. a non-finite loss).
        KeyboardInterrupt: on Ctrl-C (SIGINT), after the current cycle has finished and a
            checkpoint has been written; ``train(..., resume="auto")`` continues the run.
    """
    preset, env = _names(preset, env)
    run_dir_s = _args.optional_path(run_dir, "run_dir")
    resume = _args.string(resume, "resume", ("never", "auto", "required"))
    threads = _threads(threads)
    progress = _args.boolean(progress, "progress")
    max_cycles = _args.optional_integer(max_cycles, "max_cycles", 0, _SEED_MAX)
    report_every = _args.integer(report_every, "report_every", 1, _SEED_MAX)
    if callback is not None and not callable(callback):
        raise ConfigError(f"callback must be callable, got {_args.describe(callback)}")
    sets = _sets(overrides, seed, steps)
    on_cycle = None
    if callback is not None:
        def on_cycle(text: str) -> None:
            callback(json.loads(text))
    path, text = _cwyc.train(
        preset=preset,
        env=env,
        config=_config_layer(config),
        sets=sets,
        run_dir=run_dir_s,
        resume=resume,
        threads=threads,
        progress=progress,
        max_cycles=max_cycles,
        callback=on_cycle,
        report_every=report_every,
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
    preset, env = _names(preset, env)
    sets = _sets(overrides, seed, steps)
    return _cwyc.resolve_config(preset=preset, env=env, config=_config_layer(config), sets=sets)


def presets() -> list[tuple[str, str]]:
    """The agent presets (``cwyc``, ``sac``, ``crafted`` and the ablations) with descriptions."""
    return _cwyc.presets()


def read_summary(run_dir: PathLike) -> dict[str, Any]:
    """``summary.json`` of a run directory (written when a training call stops)."""
    path = os.path.join(_args.path(run_dir, "run_dir"), "summary.json")
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise
    except (OSError, ValueError) as e:  # unreadable, not UTF-8, not JSON
        raise _cwyc.RunDirError(f"{path}: {e}") from None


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
    mean_steps, reached_when_responsive, handed_over_when_responsive, median_gap_at_hand_over,
    median_subgoal_error``).
    """
    run_dir = _args.path(run_dir, "run_dir")
    episodes = _args.integer(episodes, "episodes", *_args.bounds("episodes"))
    stochastic = _args.boolean(stochastic, "stochastic")
    threads = _threads(threads)
    policy = _args.string(policy, "policy")
    return json.loads(
        _cwyc.evaluate(run_dir, episodes=episodes, stochastic=stochastic, threads=threads,
                       policy=policy)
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
    run_dir = _args.path(run_dir, "run_dir")
    task = _args.string(task, "task")
    grid = _args.integer(grid, "grid", *_args.bounds("reachability_grid"))
    starts = _args.integer(starts, "starts", *_args.bounds("starts"))
    threads = _threads(threads)
    out = _args.optional_path(out, "out")
    text = _cwyc.reachability_map(run_dir, task=task, grid=grid, starts=starts, threads=threads)
    if out is not None:
        try:
            with open(out, "w", encoding="utf-8") as f:
                f.write(text)
        except OSError as e:
            raise _cwyc.CwycError(f"out: cannot write {out}: {e}") from None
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
    run_dir = _args.path(run_dir, "run_dir")
    current = _args.string(current, "current")
    next = _args.string(next, "next")
    grid = _args.integer(grid, "grid", *_args.bounds("value_grid"))
    start = _args.integer(start, "start", 0, _SEED_MAX)
    text = _cwyc.goal_value_map(run_dir, current, next, grid=grid, start=start)
    out = json.loads(text)
    out["value"] = np.asarray(out["value"], dtype=np.float32)
    return out

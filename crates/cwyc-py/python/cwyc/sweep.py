"""Sweeps on Ray Tune: presets × seeds × config overrides, on one machine or a cluster.

A sweep is described by a TOML spec (``docs/sweeps.md`` has the format; the repository's
``sweeps/fig3.toml`` is the paper's Fig. 3 comparison with the ablations)::

    python -m cwyc.sweep SPEC.toml --out DIR             # a local Ray on this machine
    python -m cwyc.sweep SPEC.toml --out DIR --address ADDR   # an existing Ray cluster
    python -m cwyc.sweep SPEC.toml --out DIR --list      # the trials, one per line
    python -m cwyc.sweep SPEC.toml --out DIR --trial 3   # one trial, without Ray (Slurm arrays)

Every trial is one :func:`cwyc.train` run in its own run directory ``DIR/runs/<trial>``, always
with ``resume="auto"``. That is what makes a sweep restartable: rerunning the same command on
the same ``DIR`` restores the Tune experiment (``Tuner.restore``), and each unfinished trial's
``cwyc.train`` continues its run from the newest checkpoint, bit-identically to an
uninterrupted run (the training loop's own exact resume), instead of from scratch. Tune's
per-trial checkpoint is only a marker naming the run directory and cycle.

The spec is expanded into its trials here, in Python, before Ray starts (grid and sampled
search alike, the samples drawn from the spec's own seed), and every trial's config is resolved
exactly as ``cwyc.train`` would resolve it: an unknown preset, config key or spec field fails
before any trial starts, with a message naming it. The expansion is written to
``DIR/sweep.json``; ``python -m cwyc.figures DIR`` and ``python -m cwyc.aggregate DIR`` read it.

An optional ``[tune]`` table names the metric Tune ranks the trials by (``overall``,
``best_overall`` or ``competence/<task>``, checked against what every trial reports) and adds
Tune's ASHA scheduler, which stops poor trials early from the reports of ``cwyc.train``'s
callback; a stopped trial's run keeps a checkpoint and ``summary.json`` of its last cycle.
Population based training and search algorithms are refused, with the reason
(``docs/sweeps.md``).

Ray is an optional dependency: ``pip install "cwyc[ray]"``. Expanding, listing and running a
single trial do not need it.
"""

from __future__ import annotations

import argparse
import atexit
import itertools
import json
import math
import os
import re
import signal
import sys
import tempfile
import threading
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np

from . import _args
from ._cwyc import ConfigError, CwycError, RunDirError
from .training import override_sets, resolve_config, train

try:  # Python ≥ 3.11
    import tomllib as _toml
except ModuleNotFoundError:  # pragma: no cover - Python 3.9/3.10
    import tomli as _toml  # type: ignore[no-redef]

PathLike = Union[str, "os.PathLike[str]"]

__all__ = ["Trial", "Spec", "load_spec", "expand", "run", "run_trial", "read_sweep",
           "EXIT_INTERRUPTED", "main"]

#: Exit code of ``--trial`` (and of ``cwyc train``) when SIGINT/SIGTERM stopped the run after
#: its checkpoint was written: rerun the same command to continue.
EXIT_INTERRUPTED = 3

#: Seconds a trial stopped by the scheduler holds its process's exit for its run directory
#: (checkpoint and summary.json) to be written.
_STOP_WAIT_S = 600.0

#: The fields a spec may have.
SPEC_FIELDS = {
    "name": "a label for the sweep (default: the spec file's name)",
    "presets": "agent presets, a list (required)",
    "seeds": "a count n (seeds 0..n-1) or a list of seeds (default 1)",
    "steps": "the step budget of every trial (default: the preset's)",
    "env": "the arena preset (default: tool-use), or the 'module:callable' factory of your own Gymnasium environment",
    "world": "with a 'module:callable' env: cwyc.train's goal_spaces, delta, hold_steps, coordinate_names, episode_len",
    "threads": "CPUs per trial, also its training threads (default 2)",
    "report_every": "cycles between reports to Tune (default 10)",
    "max_failures": "retries of a failed trial (default 0)",
    "overrides": "config keys set in every trial",
    "grid": "config keys with a list of values each; every combination is a variant",
    "sample": "random search: num_samples, seed and config keys with distributions",
    "tune": "Tune's metric and mode, and an early-stopping scheduler (ASHA)",
}
_DISTRIBUTIONS = ("uniform", "loguniform", "randint", "choice")


@dataclass(frozen=True)
class Trial:
    """One run of a sweep."""

    index: int
    #: Unique, file-name safe: the run directory is ``<out>/runs/<name>``.
    name: str
    #: Runs of one group differ only in their seed (one line with a band in the figures).
    group: str
    preset: str
    seed: int
    steps: Optional[int]
    env: Optional[str]
    #: Every config key this trial sets (the spec's ``overrides`` and its variant), dotted.
    overrides: dict[str, Any]
    #: The grid or sampled keys of this trial's variant only.
    variant: dict[str, Any] = field(default_factory=dict)
    #: With your own environment (``env = "module:callable"``): the layout arguments of
    #: :func:`cwyc.train` (``goal_spaces``, ``delta``, ...); ``None`` on the arena.
    world: Optional[dict[str, Any]] = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> "Trial":
        return Trial(**{k: d[k] for k in Trial.__dataclass_fields__ if k in d})


@dataclass(frozen=True)
class Spec:
    """A validated, expanded sweep spec."""

    name: str
    trials: list[Trial]
    threads: int
    report_every: int
    max_failures: int
    #: The validated ``[tune]`` table with its defaults filled in (``None``: the spec has none,
    #: Tune's metric is ``overall``, mode ``max``, no scheduler).
    tune: Optional[dict[str, Any]] = None

    def to_dict(self) -> dict[str, Any]:
        d = {
            "name": self.name,
            "threads": self.threads,
            "report_every": self.report_every,
            "max_failures": self.max_failures,
            "trials": [t.to_dict() for t in self.trials],
        }
        if self.tune is not None:  # absent, so a sweep.json of a spec without it is unchanged
            d["tune"] = dict(self.tune)
        return d


def _flatten(prefix: str, table: Any, what: str) -> dict[str, Any]:
    """A TOML table of config keys (nested tables or dotted keys) as ``{dotted key: value}``."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{what} must be a table of config keys, got {_args.describe(table)}")
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, Mapping) and v and not (len(v) == 1 and next(iter(v)) in _DISTRIBUTIONS):
            out.update(_flatten(key, v, what))
        else:
            out[key] = v
    return out


def _label_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return "x".join(_label_value(x) for x in v)
    return str(v)


def _variant_label(variant: Mapping[str, Any]) -> str:
    """``{"agent.sac.lr": 0.001, "env.physics.held_mass_fraction": 0.01}`` →
    ``lr=0.001,held_mass_fraction=0.01``."""
    return ",".join(f"{k.rsplit('.', 1)[-1]}={_label_value(v)}" for k, v in variant.items())


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=,+-]", "_", text)


def _seeds(value: Any) -> list[int]:
    if isinstance(value, list):
        if not value:
            raise ConfigError("seeds: the list is empty")
        seeds = [_args.integer(s, "seeds", 0, 2**64 - 1) for s in value]
        if len(set(seeds)) != len(seeds):
            raise ConfigError(f"seeds: {seeds} repeats a seed")
        return seeds
    n = _args.integer(value, "seeds (a count or a list)", 1, 10**6)
    return list(range(n))


def _draw(key: str, dist: Any, rng: np.random.Generator) -> Any:
    """One value of ``key`` from a ``{uniform|loguniform|randint|choice = [...]}`` table."""
    if not (isinstance(dist, Mapping) and len(dist) == 1 and next(iter(dist)) in _DISTRIBUTIONS):
        raise ConfigError(
            f"sample.{key}: expected one of {{{' | '.join(_DISTRIBUTIONS)} = [...]}}, "
            f"got {_args.describe(dist)}"
        )
    kind, arg = next(iter(dist.items()))
    if not isinstance(arg, list) or not arg:
        raise ConfigError(f"sample.{key}.{kind} must be a non-empty list, got {_args.describe(arg)}")
    if kind == "choice":
        return arg[int(rng.integers(len(arg)))]
    if len(arg) != 2:
        raise ConfigError(f"sample.{key}.{kind} must be [low, high], got {arg}")
    lo, hi = arg
    if kind == "randint":
        lo = _args.integer(lo, f"sample.{key}.randint low", -(2**63))
        hi = _args.integer(hi, f"sample.{key}.randint high", lo)
        return int(rng.integers(lo, hi, endpoint=True))
    for x, name in ((lo, "low"), (hi, "high")):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ConfigError(f"sample.{key}.{kind} {name} must be a finite number, got {_args.describe(x)}")
    if not lo < hi:
        raise ConfigError(f"sample.{key}.{kind}: low {lo} must be below high {hi}")
    if kind == "uniform":
        return float(rng.uniform(lo, hi))
    if lo <= 0:
        raise ConfigError(f"sample.{key}.loguniform: low {lo} must be > 0")
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _variants(grid: Any, sample: Any) -> list[dict[str, Any]]:
    """The grid's combinations, each with ``num_samples`` draws of the sampled keys."""
    variants: list[dict[str, Any]] = [{}]
    if grid is not None:
        flat = _flatten("", grid, "grid")
        for k, values in flat.items():
            if not isinstance(values, list) or not values:
                raise ConfigError(f"grid.{k} must be a non-empty list of values, got {_args.describe(values)}")
        keys = list(flat)
        variants = [dict(zip(keys, combo)) for combo in itertools.product(*(flat[k] for k in keys))]
    if sample is not None:
        if not isinstance(sample, Mapping):
            raise ConfigError(f"sample must be a table, got {_args.describe(sample)}")
        sample = dict(sample)
        n = _args.integer(sample.pop("num_samples", None), "sample.num_samples", 1, 10**5)
        seed = _args.integer(sample.pop("seed", 0), "sample.seed", 0, 2**64 - 1)
        dists = _flatten("", sample, "sample")
        if not dists:
            raise ConfigError("sample: no config keys to sample")
        both = set(dists) & {k for v in variants for k in v}
        if both:
            raise ConfigError(f"sample: {sorted(both)[0]} is also in grid")
        rng = np.random.default_rng(seed)
        variants = [
            {**v, **{k: _draw(k, d, rng) for k, d in dists.items()}}
            for v in variants
            for _ in range(n)
        ]
    return variants


#: The keys of the ``[tune]`` table.
TUNE_FIELDS = {
    "metric": "what Tune ranks trials by: overall, best_overall or competence/<task> (default overall)",
    "mode": "max or min (default max)",
    "scheduler": "asha: stop poor trials early (Tune's ASHAScheduler; default none)",
    "time_attr": "asha's clock: env_steps or cycle (default env_steps)",
    "max_t": "asha: the clock's last rung (default with env_steps: the largest trial budget)",
    "grace_period": "asha: the clock's first rung, before which no trial is stopped (required)",
    "reduction_factor": "asha: a number > 1; 1/reduction_factor of the trials pass each rung (default 4)",
    "brackets": "asha: the number of brackets (default 1)",
    "search_alg": "refused: the trials are expanded from the spec before Ray starts",
}
_ASHA_KEYS = ("time_attr", "max_t", "grace_period", "reduction_factor", "brackets")

_PBT_REFUSED = (
    "tune.scheduler = 'pbt' is refused: population based training continues a trial from "
    "another trial's checkpoint with mutated settings, but a cwyc run resumes only with the "
    "config it was started with (only steps and run.* may change, so that the continued run is "
    "the one an uninterrupted run would be); a mutated trial cannot honestly continue. Use "
    "scheduler = 'asha', or a [grid]/[sample] over the settings"
)
_SEARCH_REFUSED = (
    "tune.search_alg is refused: a sweep's trials are all expanded from the spec before Ray "
    "starts (the grid, and [sample] drawn from the spec's seed), which is what lets every "
    "trial's config be checked first and sweep.json, --list, --trial and the restore of a "
    "killed sweep work; a search algorithm (Optuna, HyperOpt, ...) proposes trials while the "
    "sweep runs. Use [sample] for a random search, with scheduler = 'asha' to stop poor trials "
    "early"
)


def _trial_tasks(t: Trial) -> list[str]:
    """The tasks a trial's training reports competences of (``competence/<task>``)."""
    if t.world is not None:
        return list(_args.mapping(t.world.get("goal_spaces"), "world.goal_spaces"))
    resolved = _toml.loads(resolve_config(t.preset, env=t.env, overrides=t.overrides,
                                          seed=t.seed, steps=t.steps))
    # The arena's tasks: locomotion, then one per object (cwyc_env::arena::task_specs).
    return ["locomotion"] + [o["name"] for o in resolved["env"].get("objects", [])]


def _positive_number(value: Any, name: str, above: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {_args.describe(value)}")
    if not value > above:
        raise ConfigError(f"{name} must be > {above:g}, got {value}")
    return value


def _tune_table(table: Any, trials: Sequence[Trial]) -> dict[str, Any]:
    """The ``[tune]`` table, validated against the trials (the metric must be one that every
    trial reports), with its defaults filled in."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"tune must be a table, got {_args.describe(table)}")
    unknown = [k for k in table if k not in TUNE_FIELDS]
    if unknown:
        raise ConfigError(f"tune: unknown key {unknown[0]!r} (known: {', '.join(TUNE_FIELDS)})")
    if "search_alg" in table:
        raise ConfigError(_SEARCH_REFUSED)
    out: dict[str, Any] = {}
    metric = _args.string(table.get("metric", "overall"), "tune.metric")
    for t in trials:
        reported = ["overall", "best_overall"] + [f"competence/{k}" for k in _trial_tasks(t)]
        if metric not in reported:
            raise ConfigError(
                f"tune.metric {metric!r} is not reported by trial {t.name} (it reports "
                f"{', '.join(reported)})"
            )
    out["metric"] = metric
    out["mode"] = _args.string(table.get("mode", "max"), "tune.mode", ("max", "min"))
    scheduler = table.get("scheduler")
    if scheduler is None:
        given = [k for k in _ASHA_KEYS if k in table]
        if given:
            raise ConfigError(f"tune.{given[0]}: a setting of scheduler = 'asha', which is not set")
        return out
    scheduler = _args.string(scheduler, "tune.scheduler")
    if scheduler == "pbt":
        raise ConfigError(_PBT_REFUSED)
    if scheduler != "asha":
        raise ConfigError(f"tune.scheduler: unknown scheduler {scheduler!r} (known: asha; pbt is "
                          "refused, see docs/sweeps.md)")
    out["scheduler"] = "asha"
    time_attr = _args.string(table.get("time_attr", "env_steps"), "tune.time_attr",
                             ("env_steps", "cycle"))
    out["time_attr"] = time_attr
    if "max_t" in table:
        max_t = _args.integer(table["max_t"], "tune.max_t", 1, 2**63 - 1)
    else:
        budgets = [_trial_steps(t) for t in trials] if time_attr == "env_steps" else [None]
        if any(b is None for b in budgets):
            raise ConfigError(
                "tune.max_t is required with time_attr = 'cycle'" if time_attr == "cycle" else
                "tune.max_t is required: a trial has no step budget in the spec (steps = N)")
        max_t = max(budgets)
    out["max_t"] = max_t
    if "grace_period" not in table:
        raise ConfigError(f"tune.grace_period is required with scheduler = 'asha' (in "
                          f"{time_attr}: no trial is stopped before it)")
    grace = _args.integer(table["grace_period"], "tune.grace_period", 1, 2**63 - 1)
    if grace > max_t:
        raise ConfigError(f"tune.grace_period {grace} is above tune.max_t {max_t}")
    out["grace_period"] = grace
    out["reduction_factor"] = _positive_number(table.get("reduction_factor", 4),
                                               "tune.reduction_factor", 1)
    out["brackets"] = _args.integer(table.get("brackets", 1), "tune.brackets", 1, 100)
    return out


def _scheduler(tune_table: Optional[Mapping[str, Any]]):
    """Tune's scheduler for the ``[tune]`` table (``None``: Tune's default, FIFO)."""
    if not tune_table or tune_table.get("scheduler") is None:
        return None
    from ray.tune.schedulers import ASHAScheduler

    return ASHAScheduler(
        time_attr=tune_table["time_attr"], max_t=tune_table["max_t"],
        grace_period=tune_table["grace_period"],
        reduction_factor=tune_table["reduction_factor"], brackets=tune_table["brackets"],
    )


def _literal(text: str) -> Any:
    """A ``--set`` value: a TOML literal (``1e-3``, ``true``, ``[64, 64]``, ``"x"``), else the
    text itself as a string."""
    try:
        return _toml.loads(f"v = {text}")["v"]
    except _toml.TOMLDecodeError:
        return text


def _over_spec(data: Mapping[str, Any], steps: Optional[int], sets: Sequence[str]) -> dict[str, Any]:
    """The spec's fields with the command line's ``--steps`` and ``--set KEY=VALUE`` over them."""
    data = dict(data)
    if steps is not None:
        data["steps"] = _args.integer(steps, "--steps", 1, 2**64 - 1)
    if sets:
        overrides = _flatten("", data.get("overrides", {}), "overrides")
        for item in sets:
            key, eq, value = str(item).partition("=")
            if not eq or not key.strip():
                raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. agent.sac.lr=1e-3")
            overrides[key.strip()] = _literal(value.strip())
        data["overrides"] = overrides
    return data


def load_spec(spec: Union[PathLike, Mapping[str, Any]], *, steps: Optional[int] = None,
              sets: Sequence[str] = ()) -> Spec:
    """Reads (a path) or takes (a dict as TOML would give it) a sweep spec, validates it and
    expands it into its trials.

    Every trial's config is resolved as :func:`cwyc.train` resolves it, so everything
    ``cwyc.train`` would reject is rejected here, before any trial starts.

    ``steps`` replaces the spec's step budget and each of ``sets`` (``"KEY=VALUE"``, the value
    a TOML literal) is added to its ``overrides``, as ``--steps`` and ``--set`` do on the
    command line (a smoke run of a spec: ``--steps 2000``). Either makes another sweep, which
    needs its own ``--out``.

    Raises:
        ConfigError: an unreadable or invalid spec, an unknown field, preset or config key,
            a bad value; the message names it (and the trial, for a config error).
    """
    default_name = "sweep"
    if isinstance(spec, (str, os.PathLike)):
        path = os.fspath(spec)
        default_name = os.path.splitext(os.path.basename(path))[0] or default_name
        try:
            with open(path, "rb") as f:
                data = _toml.load(f)
        except OSError as e:
            raise ConfigError(f"spec: cannot read {path}: {e}") from None
        except _toml.TOMLDecodeError as e:
            raise ConfigError(f"spec {path}: not valid TOML: {e}") from None
        where = f"spec {path}"
    elif isinstance(spec, Mapping):
        data = dict(spec)
        where = "spec"
    else:
        raise ConfigError(f"spec must be a path or a dict, got {_args.describe(spec)}")
    try:
        return _expand(_over_spec(data, steps, sets), default_name)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None


def _expand(data: Mapping[str, Any], default_name: str) -> Spec:
    unknown = [k for k in data if k not in SPEC_FIELDS]
    if unknown:
        raise ConfigError(f"unknown field {unknown[0]!r} (known: {', '.join(SPEC_FIELDS)})")
    name = _args.string(data.get("name", default_name), "name")
    presets = data.get("presets")
    if isinstance(presets, str):
        presets = [presets]
    if not isinstance(presets, list) or not presets:
        raise ConfigError("presets: a non-empty list of agent presets is required")
    from .training import presets as _known_presets

    known = [n for n, _ in _known_presets()]
    for p in presets:
        if not isinstance(p, str) or p not in known:
            raise ConfigError(f"presets: unknown agent preset {p!r} (known: {', '.join(known)})")
    if len(set(presets)) != len(presets):
        raise ConfigError(f"presets: {presets} repeats a preset")
    seeds = _seeds(data.get("seeds", 1))
    steps = data.get("steps")
    if steps is not None:
        steps = _args.integer(steps, "steps", 1, 2**64 - 1)
    env = data.get("env")
    if env is not None:
        env = _args.string(env, "env")
    world = data.get("world")
    own_world = env is not None and ":" in env
    if world is not None and not own_world:
        raise ConfigError("world: only with your own environment (env = 'module:callable')")
    if own_world:
        world = dict(_args.mapping(world if world is not None else {}, "world"))
        allowed = ("goal_spaces", "delta", "hold_steps", "coordinate_names", "episode_len")
        bad = [k for k in world if k not in allowed]
        if bad:
            raise ConfigError(f"world: unknown key {bad[0]!r} (known: {', '.join(allowed)})")
        # The factory is imported and one environment made now, so a spec that cannot run
        # fails before any trial starts.
        from .training import _make_world

        _make_world(
            env, None,
            goal_spaces=world.get("goal_spaces"), delta=world.get("delta"),
            hold_steps=world.get("hold_steps", 1), coordinate_names=world.get("coordinate_names"),
            episode_len=world.get("episode_len"),
        )
    threads = _args.integer(data.get("threads", 2), "threads", *_args.bounds("threads"))
    report_every = _args.integer(data.get("report_every", 10), "report_every", 1, 2**64 - 1)
    max_failures = _args.integer(data.get("max_failures", 0), "max_failures", 0, 1000)
    shared = _flatten("", data.get("overrides", {}), "overrides")
    variants = _variants(data.get("grid"), data.get("sample"))
    overlap = set(shared) & {k for v in variants for k in v}
    if overlap:
        raise ConfigError(f"{sorted(overlap)[0]} is both in overrides and in grid/sample")
    if "seed" in shared or "steps" in shared:
        raise ConfigError("overrides: set seeds and steps with the spec's own fields")

    trials: list[Trial] = []
    labels = [_variant_label(v) for v in variants]
    long_labels = len(variants) > 1 and (
        max(len(x) for x in labels) > 60 or len(set(labels)) != len(labels)
    )
    for vi, variant in enumerate(variants):
        label = "" if not variant else (f"v{vi:03d}" if long_labels else labels[vi])
        for preset in presets:
            group = preset if not label else f"{preset} {label}"
            for seed in seeds:
                tname = _safe(f"{preset}-{label}-seed{seed}" if label else f"{preset}-seed{seed}")
                overrides = {**shared, **variant}
                t = Trial(index=len(trials), name=tname, group=group, preset=preset, seed=seed,
                          steps=steps, env=env, overrides=overrides, variant=dict(variant),
                          world=world if own_world else None)
                try:
                    override_sets(overrides)
                    if own_world:
                        # The agent's keys are checked when the trial starts (its config is
                        # resolved on the environment's description).
                        env_keys = [k for k in overrides if k.startswith("env.")]
                        if env_keys:
                            raise ConfigError(
                                f"{env_keys[0]}: the description of your own environment comes "
                                "from the environment itself")
                    else:
                        resolve_config(preset, env=env, overrides=overrides, seed=seed,
                                       steps=steps)
                except ConfigError as e:
                    raise ConfigError(f"trial {tname}: {e}") from None
                trials.append(t)
    names = [t.name for t in trials]
    if len(set(names)) != len(names):  # pragma: no cover - labels are unique above
        raise ConfigError("two trials have the same name")
    tune = None if data.get("tune") is None else _tune_table(data["tune"], trials)
    return Spec(name=name, trials=trials, threads=threads, report_every=report_every,
                max_failures=max_failures, tune=tune)


def expand(spec: Union[PathLike, Mapping[str, Any]]) -> list[Trial]:
    """The trials of a spec (:func:`load_spec`)."""
    return load_spec(spec).trials


def _write_atomic(path: str, text: str) -> None:
    d = os.path.dirname(path) or "."
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=d)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def read_sweep(out: PathLike) -> dict[str, Any]:
    """``<out>/sweep.json``: the expanded spec a sweep directory was made from."""
    path = os.path.join(_args.path(out, "out"), "sweep.json")
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise RunDirError(f"{path}: not a sweep directory (no sweep.json)") from None
    except (OSError, ValueError) as e:
        raise RunDirError(f"{path}: {e}") from None


def _prepare_out(spec: Spec, out: str) -> None:
    """Creates ``out`` with ``sweep.json``, or checks that it holds this same sweep."""
    path = os.path.join(out, "sweep.json")
    text = json.dumps(spec.to_dict(), indent=1, sort_keys=True) + "\n"
    if os.path.exists(path):
        old = read_sweep(out)
        if old != json.loads(text):
            raise RunDirError(
                f"{out} holds another sweep ({old.get('name')!r}, {len(old.get('trials', []))} "
                "trials, or other settings): use another --out, or the spec it was made from"
            )
        return
    # Several Slurm array tasks may create the directory at once: only sweep.json's temporary
    # file and runs/ may be there already.
    if os.path.isdir(out) and any(
        not (e.startswith(".tmp-") or e == "runs") for e in os.listdir(out)
    ):
        raise RunDirError(f"{out} is not empty and holds no sweep.json: use another --out")
    os.makedirs(out, exist_ok=True)
    _write_atomic(path, text)
    os.makedirs(os.path.join(out, "runs"), exist_ok=True)


def _metrics(status: Mapping[str, Any]) -> dict[str, Any]:
    m = {
        "cycle": status["cycle"],
        "env_steps": status["env_steps"],
        "overall": status["overall"],
        "best_overall": status["best_overall"],
        "wall_time_s": status["wall_time_s"],
    }
    for task, v in status["competence"].items():
        m[f"competence/{task}"] = v
    return m


def run_trial(trial: Trial, out: PathLike, *, threads: int = 2, report_every: int = 10,
              report=None, progress: bool = False) -> dict[str, Any]:
    """Trains (or continues) one trial in ``<out>/runs/<trial.name>`` with ``resume="auto"``;
    returns its summary. ``report(status)`` is :func:`cwyc.train`'s callback."""
    run_dir = os.path.join(_args.path(out, "out"), "runs", trial.name)
    return train(trial.preset, steps=trial.steps, seed=trial.seed, run_dir=run_dir,
                 env=trial.env, overrides=trial.overrides, resume="auto", threads=threads,
                 progress=progress, callback=report, report_every=report_every,
                 **(trial.world or {}))


def _tune_trainable(config: dict[str, Any]) -> None:
    """The Tune function trainable: one :func:`run_trial`, reporting to Tune."""
    from ray import tune

    trial = Trial.from_dict(config["trial"])
    out = config["out"]
    run_dir = os.path.join(out, "runs", trial.name)
    # The training threads are the CPUs Tune gave the trial (resources_per_trial).
    cpus = tune.get_context().get_trial_resources().required_resources.get("CPU", 1)
    threads = max(1, int(cpus))
    restored = tune.get_checkpoint()
    if restored is not None:
        with restored.as_directory() as d, open(os.path.join(d, "run.json"), encoding="utf-8") as f:
            marker = json.load(f)
        if not os.path.isdir(os.path.join(run_dir, "checkpoints")):
            raise RunDirError(
                f"trial {trial.name}: Tune restores it from cycle {marker['cycle']}, but its "
                f"run directory {run_dir} has no checkpoints (moved or deleted?)"
            )
    reported = []
    # A trial the scheduler (ASHA) stops gets SystemExit(0) from tune.report, in the trial's
    # thread; cwyc.train then writes a checkpoint and summary.json (finished: false) and raises
    # it again, and Tune takes it as the trial's end. Tune ends the trial's process meanwhile:
    # an exit handler holds that exit until the run directory is written.
    written = threading.Event()
    stopping: list[bool] = []

    def wait_for_the_run_directory() -> None:
        if stopping:
            written.wait(timeout=_STOP_WAIT_S)

    atexit.register(wait_for_the_run_directory)

    def report(status: dict[str, Any]) -> None:
        checkpoint = None
        if status["checkpoint"] is not None:
            d = tempfile.mkdtemp(prefix="cwyc-tune-")
            with open(os.path.join(d, "run.json"), "w", encoding="utf-8") as f:
                json.dump({"run_dir": run_dir, "cycle": status["cycle"],
                           "checkpoint": status["checkpoint"]}, f)
            checkpoint = tune.Checkpoint.from_directory(d)
        try:
            tune.report(_metrics(status), checkpoint=checkpoint)
        except SystemExit:
            stopping.append(True)
            raise
        reported.append(status["cycle"])

    try:
        summary = run_trial(trial, out, threads=threads, report_every=config["report_every"],
                            report=report)
    finally:
        written.set()
        if not stopping:
            atexit.unregister(wait_for_the_run_directory)
    if not reported:  # a finished run resumed: nothing trained, report where it stands
        tune.report({
            "cycle": summary["cycles"], "env_steps": summary["env_steps"],
            "overall": summary["final_overall"], "best_overall": summary["best_overall"],
            "wall_time_s": summary["wall_time_s"],
            **{f"competence/{k}": v for k, v in summary["final_competence"].items()},
        })


def _trial_name(tune_trial) -> str:
    """Tune's name and folder of a trial: the sweep's trial name."""
    return tune_trial.config["trial"]["name"]


def _param_space(spec: Spec, out: str) -> dict[str, Any]:
    from ray import tune

    return {
        "trial": tune.grid_search([t.to_dict() for t in spec.trials]),
        "out": out,
        "report_every": spec.report_every,
    }


def run(spec: Union[PathLike, Mapping[str, Any], Spec], out: PathLike, *,
        address: Optional[str] = None, num_cpus: Optional[int] = None, verbose: int = 1):
    """Runs (or restores) the sweep ``spec`` on Ray Tune into ``out``; returns Tune's
    ``ResultGrid``.

    ``address=None`` starts a local Ray on this machine (``num_cpus``: its CPUs, default all);
    otherwise it connects to that cluster (``"auto"``, ``"ray://host:10001"``, ...). When
    ``out`` already holds this sweep, the Tune experiment in ``out/tune`` is restored: finished
    trials stay finished, unfinished and errored ones continue their runs (``resume="auto"``).

    Raises:
        ConfigError: an invalid spec (before Ray starts or anything is written).
        RunDirError: ``out`` holds another sweep, or other files.
        ImportError: Ray Tune is not installed (``pip install "cwyc[ray]"``).
    """
    if not isinstance(spec, Spec):
        spec = load_spec(spec)
    out = os.path.abspath(_args.path(out, "out"))
    if num_cpus is not None:
        num_cpus = _args.integer(num_cpus, "num_cpus", 1, 1 << 20)
    verbose = _args.integer(verbose, "verbose", 0, 3)
    try:
        import ray
        from ray import tune
    except ImportError as e:
        raise ImportError(f"cwyc.sweep needs Ray Tune: pip install \"cwyc[ray]\" ({e})") from None
    _prepare_out(spec, out)
    if not ray.is_initialized():
        if address is None:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=verbose > 0)
        else:
            ray.init(address=address, log_to_driver=verbose > 0)
    tune_table = spec.tune or {}
    trainable = tune.with_resources(_tune_trainable, {"cpu": spec.threads})
    experiment = os.path.join(out, "tune")
    if tune.Tuner.can_restore(experiment):
        print(f"restoring the sweep in {experiment}", file=sys.stderr)
        tuner = tune.Tuner.restore(experiment, trainable, resume_unfinished=True,
                                   resume_errored=True, param_space=_param_space(spec, out))
    else:
        tuner = tune.Tuner(
            trainable,
            param_space=_param_space(spec, out),
            tune_config=tune.TuneConfig(metric=tune_table.get("metric", "overall"),
                                        mode=tune_table.get("mode", "max"),
                                        scheduler=_scheduler(tune_table),
                                        trial_name_creator=_trial_name,
                                        trial_dirname_creator=_trial_name),
            run_config=tune.RunConfig(
                name="tune",
                storage_path=out,
                verbose=verbose,
                failure_config=tune.FailureConfig(max_failures=spec.max_failures),
                # Tune's checkpoints are markers of a few bytes: all are kept (with a limit,
                # Tune snapshots its experiment state at every checkpoint past it).
                checkpoint_config=tune.CheckpointConfig(num_to_keep=None),
            ),
        )
    return tuner.fit()


def _run_one(spec: Spec, out: str, index: int, threads: Optional[int]) -> int:
    """``--trial INDEX``: one trial in this process; SIGTERM/SIGINT checkpoint and exit 3."""
    if not 0 <= index < len(spec.trials):
        raise ConfigError(f"--trial {index}: the sweep has trials 0..{len(spec.trials) - 1}")
    _prepare_out(spec, out)
    trial = spec.trials[index]

    def stop(signum, _frame):
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, stop)
    try:
        summary = run_trial(trial, out, threads=threads or spec.threads)
    except KeyboardInterrupt:
        print(f"trial {trial.name}: stopped with a checkpoint; rerun to continue",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    print(json.dumps({"trial": trial.name, "finished": summary["finished"],
                      "env_steps": summary["env_steps"],
                      "final_overall": summary["final_overall"]}))
    return 0


def _trial_steps(t: Trial) -> Optional[int]:
    """The trial's step budget: the spec's, else its preset's (``None`` for your own world
    without a budget in the spec, whose config is resolved only when it starts)."""
    if t.steps is not None:
        return t.steps
    if t.world is not None:
        return None
    resolved = resolve_config(t.preset, env=t.env, overrides=t.overrides, seed=t.seed)
    return int(_toml.loads(resolved)["steps"])


def _print_list(spec: Spec) -> None:
    """``--list``: one tab-separated line per trial on stdout (so ``| wc -l`` counts them); a
    header and the sweep's budget on stderr."""
    print("index\tname\tpreset\tseed\tsteps\tvariant", file=sys.stderr)
    budgets = []
    for t in spec.trials:
        n = _trial_steps(t)
        budgets.append(n)
        print(f"{t.index}\t{t.name}\t{t.preset}\t{t.seed}\t{'' if n is None else n}\t"
              f"{json.dumps(t.variant)}")
    known = [n for n in budgets if n is not None]
    total = f"{sum(known):,}".replace(",", " ")
    rest = "" if len(known) == len(budgets) else f" ({len(budgets) - len(known)} without a budget)"
    print(f"{len(spec.trials)} trials, {total} env steps in all{rest}, {spec.threads} threads "
          "per trial", file=sys.stderr)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m cwyc.sweep SPEC.toml --out DIR [--address ADDR] [--list | --trial I]
    [--steps N] [--set KEY=VALUE ...]``."""
    ap = argparse.ArgumentParser(
        prog="python -m cwyc.sweep",
        description="Run a sweep (presets x seeds x config overrides) of cwyc.train runs on "
        "Ray Tune. Rerunning it on the same --out continues it.",
    )
    ap.add_argument("spec", metavar="SPEC.toml")
    ap.add_argument("--out", required=True, metavar="DIR",
                    help="sweep directory: sweep.json, runs/<trial>/, tune/")
    ap.add_argument("--address", metavar="ADDR",
                    help="Ray cluster to use (default: start a local Ray on this machine)")
    ap.add_argument("--num-cpus", type=int, metavar="N",
                    help="CPUs of the local Ray (default: all of this machine's)")
    ap.add_argument("--list", action="store_true",
                    help="print the trials (index, name, preset, seed, variant) and exit")
    ap.add_argument("--trial", type=int, metavar="INDEX",
                    help="run only this trial, in this process, without Ray (a Slurm array "
                    f"task); exit code {EXIT_INTERRUPTED} after a signal's checkpoint")
    ap.add_argument("--threads", type=int, metavar="N",
                    help="with --trial: training threads (default: the spec's threads)")
    ap.add_argument("--quiet", action="store_true", help="less of Tune's output")
    ap.add_argument("--steps", type=int, metavar="N",
                    help="every trial's step budget instead of the spec's (a smoke run; "
                    "another sweep, so another --out)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a config key set in every trial, over the spec's overrides "
                    "(repeatable; the value is a TOML literal, e.g. agent.sac.lr=1e-3)")
    args = ap.parse_args(argv)
    try:
        spec = load_spec(args.spec, steps=args.steps, sets=args.set)
        if args.list:
            _print_list(spec)
            return 0
        out = os.path.abspath(args.out)
        if args.trial is not None:
            return _run_one(spec, out, args.trial, args.threads)
        results = run(spec, out, address=args.address, num_cpus=args.num_cpus,
                      verbose=0 if args.quiet else 1)
    except (CwycError, ImportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from .aggregate import aggregate

    table = aggregate(out)
    failed = [r for r in results if r.error is not None]
    print(f"{len(results)} trials, {len(failed)} failed; table: {table}")
    for r in failed:
        print(f"failed: {r.config['trial']['name']}: {r.error}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

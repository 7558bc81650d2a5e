"""Training runs from Python: :func:`train`, :func:`resolve_config`, :func:`read_summary`,
and the analyses of a run's newest checkpoint (:func:`evaluate`, :func:`reachability`,
:func:`goal_value_map`)."""

from __future__ import annotations

import copy
import importlib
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


#: The deepest nesting of tables :func:`override_sets` flattens (the config's own tables are
#: at most a few levels deep).
_MAX_OVERRIDE_DEPTH = 64


def override_sets(overrides: Optional[Mapping[str, Any]]) -> list[str]:
    """``{"agent.sac": {"lr": 1e-3}, "steps": 10}`` → ``["agent.sac.lr=0.001", "steps=10"]``.

    Keys are dotted config paths; nested dicts are flattened into dotted keys (so they merge
    into the preset's table instead of replacing it); values become TOML literals.
    """
    sets: list[str] = []

    def walk(prefix: str, value: Any) -> None:
        # Depth first with an explicit stack (in the dicts' order): a dict nested thousands
        # deep, or one that contains itself, is a ConfigError, not a RecursionError.
        stack = [iter([(prefix, value)])]
        while stack:
            item = next(stack[-1], None)
            if item is None:
                stack.pop()
                continue
            path, v = item
            if isinstance(v, Mapping) and v:
                if len(stack) > _MAX_OVERRIDE_DEPTH:
                    raise ConfigError(
                        f"overrides: {path[:80]}…: nested deeper than {_MAX_OVERRIDE_DEPTH} tables (or contains itself)"
                    )
                for k in v:
                    if not isinstance(k, str) or not k:
                        raise ConfigError(
                            f"overrides: keys must be non-empty strings, got {_args.describe(k)} in {path!r}"
                        )
                stack.append(iter([(f"{path}.{k}", x) for k, x in v.items()]))
                continue
            try:
                sets.append(f"{path}={toml_literal(v)}")
            except ConfigError as e:
                raise ConfigError(f"overrides: {path}: {e}") from None
            except RecursionError:
                raise ConfigError(f"overrides: {path}: the value is nested too deeply (or contains itself)") from None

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
        if _is_gym_id(env):
            raise ConfigError(f"env: {env!r} is a Gymnasium id: only train() takes one (this function is the arena's)")
        if env not in known:
            raise ConfigError(
                f"env: {env!r} is neither an arena preset (known: {', '.join(known)}) nor a registered "
                "Gymnasium id (gymnasium.registry), nor a 'module:callable' factory"
            )
    return preset, env


def _is_gym_id(env: Any) -> bool:
    """Whether ``env`` is the id of a registered Gymnasium environment (``"Pendulum-v1"``)
    rather than an arena preset or a ``module:callable`` name."""
    if not isinstance(env, str) or ":" in env or env in {n for n, _ in _cwyc.arena_presets()}:
        return False
    import gymnasium

    return env in gymnasium.registry


def _gym_factory(env_id: str) -> Callable[[], Any]:
    """A factory of ``gymnasium.make(env_id)`` (with the id's registered wrappers, its
    ``TimeLimit`` included)."""
    import gymnasium

    def make() -> Any:
        return gymnasium.make(env_id)

    return make


def _time_limit(env: Any) -> Optional[int]:
    """The episode length an environment declares: its spec's ``max_episode_steps`` or that of
    a ``TimeLimit`` wrapper anywhere in its wrapper chain (``None``: neither)."""
    steps = getattr(getattr(env, "spec", None), "max_episode_steps", None)
    if steps is not None:
        return steps
    import gymnasium

    seen = 0
    while env is not None and seen < 1000:
        if isinstance(env, gymnasium.wrappers.TimeLimit):
            return getattr(env, "_max_episode_steps", None)
        env = getattr(env, "env", None) if isinstance(env, gymnasium.Wrapper) else None
        seen += 1
    return None


def _planner_table(run_dir: str) -> Optional[dict[str, dict[str, float]]]:
    """B of the run's last logged cycle as ``{task: {predecessor: B(task, predecessor)}}``
    (predecessors ``start``, then the tasks); ``None`` without a logged cycle."""
    from .log import planner_matrix, read_log

    path = os.path.join(run_dir, "log.mcap")
    if not os.path.isfile(path):
        return None
    frame = read_log(path, topics="planner")["planner"]
    if frame.empty:
        return None
    b = planner_matrix(frame)
    return {str(t): {str(c): float(b.at[t, c]) for c in b.columns} for t in b.index}


def _summary(path: str, text: str) -> dict[str, Any]:
    summary = json.loads(text)
    summary["run_dir"] = path
    summary["planner"] = _planner_table(path)
    return summary


def _threads(threads: Any) -> Optional[int]:
    return _args.optional_integer(threads, "threads", *_args.bounds("threads"))


def train(
    preset: Optional[str] = None,
    *,
    steps: Optional[int] = None,
    seed: Optional[int] = None,
    run_dir: Optional[PathLike] = None,
    env: Any = None,
    overrides: Optional[Mapping[str, Any]] = None,
    config: Optional[PathLike] = None,
    resume: str = "never",
    threads: Optional[int] = None,
    progress: bool = False,
    max_cycles: Optional[int] = None,
    callback: Optional[Callable[[dict[str, Any]], Any]] = None,
    report_every: int = 1,
    goal_spaces: Optional[Mapping[str, Any]] = None,
    delta: Any = None,
    hold_steps: int = 1,
    coordinate_names: Optional[Any] = None,
    episode_len: Optional[int] = None,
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
        env: Arena preset (``"tool-use"`` if ``None``; see :func:`cwyc.arena_presets`), or
            your own environment (below), e.g. a registered Gymnasium id (``"Pendulum-v1"``).
        overrides: Config keys to set, dotted paths to values, e.g.
            ``{"agent.sac.hidden": [64, 64], "env.episode_len": 300}``; nested dicts are
            flattened. Applied after ``config`` and before ``seed``/``steps``.
        config: A TOML file merged over the preset (as ``cwyc train --config``).
        resume: ``"never"`` (a directory holding a run is an error), ``"auto"`` (continue if
            there is a checkpoint, else start) or ``"required"`` (a missing checkpoint is an
            error). On resume only ``steps`` and ``run.*`` may differ from the stored config.
        threads: Threads for rollouts and SAC updates (default: all cores). Results do not
            depend on it.
        progress: Print a progress line (cycle, env steps, speed, competence) on stderr every
            10 s. What the session warns about (a newest checkpoint that could not be used,
            skipped for an older one) is raised as a ``RuntimeWarning`` in any case.
        max_cycles: Stop after this many cycles of this call, with a checkpoint, as if
            interrupted (the summary then says ``finished: False``).
        callback: Called with the training status after every ``report_every``-th cycle and
            after the budget's last cycle: a dict with ``cycle, env_steps, steps_budget,
            wall_time_s, competence`` (task → success rate), ``overall, best_overall`` and
            ``checkpoint`` (the checkpoint written after this cycle, or ``None``) and
            ``timing`` (the cycle's seconds: ``cycle_s, rollout_s, learn_s, sac_s,
            forward_model_s, goal_proposal_s``, and ``steps_per_s``), and the records the
            cycle logged, the same values: ``allocation`` (``/allocation``), ``planner``
            (``/planner``, B), ``losses`` (``/losses``) and ``goal_proposal`` (the
            ``/goal_proposal/weights`` record without the weights: ``current, next,
            positives, subgoal_error, subgoal_within`` per network; ``None`` in a cycle that
            logged none), as ``docs/python.md`` describes; :func:`cwyc.callbacks.scalars`
            turns a status into TensorBoard / W&B scalars. It runs on
            the calling thread with the GIL held; training waits for it and cannot be changed
            by it. An exception it raises stops training (a checkpoint is written first) and is
            raised from ``train`` (``cwyc.sweep`` reports to Ray Tune this way).
        report_every: Cycles between ``callback`` calls (an integer ≥ 1).
        goal_spaces, delta, hold_steps, coordinate_names, episode_len: only with your own
            environment, below.

    **Your own environment.** ``env`` may instead be a Gymnasium environment, a class or
    function of no arguments returning a new one, the ``"module:callable"`` name of such a
    factory, or the id of a registered Gymnasium environment (``"Pendulum-v1"``, made with
    ``gymnasium.make``), with 1-d ``Box`` observation and action spaces; the agent then trains on it
    through the same driver as the arena, with the same run directory (``config.toml``,
    ``log.mcap``, ``checkpoints/``, ``summary.json``), lock and exact resume. ``goal_spaces`` names the tasks and their goal
    coordinates (``{"reach": [0, 1], "push": ["box.x", "box.y"]}``, indices or names from
    ``coordinate_names``, default ``x0, x1, …``), ``delta`` their precision δ (a number or task
    → number; required, there is no default), ``hold_steps`` the steps within δ success needs
    (default 1, the paper's Eq. S2), ``episode_len`` the rollout length ``T_T`` (default the
    env's ``spec.max_episode_steps``, or the limit of a ``TimeLimit`` wrapper around it), and
    ``steps`` is required. Goals
    of the final task come from the reset's ``info["goals"]`` (task → goal) or are drawn
    uniformly in the observation space's box; rewards are ignored, and an episode that ends
    before ``episode_len`` is an error. One environment per rollout of a cycle: a factory is
    called for each, an instance is copied (``copy.deepcopy``). Only ``agent.*``, ``seed``,
    ``steps`` and ``run.*`` overrides apply (the world's description comes from the
    environment). The run's ``config.toml`` records the world's layout and, for a factory that
    can be imported by its ``__module__`` and ``__qualname__`` (not ``__main__``, not a lambda
    or a function defined inside another), its ``module:callable``: ``train(run_dir=D,
    resume="auto")`` and ``evaluate(D)`` then re-make the environment from it; otherwise give
    ``env=`` again (a changed environment is refused as another run's). See
    ``docs/environments.md``.

    Returns:
        The summary (as in ``summary.json``) plus ``run_dir`` and ``planner``: the task
        planner's B of the last cycle as a named task × predecessor table, ``{task:
        {predecessor: B(task, predecessor)}}`` with predecessors ``start``, then the tasks
        (``None`` if no cycle was logged), read from the log as
        :func:`cwyc.log.planner_matrix` reads it.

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
    resumed_world = None
    if env is None and run_dir is not None and resume != "never":
        resumed_world = _stored_world(run_dir)
    if (env is not None and not (isinstance(env, str) and ":" not in env)) or _is_gym_id(env) or resumed_world is not None:
        return _train_env(
            env,
            stored=resumed_world,
            goal_spaces=goal_spaces,
            delta=delta,
            hold_steps=hold_steps,
            coordinate_names=coordinate_names,
            episode_len=episode_len,
            preset=preset,
            steps=steps,
            seed=seed,
            overrides=overrides,
            config=config,
            run_dir=run_dir,
            resume=resume,
            threads=threads,
            progress=progress,
            max_cycles=max_cycles,
            callback=callback,
            report_every=report_every,
        )
    own_env_only = {
        "goal_spaces": goal_spaces is not None,
        "delta": delta is not None,
        "hold_steps": hold_steps != 1,
        "coordinate_names": coordinate_names is not None,
        "episode_len": episode_len is not None,
    }
    refused = [k for k, given in own_env_only.items() if given]
    if refused:
        raise ConfigError(f"{', '.join(refused)}: only with your own environment (env=<a Gymnasium env>)")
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
    return _summary(path, text)



class _GymAdapter:
    """A Gymnasium environment as the CWYC agent sees it (``train(env=<gymnasium.Env>)``).

    ``reset(seed)`` returns the flat observation and one goal per task: the ``goals`` entry of
    the reset's ``info`` (task name → goal) if the environment gives one, else drawn uniformly
    in the goal coordinates' ranges of the observation space from ``seed``. ``step(action)``
    maps the agent's action from ``[-1, 1]`` onto the action space's box and returns the flat
    observation; the reward is ignored (CWYC has no external reward), and an episode that ends
    before ``episode_len`` steps is an error (CWYC runs every rollout for up to
    ``episode_len`` steps and ends it itself).
    """

    def __init__(self, env: Any, tasks: list[tuple[str, list[int]]], episode_len: int) -> None:
        self.env = env
        self.tasks = tasks
        self.episode_len = episode_len
        space = env.observation_space
        self.obs_low = np.asarray(space.low, dtype=np.float64).ravel()
        self.obs_high = np.asarray(space.high, dtype=np.float64).ravel()
        act = env.action_space
        self.act_low = np.asarray(act.low, dtype=np.float64).ravel()
        self.act_high = np.asarray(act.high, dtype=np.float64).ravel()
        self.act_shape = act.shape
        self.act_dtype = act.dtype
        self.t = 0

    def reset(self, seed: int) -> tuple[list[float], list[float]]:
        obs, info = self.env.reset(seed=int(seed))
        given = info.get("goals") if isinstance(info, Mapping) else None
        goals: list[float] = []
        rng = np.random.default_rng(int(seed))
        for name, idx in self.tasks:
            if given is not None:
                if name not in given:
                    raise ConfigError(f"env: reset's info['goals'] has no goal for task {name!r}")
                g = np.asarray(given[name], dtype=np.float64).ravel()
                if g.shape != (len(idx),) or not np.all(np.isfinite(g)):
                    raise ConfigError(
                        f"env: reset's info['goals'][{name!r}] must be {len(idx)} finite numbers, got {given[name]!r}"
                    )
            else:
                lo, hi = self.obs_low[idx], self.obs_high[idx]
                if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
                    raise ConfigError(
                        f"env: task {name!r}: the observation space is unbounded in its goal coordinates, "
                        "so goals cannot be drawn; give them in reset's info['goals']"
                    )
                g = rng.uniform(lo, hi)
            goals.extend(float(x) for x in g)
        self.t = 0
        return self._flat(obs), goals

    def step(self, action: list[float]) -> list[float]:
        a = np.asarray(action, dtype=np.float64)
        a = self.act_low + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (self.act_high - self.act_low)
        obs, _reward, terminated, truncated, _info = self.env.step(
            a.reshape(self.act_shape).astype(self.act_dtype)
        )
        self.t += 1
        if terminated or (truncated and self.t < self.episode_len):
            raise ConfigError(
                f"env: the environment ended its episode after {self.t} steps "
                f"({'terminated' if terminated else 'truncated'}); CWYC runs rollouts of up to "
                f"episode_len = {self.episode_len} steps and needs environments that keep going "
                "(give a smaller episode_len, or remove the ending)"
            )
        return self._flat(obs)

    @staticmethod
    def _flat(obs: Any) -> list[float]:
        return [float(x) for x in np.asarray(obs, dtype=np.float64).ravel()]


def _box(space: Any, what: str) -> tuple[np.ndarray, np.ndarray]:
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    shape = getattr(space, "shape", None)
    if low is None or high is None or shape is None or len(shape) != 1:
        raise ConfigError(f"env: the {what} space must be a 1-d gymnasium.spaces.Box, got {space!r}")
    return np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)


def _import_factory(name: str) -> Any:
    """The callable ``module:qualname`` names."""
    module, _, qual = name.partition(":")
    if not module or not qual:
        raise ConfigError(f"env: {name!r} is not a 'module:callable' name")
    try:
        obj: Any = importlib.import_module(module)
        for part in qual.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"env: cannot import the environment factory {name!r}: {e}") from None
    if not callable(obj):
        raise ConfigError(f"env: {name!r} is not callable")
    return obj


def _factory_name(factory: Any) -> Optional[str]:
    """``module:qualname`` of a factory that can be imported back as itself, else ``None``."""
    module = getattr(factory, "__module__", None)
    qual = getattr(factory, "__qualname__", None)
    if not isinstance(module, str) or not isinstance(qual, str) or module == "__main__" or "<" in qual:
        return None
    name = f"{module}:{qual}"
    try:
        return name if _import_factory(name) is factory else None
    except ConfigError:
        return None


def _stored_world(run_dir: Any) -> Optional[dict[str, Any]]:
    """The ``env`` table of a Python world's run in ``run_dir`` (``None``: no run there, or an
    arena's)."""
    path = _args.path(run_dir, "run_dir")
    if not os.path.isfile(os.path.join(path, "config.toml")):
        return None
    kind, env = _cwyc.run_world(path)
    return json.loads(env) if kind == "python" else None


def _describe(
    first: Any,
    *,
    goal_spaces: Any,
    delta: Any,
    hold_steps: Any,
    coordinate_names: Any,
    episode_len: Any,
) -> tuple[dict[str, Any], list[tuple[str, list[int]]]]:
    """The world's description (``PythonWorld`` on the Rust side) read from the environment
    and the arguments, with each task's goal coordinates as indices."""
    obs_low, obs_high = _box(first.observation_space, "observation")
    act_low, act_high = _box(first.action_space, "action")
    if not (np.all(np.isfinite(act_low)) and np.all(np.isfinite(act_high))):
        raise ConfigError("env: the action space must be bounded (CWYC's policies act in [-1, 1])")
    n = obs_low.shape[0]
    if coordinate_names is None:
        names = [f"x{i}" for i in range(n)]
    else:
        names = [_args.string(c, "coordinate_names[]") for c in coordinate_names]
        if len(names) != n or len(set(names)) != n:
            raise ConfigError(f"coordinate_names: {n} distinct names expected, got {names!r}")
    if goal_spaces is None:
        raise ConfigError("goal_spaces: required with your own environment (task name -> coordinates)")
    tasks: list[tuple[str, list[int]]] = []
    for task, coords in _args.mapping(goal_spaces, "goal_spaces").items():
        task = _args.string(task, "goal_spaces key")
        if isinstance(coords, (str, bytes)) or not hasattr(coords, "__iter__"):
            raise ConfigError(f"goal_spaces[{task!r}]: a list of coordinates expected, got {_args.describe(coords)}")
        idx = []
        for c in coords:
            if isinstance(c, str):
                if c not in names:
                    raise ConfigError(f"goal_spaces[{task!r}]: unknown coordinate {c!r} (known: {', '.join(names)})")
                idx.append(names.index(c))
            else:
                idx.append(_args.integer(c, f"goal_spaces[{task!r}][]", 0, n - 1))
        tasks.append((task, idx))
    if delta is None:
        raise ConfigError("delta: required with your own environment (a number, or task name -> number)")
    deltas = {}
    for task, _ in tasks:
        d = delta.get(task) if isinstance(delta, Mapping) else delta
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not math.isfinite(d) or d <= 0:
            raise ConfigError(f"delta[{task!r}]: a positive number expected, got {_args.describe(d)}")
        deltas[task] = float(d)
    hold = _args.integer(hold_steps, "hold_steps", 1, 10_000)
    if episode_len is None:
        episode_len = _time_limit(first)
        if episode_len is None:
            raise ConfigError(
                "episode_len: required (the environment has no spec.max_episode_steps and no TimeLimit wrapper)"
            )
    episode_len = _args.integer(episode_len, "episode_len", 1, 10**7)
    description = {
        "coordinates": names,
        "bounds": [[float(lo), float(hi)] for lo, hi in zip(obs_low, obs_high)],
        "tasks": [
            {"name": t, "goal": [names[i] for i in idx], "delta": deltas[t], "hold_steps": hold}
            for t, idx in tasks
        ],
        "action_dim": int(act_low.shape[0]),
        "episode_len": episode_len,
    }
    return description, tasks


def _from_stored(stored: dict[str, Any]) -> dict[str, Any]:
    """The arguments of :func:`_describe` that reproduce a stored description."""
    tasks = stored.get("tasks", [])
    return {
        "coordinate_names": stored.get("coordinates"),
        "goal_spaces": {t["name"]: t["goal"] for t in tasks},
        "delta": {t["name"]: t["delta"] for t in tasks},
        "hold_steps": tasks[0]["hold_steps"] if tasks else 1,
        "episode_len": stored.get("episode_len"),
    }


def _make_world(env: Any, stored: Optional[dict[str, Any]], **described: Any):
    """``(description, make_adapter)`` for a Python world: ``env`` (an instance, a factory or
    its ``module:callable`` name) or, when ``env`` is ``None``, the factory ``stored`` names,
    with the layout from the arguments or, where they are not given, from ``stored``."""
    if env is None:
        factory = stored.get("factory") if stored else None
        if factory is None:
            raise ConfigError(
                "env: the run was trained on an environment given as an instance or a factory "
                "that cannot be imported; give env= again to resume or evaluate it"
            )
        env = factory
    if stored is not None:
        for key, value in _from_stored(stored).items():
            if described.get(key) is None or (key == "hold_steps" and described[key] == 1):
                described[key] = value
    name: Optional[str] = None
    if _is_gym_id(env):
        name = env
        env = _gym_factory(env)
    elif isinstance(env, str):
        name = env
        env = _import_factory(env)
    if callable(env) and (isinstance(env, type) or not hasattr(env, "step")):
        make = env
        name = name or _factory_name(make)
        first = make()
    else:
        first = env
        make = None
    if not (hasattr(first, "reset") and hasattr(first, "step")):
        raise ConfigError(f"env: a Gymnasium environment (or a function making one) expected, got {_args.describe(first)}")
    description, tasks = _describe(first, **described)
    if name is not None:
        description["factory"] = name
    made = [first]
    episode_len = description["episode_len"]

    def make_adapter() -> _GymAdapter:
        e = made.pop() if made else (make() if make is not None else copy.deepcopy(first))
        return _GymAdapter(e, tasks, episode_len)

    return description, make_adapter


def _train_env(
    env: Any,
    *,
    stored: Optional[dict[str, Any]],
    goal_spaces: Any,
    delta: Any,
    hold_steps: Any,
    coordinate_names: Any,
    episode_len: Any,
    preset: Any,
    steps: Any,
    seed: Any,
    overrides: Any,
    config: Any,
    run_dir: Any,
    resume: Any,
    threads: Any,
    progress: Any,
    max_cycles: Any,
    callback: Any,
    report_every: Any,
) -> dict[str, Any]:
    """``train(env=<a Gymnasium environment>)``: see :func:`train`."""
    if config is not None:
        raise ConfigError("config: not available with your own environment (give overrides)")
    resume = _args.string(resume, "resume", ("never", "auto", "required"))
    run_dir_s = _args.optional_path(run_dir, "run_dir")
    if stored is None and run_dir_s is not None and resume != "never":
        stored = _stored_world(run_dir_s)
    if steps is None and stored is None:
        raise ConfigError("steps: required with your own environment (a budget in env steps)")
    threads = _threads(threads) or 1
    progress = _args.boolean(progress, "progress")
    max_cycles = _args.optional_integer(max_cycles, "max_cycles", 0, _SEED_MAX)
    report_every = _args.integer(report_every, "report_every", 1, _SEED_MAX)
    if callback is not None and not callable(callback):
        raise ConfigError(f"callback must be callable, got {_args.describe(callback)}")
    description, make_adapter = _make_world(
        env,
        stored,
        goal_spaces=goal_spaces,
        delta=delta,
        hold_steps=hold_steps,
        coordinate_names=coordinate_names,
        episode_len=episode_len,
    )
    sets = _sets(overrides, seed, steps)
    on_cycle = None
    if callback is not None:
        def on_cycle(text: str) -> None:
            callback(json.loads(text))
    path, text = _cwyc.train_world(
        make_adapter,
        json.dumps(description),
        preset=_args.optional_string(preset, "preset"),
        sets=sets,
        run_dir=run_dir_s,
        resume=resume,
        threads=threads,
        progress=progress,
        max_cycles=max_cycles,
        callback=on_cycle,
        report_every=report_every,
    )
    return _summary(path, text)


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
    env: Any = None,
    checkpoint: Union[int, PathLike, None] = None,
    seed: Optional[int] = None,
) -> dict[str, Any]:
    """Per-task success and chain hand-overs from the run's newest checkpoint (``cwyc eval``).

    ``checkpoint`` evaluates another checkpoint of the run: a cycle number (``40``), a name in
    ``run_dir/checkpoints`` (``"cycle-00000040"``) or a checkpoint directory's path (as
    ``cwyc eval --checkpoint``). ``seed`` draws the start states and action noise from another
    seed than the run's (the default, so every checkpoint meets the same episodes; ``cwyc eval
    --seed``).

    Each task is the forced final task of ``episodes`` rollouts (planner and goal proposal as
    learned; with ``policy="learned"`` the SAC policies act by their modes unless
    ``stochastic``, with ``policy="scripted"`` the arena's scripted controller is driven to the
    chain's subgoals), from start states derived from the run's seed, the same for every
    checkpoint. Keys: ``checkpoint, preset, env_steps, policy, overall`` and ``tasks`` (per task
    ``success, mean_steps_when_solved, episodes, responsive_episodes, success_when_responsive,
    chains`` and ``links``: per chain link ``from, to, reached, handed_over, rate, median_steps,
    mean_steps, reached_when_responsive, handed_over_when_responsive, median_gap_at_hand_over,
    median_subgoal_error``).

    A run on your own environment is evaluated on that environment, re-made from the
    factory its ``config.toml`` names, or from ``env`` (an instance or a factory, as given to
    :func:`train`) when it names none; only ``policy="learned"`` applies there.
    """
    run_dir = _args.path(run_dir, "run_dir")
    episodes = _args.integer(episodes, "episodes", *_args.bounds("episodes"))
    stochastic = _args.boolean(stochastic, "stochastic")
    threads = _threads(threads)
    policy = _args.string(policy, "policy")
    checkpoint = _checkpoint_dir(run_dir, checkpoint)
    seed = _args.optional_integer(seed, "seed", 0, _SEED_MAX)
    stored = _stored_world(run_dir) if os.path.isdir(run_dir) else None
    if stored is not None:
        if policy != "learned":
            raise ConfigError(f"policy: {policy!r} needs the arena's scripted controller; your own environment has none")
        _, make_adapter = _make_world(
            env, stored, goal_spaces=None, delta=None, hold_steps=1, coordinate_names=None, episode_len=None
        )
        return json.loads(
            _cwyc.evaluate_world(run_dir, make_adapter, episodes=episodes, stochastic=stochastic,
                                 threads=threads or 1, checkpoint=checkpoint, seed=seed)
        )
    if env is not None:
        raise ConfigError("env: only for a run on your own environment")
    return json.loads(
        _cwyc.evaluate(run_dir, episodes=episodes, stochastic=stochastic, threads=threads,
                       policy=policy, checkpoint=checkpoint, seed=seed)
    )


def _checkpoint_dir(run_dir: str, checkpoint: Any) -> Optional[str]:
    """The checkpoint directory ``checkpoint`` names in ``run_dir``: ``None`` (the newest), a
    cycle number, a name in ``run_dir/checkpoints`` or a path."""
    if checkpoint is None:
        return None
    if isinstance(checkpoint, (int, np.integer)) and not isinstance(checkpoint, (bool, np.bool_)):
        n = _args.integer(checkpoint, "checkpoint", 0, _SEED_MAX)
        candidates = [os.path.join(run_dir, "checkpoints", f"cycle-{n:08d}")]
    else:
        given = _args.path(checkpoint, "checkpoint (a cycle number, a name or a path)")
        candidates = [given, os.path.join(run_dir, "checkpoints", given)]
    for c in candidates:
        if os.path.isdir(c):
            return c
    raise _cwyc.RunDirError(
        f"checkpoint: no checkpoint {checkpoint!r} in {os.path.join(run_dir, 'checkpoints')} "
        "(give a cycle number, a name there or a checkpoint directory)"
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

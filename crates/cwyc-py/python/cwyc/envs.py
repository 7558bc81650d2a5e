"""Gymnasium environments on top of the Rust arena.

* :class:`ToolUseEnv`: one task of the arena as a ``gymnasium.Env``; the Box observation is
  the paper's UVFA input ``[s, g]``: the arena state followed by the task's goal (names in
  :attr:`ToolUseEnv.observation_names`, e.g. ``goal.x, goal.y`` last).
* :class:`ToolUseGoalEnv`: the same with dict observations (``observation``, ``achieved_goal``,
  ``desired_goal``) and a vectorised :meth:`~ToolUseGoalEnv.compute_reward`, for HER-style
  libraries.
* :class:`ToolUseVectorEnv`: many arenas stepped in Rust in one call (``gymnasium.vector``
  conventions: next-step autoreset, sub-env ``i`` seeded with ``seed + i``, ``_key`` masks in
  ``info``); sub-env ``i`` behaves exactly as a :class:`ToolUseEnv` reset with ``seed + i``.

Reward is the paper's dense ``-‖s_m − g‖`` (Suppl. A.1) in the task's goal space, success is
``‖s_m − g‖ ≤ δ`` held for ``hold_steps`` (default 5) consecutive steps (Eq. S2 with the
original's hold) counted as the training loop counts it (``cwyc_core::SuccessTracker``,
"reached, then held"): steps within δ count only once the goal has been out of reach in the
episode, the state at reset included (the arena's presets never draw a goal within δ at reset,
but an arena of one's own may). An episode terminates at success and is truncated after the
arena's ``episode_len`` (T_T = 1600) steps; a step after either, or before the first reset,
raises :class:`ResetNeeded`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Optional, Sequence, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector.utils import batch_space

from . import _args
from ._cwyc import ActionError, Arena, ConfigError, ResetNeeded, VecArena

#: Bound used for velocity coordinates in the observation space (m/s). The agent's top speed
#: under full thrust is about 6 m/s.
VELOCITY_BOUND = 50.0


def _observation_bounds(names: Sequence[str], half_size: float) -> tuple[np.ndarray, np.ndarray]:
    low = np.empty(len(names), dtype=np.float32)
    high = np.empty(len(names), dtype=np.float32)
    for i, name in enumerate(names):
        if name.endswith(".held"):
            low[i], high[i] = 0.0, 1.0
        elif name.endswith(".vx") or name.endswith(".vy"):
            low[i], high[i] = -VELOCITY_BOUND, VELOCITY_BOUND
        else:
            low[i], high[i] = -half_size, half_size
    return low, high


def _goal_names(goal_coordinates: Sequence[str]) -> tuple[str, ...]:
    """``heavy.x, heavy.y`` → ``goal.x, goal.y`` (``goal.<name>`` if the suffixes repeat)."""
    suffixes = [n.rsplit(".", 1)[-1] for n in goal_coordinates]
    if len(set(suffixes)) == len(suffixes):
        return tuple(f"goal.{s}" for s in suffixes)
    return tuple(f"goal.{n}" for n in goal_coordinates)


def _distance(achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """``‖achieved − goal‖`` over the last axis in float32, computed the same way for one env
    and for a batch (so the vector env's rewards equal the single env's bit for bit)."""
    d = np.asarray(achieved, dtype=np.float32) - np.asarray(goal, dtype=np.float32)
    return np.sqrt(np.sum(d * d, axis=-1, dtype=np.float32))


def _refuse_masked(value: Any, name: str) -> None:
    """A masked array's mask would be ignored (its data used as is): refused."""
    if np.ma.isMaskedArray(value):
        raise ActionError(f"{name} is a masked array: its mask would be ignored; give the values to use (e.g. .filled(0))")


def _success_step(within: Any, armed: Any, streak: Any) -> tuple[Any, Any]:
    """One step of core's success rule (``cwyc_core::SuccessTracker::update``), for one env
    or elementwise for arrays: out of reach arms the tracker and resets the streak; within δ
    counts only once armed. Returns ``(armed, streak)``."""
    armed = np.logical_or(armed, np.logical_not(within))
    streak = np.where(within, np.where(armed, streak + 1, streak), 0)
    return armed, streak


def _check_action(action: Any) -> np.ndarray:
    _refuse_masked(action, "action")
    try:
        a = np.asarray(action)
    except Exception as e:  # ragged lists, objects whose __array__ fails
        raise ActionError(f"action must be an array of 2 real numbers: {e}") from None
    if a.shape != (2,):
        raise ActionError(f"action must have shape (2,), got {a.shape}")
    if a.dtype.kind not in "iuf":
        raise ActionError(f"action must be real numbers, got dtype {a.dtype}")
    return a


def _check_seed(seed: Any, name: str = "seed") -> Optional[int]:
    """``None`` or a non-negative integer (Gymnasium's rule; bools and floats are rejected)."""
    return _args.optional_integer(seed, name, 0)


def _check_options(options: Any) -> Mapping:
    return _args.mapping(options, "options")


def _refuse_unknown(cls: str, unknown: Mapping[str, Any], known: Sequence[str]) -> None:
    """Keywords an env does not take (``gymnasium.make("cwyc/ToolUse-v0", colour=1)``) are a
    :class:`ConfigError` naming them, not Python's ``TypeError``."""
    if unknown:
        raise ConfigError(f"{cls}: unknown argument(s) {', '.join(sorted(unknown))} (known: {', '.join(known)})")


def _task_index(task: Any, names: Sequence[str]) -> int:
    if isinstance(task, str):
        if task not in names:
            raise ConfigError(f"unknown task {task!r} (known: {', '.join(names)})")
        return list(names).index(task)
    return _args.integer(task, "task (a task name or index)", 0, len(names) - 1)


class ToolUseEnv(gym.Env):
    """One task of the CWYC arena as a Gymnasium environment.

    The observation is ``[s, g]`` (the paper's UVFA input): the arena state ``s``
    (:attr:`state_names`) followed by the episode's goal ``g`` for the task
    (:attr:`goal_names`, ``goal.x, goal.y``); :attr:`observation_names` names every
    coordinate and ``obs[env.goal_slice]`` is the goal (also ``info["goal"]``).

    Args:
        task: the task, by name (``"locomotion"``, ``"tool"``, ``"heavy"``, ``"unreliable"``,
            ``"random"`` in ``tool-use``) or index.
        preset: the arena preset (``"tool-use"`` or ``"distractor"``).
        config: an arena description in TOML; replaces ``preset``.
        render_mode: ``None`` or ``"rgb_array"``.
        render_size: frame size in pixels, in ``cwyc.LIMITS["render_size"]`` ([16, 4096]).
        episode_len: steps after which an episode is truncated, in
            ``cwyc.LIMITS["episode_len"]``; default the arena's (T_T = 1600 in the presets).
            ``gymnasium.make`` wraps the env in a ``TimeLimit`` of the registered
            ``max_episode_steps`` (1600): for a longer ``episode_len`` give
            ``max_episode_steps`` to ``make`` too.

    Raises:
        ConfigError: an argument of the wrong type or out of range (the message names it), an
            unknown task or preset, an invalid arena config.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: Union[str, int] = "heavy",
        preset: str = "tool-use",
        config: Optional[str] = None,
        render_mode: Optional[str] = None,
        render_size: int = 320,
        episode_len: Optional[int] = None,
        **unknown: Any,
    ) -> None:
        _refuse_unknown(
            type(self).__name__, unknown, ("task", "preset", "config", "render_mode", "render_size", "episode_len")
        )
        if render_mode is not None:
            _args.string(render_mode, "render_mode", tuple(self.metadata["render_modes"]))
        lo, hi = _args.bounds("render_size")
        self.render_size = _args.integer(render_size, "render_size", lo, hi)
        self._arena = Arena(_args.string(preset, "preset"), _args.optional_string(config, "config"))
        self.task_names: tuple[str, ...] = tuple(self._arena.task_names)
        self.task_index = _task_index(task, self.task_names)
        self.task = self.task_names[self.task_index]
        spec = self._arena.tasks[self.task_index]
        self.goal_indices = np.asarray(spec["goal_indices"], dtype=np.intp)
        self.delta = float(spec["delta"])
        self.hold_steps = int(spec["hold_steps"])
        #: The arena state's coordinates (as ``cwyc env info`` prints them).
        self.state_names: tuple[str, ...] = tuple(self._arena.coordinate_names)
        #: The goal's coordinates in the observation: ``goal.x, goal.y``.
        self.goal_names: tuple[str, ...] = _goal_names(spec["goal_coordinates"])
        #: The name of every observation coordinate: the state's, then the goal's.
        self.observation_names: tuple[str, ...] = self.state_names + self.goal_names
        #: Same as :attr:`observation_names`.
        self.coordinate_names: tuple[str, ...] = self.observation_names
        n = len(self.state_names)
        #: ``obs[state_slice]`` is the arena state, ``obs[goal_slice]`` the goal.
        self.state_slice = slice(0, n)
        self.goal_slice = slice(n, n + len(self.goal_names))
        #: Steps after which an episode is truncated (``episode_len``, default the arena's).
        self.max_steps = (
            self._arena.episode_len if episode_len is None
            else _args.integer(episode_len, "episode_len", *_args.bounds("episode_len"))
        )
        low, high = _observation_bounds(self.state_names, self._arena.half_size)
        self.state_space = spaces.Box(low, high, dtype=np.float32)
        self.goal_space = spaces.Box(low[self.goal_indices], high[self.goal_indices], dtype=np.float32)
        self.observation_space = spaces.Box(
            np.concatenate([low, self.goal_space.low]),
            np.concatenate([high, self.goal_space.high]),
            dtype=np.float32,
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.render_mode = render_mode
        self._goal = np.zeros(len(self.goal_indices), dtype=np.float32)
        self._streak = 0
        self._armed = False
        self._t = 0
        self._needs_reset = True

    # -- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        """Starts an episode; ``seed`` is ``None`` or a non-negative integer."""
        seed = _check_seed(seed)
        _check_options(options)
        super().reset(seed=seed)
        episode_seed = int(self.np_random.integers(0, 2**63 - 1))
        obs = self._arena.reset(episode_seed)
        self._goal = self._arena.goal(self.task_index)
        self._streak = 0
        self._armed = not self._distance(obs) <= self.delta
        self._t = 0
        self._needs_reset = False
        return self._observe(obs), self._info(obs)

    def step(self, action):
        if self._needs_reset:
            raise ResetNeeded(
                "step before reset: call reset() first" if self._t == 0 else
                f"the episode has ended (terminated or truncated after {self._t} steps): call reset() to start the next"
            )
        obs = self._arena.step(_check_action(action))
        self._t += 1
        distance = self._distance(obs)
        armed, streak = _success_step(distance <= self.delta, self._armed, self._streak)
        self._armed, self._streak = bool(armed), int(streak)
        terminated = self._streak >= self.hold_steps
        truncated = (not terminated) and self._t >= self.max_steps
        self._needs_reset = terminated or truncated
        return self._observe(obs), float(-distance), terminated, truncated, self._info(obs, distance)

    def render(self):
        if self.render_mode == "rgb_array":
            return self._arena.render(self.render_size, self.task_index)
        return None

    def close(self) -> None:
        pass

    # -- helpers ---------------------------------------------------------------------------
    @property
    def goal(self) -> np.ndarray:
        """The goal of the current episode (a copy)."""
        return self._goal.copy()

    def _distance(self, obs: np.ndarray) -> float:
        return float(_distance(obs[self.goal_indices], self._goal))

    def _observe(self, obs: np.ndarray):
        return np.concatenate([obs, self._goal])

    def _info(self, obs: np.ndarray, distance: Optional[float] = None) -> dict:
        if distance is None:
            distance = self._distance(obs)
        return {"is_success": bool(self._streak >= self.hold_steps), "distance": distance, "goal": self._goal.copy()}


class ToolUseGoalEnv(ToolUseEnv):
    """:class:`ToolUseEnv` with goal-env dict observations and a vectorised reward.

    ``observation`` is the arena state (named by :attr:`observation_names`, the
    :attr:`state_names`), ``achieved_goal`` the task's goal coordinates, ``desired_goal`` the
    episode's goal. :meth:`compute_reward` works on batches, so HER-style replay can relabel
    goals.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.observation_names = self.coordinate_names = self.state_names
        self.goal_slice = None
        self.observation_space = spaces.Dict(
            {"observation": self.state_space, "achieved_goal": self.goal_space, "desired_goal": self.goal_space}
        )

    def _observe(self, obs: np.ndarray):
        return {"observation": obs, "achieved_goal": obs[self.goal_indices].copy(), "desired_goal": self._goal.copy()}

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray:
        """``-‖achieved − desired‖`` over the last axis, for single goals or batches; a goal
        that is not finite (NaN, ±inf) or a masked array raises :class:`ActionError`."""
        _refuse_masked(achieved_goal, "achieved_goal")
        _refuse_masked(desired_goal, "desired_goal")
        try:
            a = np.asarray(achieved_goal, dtype=np.float32)
            d = np.asarray(desired_goal, dtype=np.float32)
        except Exception as e:
            raise ActionError(f"achieved and desired goals must be arrays of real numbers: {e}") from None
        if a.shape != d.shape or a.shape[-1:] != (len(self.goal_indices),):
            raise ActionError(f"achieved and desired goals must have equal shapes (..., {len(self.goal_indices)}), got {a.shape} and {d.shape}")
        for name, v in (("achieved_goal", a), ("desired_goal", d)):
            if not np.isfinite(v).all():
                raise ActionError(f"{name} must be finite, got {v.ravel()[~np.isfinite(v.ravel())][0]} in it")
        return -_distance(a, d)

    def compute_terminated(self, achieved_goal, desired_goal, info) -> np.ndarray:
        """Whether the goal is within δ (one step of Eq. S2), vectorised."""
        return -self.compute_reward(achieved_goal, desired_goal, info) <= self.delta

    def compute_truncated(self, achieved_goal, desired_goal, info) -> np.ndarray:
        """Never truncated by the goal itself; the time limit is tracked by the env."""
        return np.zeros(np.asarray(achieved_goal).shape[:-1], dtype=bool)


class ToolUseVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of :class:`ToolUseEnv` stepped in Rust in one call.

    Follows Gymnasium's vector conventions (as ``gymnasium.vector.SyncVectorEnv`` over
    :class:`ToolUseEnv`, which it matches step for step):

    * ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i``; ``seed`` may also be a list of
      ``num_envs`` seeds (ints or ``None``); ``None`` keeps each sub-env's random stream.
      ``options={"reset_mask": mask}`` resets only the sub-envs where the boolean ``mask``
      (shape ``(num_envs,)``) is true.
    * Autoreset is ``NEXT_STEP`` (Gymnasium's default): the step after an episode ended resets
      that env and returns its first observation with reward 0.
    * ``info`` holds, for every key (``is_success``, ``distance``, ``goal``), an array over the
      sub-envs and a boolean mask ``_key`` marking the sub-envs that have the key (all of them
      after a step, the reset ones after a reset).

    Observations are ``[s, g]`` per sub-env, as :class:`ToolUseEnv`'s.

    ``gymnasium.make_vec("cwyc/ToolUse-v0", n)`` (``vectorization_mode="vector_entry_point"``,
    the default for this id) returns this class; its keywords are passed on.

    Args:
        num_envs: the number of arenas, in ``cwyc.LIMITS["num_envs"]`` ([1, 4096]).
        task, preset, config, render_mode, render_size, episode_len: as :class:`ToolUseEnv`;
            with ``render_mode="rgb_array"``, :meth:`render` returns one frame per sub-env.
        max_episode_steps: a time limit on top of ``episode_len`` (sub-envs are truncated
            after the smaller of the two), as ``gymnasium.make``'s ``TimeLimit`` on each
            :class:`ToolUseEnv`; ``gymnasium.make_vec`` passes the registered one (1600).
    """

    metadata = {
        "autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP,
        "render_modes": ["rgb_array"],
        "render_fps": 20,
    }

    def __init__(
        self,
        num_envs: int,
        task: Union[str, int] = "heavy",
        preset: str = "tool-use",
        config: Optional[str] = None,
        render_mode: Optional[str] = None,
        render_size: int = 320,
        episode_len: Optional[int] = None,
        max_episode_steps: Optional[int] = None,
        **unknown: Any,
    ) -> None:
        _refuse_unknown(
            type(self).__name__,
            unknown,
            ("num_envs", "task", "preset", "config", "render_mode", "render_size", "episode_len", "max_episode_steps"),
        )
        lo, hi = _args.bounds("num_envs")
        self.num_envs = _args.integer(num_envs, "num_envs", lo, hi)
        probe = ToolUseEnv(task, preset, config, render_mode=render_mode, render_size=render_size, episode_len=episode_len)
        limit = _args.optional_integer(max_episode_steps, "max_episode_steps", 1)
        self._arenas = VecArena(self.num_envs, preset, config)
        self.render_mode, self.render_size = probe.render_mode, probe.render_size
        self.task_index = probe.task_index
        self.task = probe.task
        self.goal_indices = probe.goal_indices
        self.delta, self.hold_steps = probe.delta, probe.hold_steps
        #: Steps after which a sub-env's episode is truncated.
        self.max_steps = probe.max_steps if limit is None else min(probe.max_steps, limit)
        self.state_names, self.goal_names = probe.state_names, probe.goal_names
        self.observation_names = self.coordinate_names = probe.observation_names
        self.state_slice, self.goal_slice = probe.state_slice, probe.goal_slice
        self.single_observation_space = probe.observation_space
        self.single_action_space = probe.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[Optional[np.random.Generator]] = [None] * self.num_envs
        self._goals = np.zeros((self.num_envs, len(self.goal_indices)), dtype=np.float32)
        self._streak = np.zeros(self.num_envs, dtype=np.int64)
        self._armed = np.zeros(self.num_envs, dtype=bool)
        self._t = np.zeros(self.num_envs, dtype=np.int64)
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)

    def render(self) -> Optional[tuple[np.ndarray, ...]]:
        """One ``(render_size, render_size, 3)`` uint8 frame per sub-env (the task's goal drawn
        bold) with ``render_mode="rgb_array"``, as ``SyncVectorEnv.render``; else ``None``."""
        if self.render_mode == "rgb_array":
            return tuple(self._arenas.render_one(i, self.render_size, self.task_index) for i in range(self.num_envs))
        return None

    def _seeds(self, seed: Any) -> list[Optional[int]]:
        if seed is None or isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
            s = _check_seed(seed)
            return [None if s is None else s + i for i in range(self.num_envs)]
        if isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs:
                raise ConfigError(f"seed: a list of seeds must have num_envs = {self.num_envs} entries, got {len(seed)}")
            return [_check_seed(s, f"seed[{i}]") for i, s in enumerate(seed)]
        raise ConfigError(f"seed must be None, a non-negative integer or a list of {self.num_envs} of them, got {_args.describe(seed)}")

    def _reset_mask(self, options: Mapping) -> np.ndarray:
        if "reset_mask" not in options:
            return np.ones(self.num_envs, dtype=bool)
        mask = options["reset_mask"]
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
            raise ConfigError(f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), got {_args.describe(mask)}")
        if not mask.any():
            raise ConfigError("options['reset_mask'] must reset at least one env")
        return mask.copy()

    def _reset_env(self, i: int) -> None:
        rng = self._rngs[i]
        if rng is None:
            rng, _ = seeding.np_random()
            self._rngs[i] = rng
        self._arenas.reset_one(i, int(rng.integers(0, 2**63 - 1)))
        self._streak[i] = 0
        self._t[i] = 0

    def _observe(self, state: np.ndarray) -> np.ndarray:
        return np.concatenate([state, self._goals], axis=1)

    def _info(self, distance: np.ndarray, success: np.ndarray, mask: np.ndarray) -> dict:
        keep = mask.astype(bool)
        info = {
            "is_success": np.where(keep, success, False),
            "distance": np.where(keep, distance, 0.0).astype(np.float64),
            "goal": np.where(keep[:, None], self._goals, np.float32(0)).astype(np.float32),
        }
        for key in list(info):
            info[f"_{key}"] = keep.copy()
        return info

    def reset(self, *, seed: Optional[Union[int, Sequence[Optional[int]]]] = None, options: Optional[dict] = None):
        seeds = self._seeds(seed)
        mask = self._reset_mask(_check_options(options))
        # The vector env's own generator (``self.np_random``) follows an int seed, as in Gymnasium.
        super().reset(seed=seeds[0] if seed is not None and not isinstance(seed, (list, tuple)) else None)
        for i in np.flatnonzero(mask):
            if seeds[i] is not None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
            self._reset_env(int(i))
        self._goals = self._arenas.goals(self.task_index)
        self._needs_reset[mask] = False
        state = self._arenas.observations()
        distance = _distance(state[:, self.goal_indices], self._goals)
        self._armed = np.where(mask, ~(distance <= self.delta), self._armed)
        return self._observe(state), self._info(distance, np.zeros(self.num_envs, dtype=bool), mask)

    def step(self, actions):
        state = self._arenas.step(actions)
        self._t += 1
        distance = _distance(state[:, self.goal_indices], self._goals)
        self._armed, self._streak = _success_step(distance <= self.delta, self._armed, self._streak)
        terminated = self._streak >= self.hold_steps
        truncated = (~terminated) & (self._t >= self.max_steps)
        reward = (-distance).astype(np.float64)
        # Envs that ended at the previous step start their next episode now.
        restarted = self._needs_reset
        if restarted.any():
            for i in np.flatnonzero(restarted):
                self._reset_env(int(i))
            self._goals = self._arenas.goals(self.task_index)
            state = self._arenas.observations()
            distance = np.where(restarted, _distance(state[:, self.goal_indices], self._goals), distance)
            self._armed = np.where(restarted, ~(distance <= self.delta), self._armed)
            reward[restarted] = 0.0
            terminated[restarted] = False
            truncated[restarted] = False
        self._needs_reset = terminated | truncated
        info = self._info(distance, terminated, np.ones(self.num_envs, dtype=bool))
        return self._observe(state), reward, terminated, truncated, info

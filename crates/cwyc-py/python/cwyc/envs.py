"""Gymnasium environments on top of the Rust arena.

* :class:`ToolUseEnv`: one task of the arena as a ``gymnasium.Env`` (Box observation).
* :class:`ToolUseGoalEnv`: the same with dict observations (``observation``, ``achieved_goal``,
  ``desired_goal``) and a vectorised :meth:`~ToolUseGoalEnv.compute_reward`, for HER-style
  libraries.
* :class:`ToolUseVectorEnv`: many arenas stepped in Rust in one call (``gymnasium.vector``,
  next-step autoreset).

Reward is the paper's dense ``-‖s_m − g‖`` (Suppl. A.1) in the task's goal space, success is
``‖s_m − g‖ ≤ δ`` held for ``hold_steps`` (default 5) consecutive steps (Eq. S2 with the
original's hold); an episode terminates at success and is truncated after the arena's
``episode_len`` (T_T = 1600) steps. The goal is the one the arena draws at reset for that task;
it is never within δ at reset (goals lie at least 2 from every object and on a ring of radius
≥ 3.5 while the agent starts within √2 of the centre), so the training loop's rule that a goal
must first be out of reach before steps within δ count holds here by construction.
"""

from __future__ import annotations

from typing import Any, Optional, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from ._cwyc import ActionError, Arena, ConfigError, VecArena

#: Bound used for velocity coordinates in the observation space (m/s). The agent's top speed
#: under full thrust is about 6 m/s.
VELOCITY_BOUND = 50.0


def _observation_bounds(names: list[str], half_size: float) -> tuple[np.ndarray, np.ndarray]:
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


def _check_action(action: Any) -> np.ndarray:
    a = np.asarray(action)
    if a.shape != (2,):
        raise ActionError(f"action must have shape (2,), got {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise ActionError(f"action must be real numbers, got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.float32)


class ToolUseEnv(gym.Env):
    """One task of the CWYC arena as a Gymnasium environment.

    Args:
        task: the task, by name (``"locomotion"``, ``"tool"``, ``"heavy"``, ``"unreliable"``,
            ``"random"`` in ``tool-use``) or index.
        preset: the arena preset (``"tool-use"`` or ``"distractor"``).
        config: an arena description in TOML; replaces ``preset``.
        render_mode: ``None`` or ``"rgb_array"``.
        render_size: frame size in pixels.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: Union[str, int] = "heavy",
        preset: str = "tool-use",
        config: Optional[str] = None,
        render_mode: Optional[str] = None,
        render_size: int = 320,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._arena = Arena(preset, config)
        self.task_names: tuple[str, ...] = tuple(self._arena.task_names)
        if isinstance(task, str):
            if task not in self.task_names:
                raise ConfigError(f"unknown task {task!r} (known: {', '.join(self.task_names)})")
            self.task_index = self.task_names.index(task)
        else:
            if not 0 <= int(task) < len(self.task_names):
                raise ConfigError(f"task index {task} out of range (there are {len(self.task_names)} tasks)")
            self.task_index = int(task)
        self.task = self.task_names[self.task_index]
        spec = self._arena.tasks[self.task_index]
        self.goal_indices = np.asarray(spec["goal_indices"], dtype=np.intp)
        self.delta = float(spec["delta"])
        self.hold_steps = int(spec["hold_steps"])
        #: The name of every observation coordinate (as ``cwyc env info`` prints them).
        self.coordinate_names: tuple[str, ...] = tuple(self._arena.coordinate_names)
        self.max_steps = self._arena.episode_len
        low, high = _observation_bounds(list(self.coordinate_names), self._arena.half_size)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self._goal = np.zeros(2, dtype=np.float32)
        self._streak = 0
        self._t = 0

    # -- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        episode_seed = int(self.np_random.integers(0, 2**63 - 1))
        obs = self._arena.reset(episode_seed)
        self._goal = self._arena.goal(self.task_index)
        self._streak = 0
        self._t = 0
        return self._observe(obs), self._info(obs)

    def step(self, action):
        obs = self._arena.step(_check_action(action))
        self._t += 1
        distance = self._distance(obs)
        self._streak = self._streak + 1 if distance <= self.delta else 0
        terminated = self._streak >= self.hold_steps
        truncated = (not terminated) and self._t >= self.max_steps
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
        return float(np.linalg.norm(obs[self.goal_indices] - self._goal))

    def _observe(self, obs: np.ndarray):
        return obs

    def _info(self, obs: np.ndarray, distance: Optional[float] = None) -> dict:
        if distance is None:
            distance = self._distance(obs)
        return {"is_success": bool(self._streak >= self.hold_steps), "distance": distance, "goal": self._goal.copy()}


class ToolUseGoalEnv(ToolUseEnv):
    """:class:`ToolUseEnv` with goal-env dict observations and a vectorised reward.

    ``observation`` is the full observation, ``achieved_goal`` the task's goal coordinates,
    ``desired_goal`` the episode's goal. :meth:`compute_reward` works on batches, so HER-style
    replay can relabel goals.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        box = self.observation_space
        goal_box = spaces.Box(box.low[self.goal_indices], box.high[self.goal_indices], dtype=np.float32)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": goal_box, "desired_goal": goal_box})

    def _observe(self, obs: np.ndarray):
        return {"observation": obs, "achieved_goal": obs[self.goal_indices].copy(), "desired_goal": self._goal.copy()}

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray:
        """``-‖achieved − desired‖`` over the last axis, for single goals or batches."""
        a = np.asarray(achieved_goal, dtype=np.float32)
        d = np.asarray(desired_goal, dtype=np.float32)
        if a.shape != d.shape or a.shape[-1:] != (len(self.goal_indices),):
            raise ActionError(f"achieved and desired goals must have equal shapes (..., {len(self.goal_indices)}), got {a.shape} and {d.shape}")
        return -np.linalg.norm(a - d, axis=-1)

    def compute_terminated(self, achieved_goal, desired_goal, info) -> np.ndarray:
        """Whether the goal is within δ (one step of Eq. S2), vectorised."""
        return -self.compute_reward(achieved_goal, desired_goal, info) <= self.delta

    def compute_truncated(self, achieved_goal, desired_goal, info) -> np.ndarray:
        """Never truncated by the goal itself; the time limit is tracked by the env."""
        return np.zeros(np.asarray(achieved_goal).shape[:-1], dtype=bool)


class ToolUseVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of :class:`ToolUseEnv` stepped in Rust in one call.

    Autoreset is ``NEXT_STEP`` (Gymnasium's default): the step after an episode ended resets
    that env and returns its first observation with reward 0.
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int, task: Union[str, int] = "heavy", preset: str = "tool-use", config: Optional[str] = None) -> None:
        probe = ToolUseEnv(task, preset, config)
        self.num_envs = int(num_envs)
        self._arenas = VecArena(self.num_envs, preset, config)
        self.task_index = probe.task_index
        self.goal_indices = probe.goal_indices
        self.delta, self.hold_steps, self.max_steps = probe.delta, probe.hold_steps, probe.max_steps
        self.coordinate_names = probe.coordinate_names
        self.single_observation_space = probe.observation_space
        self.single_action_space = probe.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._goals = np.zeros((self.num_envs, 2), dtype=np.float32)
        self._streak = np.zeros(self.num_envs, dtype=np.int64)
        self._t = np.zeros(self.num_envs, dtype=np.int64)
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)

    def _reset_env(self, i: int) -> None:
        self._arenas.reset_one(i, int(self.np_random.integers(0, 2**63 - 1)))
        self._streak[i] = 0
        self._t[i] = 0

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        for i in range(self.num_envs):
            self._reset_env(i)
        self._goals = self._arenas.goals(self.task_index)
        self._needs_reset[:] = False
        return self._arenas.observations(), {}

    def step(self, actions):
        a = np.ascontiguousarray(np.asarray(actions), dtype=np.float32)
        obs = self._arenas.step(a)
        self._t += 1
        distance = np.linalg.norm(obs[:, self.goal_indices] - self._goals, axis=-1)
        self._streak = np.where(distance <= self.delta, self._streak + 1, 0)
        terminated = self._streak >= self.hold_steps
        truncated = (~terminated) & (self._t >= self.max_steps)
        reward = (-distance).astype(np.float64)
        # Envs that ended at the previous step start their next episode now.
        if self._needs_reset.any():
            for i in np.flatnonzero(self._needs_reset):
                self._reset_env(int(i))
            self._goals = self._arenas.goals(self.task_index)
            obs = self._arenas.observations()
            reward[self._needs_reset] = 0.0
            terminated[self._needs_reset] = False
            truncated[self._needs_reset] = False
        self._needs_reset = terminated | truncated
        info = {"is_success": terminated.copy(), "distance": distance}
        return obs, reward, terminated, truncated, info

"""Stable-Baselines3 on the Rust vector env: :class:`VecEnv`.

:class:`VecEnv` adapts :class:`cwyc.ToolUseVectorEnv` (``gymnasium.make_vec("cwyc/ToolUse-v0",
n)``: ``n`` arenas stepped in Rust in one call) to the API of Stable-Baselines3's
``stable_baselines3.common.vec_env.VecEnv``, so SB3's algorithms train on it directly, instead
of on a ``DummyVecEnv`` of single envs::

    import cwyc.sb3
    from stable_baselines3 import SAC, HerReplayBuffer

    venv = cwyc.sb3.VecEnv(4, task="locomotion", episode_len=100, goal_env=True)
    model = SAC("MultiInputPolicy", venv, replay_buffer_class=HerReplayBuffer)

It follows SB3's conventions, as ``DummyVecEnv`` over :class:`cwyc.ToolUseEnv` (or
:class:`cwyc.ToolUseGoalEnv` with ``goal_env=True``), which it matches step for step:

* ``seed(s)`` then ``reset()`` seeds sub-env ``i`` with ``s + i``; a ``reset()`` without a
  seed continues each sub-env's random stream.
* Auto-reset in the same step: a sub-env whose episode ended (``done``) is reset at once; the
  observation returned is its new episode's first, the last one of the ended episode is in
  ``infos[i]["terminal_observation"]``, and ``infos[i]["TimeLimit.truncated"]`` tells a time
  limit from a success.
* ``goal_env=True``: dict observations ``observation`` (the arena state), ``achieved_goal``,
  ``desired_goal``, and ``env_method("compute_reward", achieved, desired, infos)`` for
  ``HerReplayBuffer``.

Stable-Baselines3 (and torch) are an optional dependency: ``pip install "cwyc[sb3]"``. This
module imports without it; making a :class:`VecEnv` then raises
:class:`cwyc.callbacks.MissingExtraError` (an :class:`ImportError`) naming the extra.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping
from typing import Any, Optional, Union

import numpy as np
from gymnasium import spaces

from . import _args
from ._cwyc import ConfigError, ResetNeeded
from .callbacks import MissingExtraError
from .envs import ToolUseGoalEnv, ToolUseVectorEnv

__all__ = ["VecEnv", "SB3_MISSING"]

try:
    from stable_baselines3.common.vec_env import VecEnv as _Base
except ImportError as _e:  # the class below still exists; making one raises MissingExtraError
    _Base = object  # type: ignore[assignment,misc]
    #: Why Stable-Baselines3 could not be imported (``None`` when it was).
    SB3_MISSING: Optional[str] = str(_e)
else:
    SB3_MISSING = None

#: Attributes of a sub-env that :meth:`VecEnv.get_attr` returns: those of the vector env, the
#: same for every sub-env (``observation_space``/``action_space`` are a single sub-env's).
_SHARED_ATTRS = (
    "task", "task_index", "delta", "hold_steps", "goal_indices", "state_names", "goal_names",
    "observation_names", "coordinate_names", "state_slice", "goal_slice", "max_steps",
    "render_mode", "render_size", "observation_space", "action_space", "goal_space",
)


class _SubEnv:
    """What :meth:`VecEnv.get_attr` and :meth:`VecEnv.env_method` see of sub-env ``index``:
    the vector env's settings and the goal-env methods of :class:`cwyc.ToolUseGoalEnv`."""

    def __init__(self, owner: "VecEnv", index: int) -> None:
        self._owner = owner
        self._index = index
        self.goal_indices = owner.vector_env.goal_indices
        self.delta = owner.vector_env.delta

    # The single goal env's own code: the same rewards, bit for bit.
    compute_reward = ToolUseGoalEnv.compute_reward
    compute_terminated = ToolUseGoalEnv.compute_terminated
    compute_truncated = ToolUseGoalEnv.compute_truncated

    @property
    def goal(self) -> np.ndarray:
        """The goal of the sub-env's current episode (a copy)."""
        return self._owner.vector_env._goals[self._index].copy()

    def render(self) -> Optional[np.ndarray]:
        """The sub-env's frame with ``render_mode="rgb_array"``, else ``None``."""
        v = self._owner.vector_env
        if v.render_mode != "rgb_array":
            return None
        return v._arenas.render_one(self._index, v.render_size, v.task_index)

    def attr(self, name: str) -> Any:
        if name in ("goal", "render", "compute_reward", "compute_terminated", "compute_truncated"):
            return getattr(self, name)
        if name in _SHARED_ATTRS:
            if name == "observation_space":
                return self._owner.observation_space
            if name == "action_space":
                return self._owner.action_space
            if name == "goal_space":
                return self._owner._goal_space
            if self._owner.goal_env and name in ("observation_names", "coordinate_names"):
                return self._owner.vector_env.state_names
            if self._owner.goal_env and name == "goal_slice":
                return None
            return getattr(self._owner.vector_env, name)
        known = ", ".join(_SHARED_ATTRS + ("goal", "render", "compute_reward", "compute_terminated",
                                           "compute_truncated"))
        raise AttributeError(f"cwyc.sb3.VecEnv: a sub-env has no attribute {name!r} (known: {known})")


class VecEnv(_Base):  # type: ignore[misc,valid-type]
    """:class:`cwyc.ToolUseVectorEnv` as a Stable-Baselines3 ``VecEnv``.

    Args:
        env: a :class:`cwyc.ToolUseVectorEnv` (e.g. ``gymnasium.make_vec("cwyc/ToolUse-v0", n,
            task=...)``), or the number of arenas, in ``cwyc.LIMITS["num_envs"]``, with the
            vector env's keywords in ``kwargs``.
        goal_env: dict observations ``observation``, ``achieved_goal``, ``desired_goal`` (as
            :class:`cwyc.ToolUseGoalEnv`, for ``HerReplayBuffer`` and ``MultiInputPolicy``);
            default ``False``: the flat ``[s, g]`` observation of :class:`cwyc.ToolUseEnv`.
        **kwargs: with a number: :class:`cwyc.ToolUseVectorEnv`'s keywords (``task``,
            ``preset``, ``config``, ``render_mode``, ``render_size``, ``episode_len``,
            ``max_episode_steps``).

    Sub-envs are arenas inside one Rust vector env: :meth:`get_attr` returns the vector env's
    settings (``task``, ``delta``, ``max_steps``, ``render_mode``, ...; ``observation_space``
    and ``action_space`` of one sub-env) and each sub-env's ``goal``; :meth:`env_method` calls
    ``compute_reward``, ``compute_terminated``, ``compute_truncated`` and ``render``; an unknown
    name is an :class:`AttributeError` (SB3's contract). :meth:`set_attr` is refused: the
    sub-envs share their settings.

    Raises:
        MissingExtraError: Stable-Baselines3 is not installed (``pip install "cwyc[sb3]"``).
        ConfigError: a bad argument (the message names it).
    """

    def __init__(self, env: Union[ToolUseVectorEnv, int], *, goal_env: bool = False, **kwargs: Any) -> None:
        if SB3_MISSING is not None:
            raise MissingExtraError(
                "cwyc.sb3.VecEnv needs the package 'stable_baselines3', which is not installed: "
                f"pip install \"cwyc[sb3]\" ({SB3_MISSING})"
            )
        self.goal_env = _args.boolean(goal_env, "goal_env")
        if isinstance(env, ToolUseVectorEnv):
            if kwargs:
                raise ConfigError(
                    f"cwyc.sb3.VecEnv: keywords {', '.join(sorted(kwargs))} go with a number of "
                    "envs; a ToolUseVectorEnv has its settings already"
                )
            venv = env
        elif hasattr(env, "unwrapped") and isinstance(getattr(env, "unwrapped", None), ToolUseVectorEnv):
            raise ConfigError(
                "cwyc.sb3.VecEnv: env is a ToolUseVectorEnv inside Gymnasium vector wrappers, which "
                "the adapter would bypass: pass the ToolUseVectorEnv itself and use SB3's VecEnv "
                "wrappers (VecNormalize, VecMonitor) on top of the adapter"
            )
        elif isinstance(env, (int, np.integer)) and not isinstance(env, (bool, np.bool_)):
            venv = ToolUseVectorEnv(env, **kwargs)
        else:
            raise ConfigError(
                f"cwyc.sb3.VecEnv: env must be a cwyc.ToolUseVectorEnv or a number of envs, got "
                f"{_args.describe(env)}"
            )
        #: The wrapped :class:`cwyc.ToolUseVectorEnv`.
        self.vector_env: ToolUseVectorEnv = venv
        single = venv.single_observation_space
        self._goal_space = spaces.Box(single.low[venv.goal_slice], single.high[venv.goal_slice],
                                      dtype=np.float32)
        if self.goal_env:
            state_space = spaces.Box(single.low[venv.state_slice], single.high[venv.state_slice],
                                     dtype=np.float32)
            observation_space: spaces.Space = spaces.Dict(
                {"observation": state_space, "achieved_goal": self._goal_space,
                 "desired_goal": self._goal_space}
            )
        else:
            observation_space = single
        self._views = [_SubEnv(self, i) for i in range(venv.num_envs)]
        self._actions: Optional[np.ndarray] = None
        self._needs_reset = True
        super().__init__(venv.num_envs, observation_space, venv.single_action_space)

    # -- observations -------------------------------------------------------------------------
    def _convert(self, obs: np.ndarray) -> Union[np.ndarray, dict[str, np.ndarray]]:
        """The vector env's ``[s, g]`` rows as this adapter's observations."""
        if not self.goal_env:
            return obs.copy()
        v = self.vector_env
        return {
            "observation": obs[:, v.state_slice].copy(),
            "achieved_goal": obs[:, v.goal_indices].copy(),
            "desired_goal": obs[:, v.goal_slice].copy(),
        }

    def _row(self, obs: Union[np.ndarray, dict[str, np.ndarray]], i: int):
        if isinstance(obs, dict):
            return {k: x[i].copy() for k, x in obs.items()}
        return obs[i].copy()

    @staticmethod
    def _infos(info: Mapping[str, np.ndarray], n: int) -> list[dict[str, Any]]:
        """The vector env's batched info as one dict per sub-env, as :class:`cwyc.ToolUseEnv`
        gives it (``is_success``, ``distance``, ``goal``)."""
        return [
            {"is_success": bool(info["is_success"][i]), "distance": float(info["distance"][i]),
             "goal": np.array(info["goal"][i], dtype=np.float32)}
            for i in range(n)
        ]

    # -- SB3's VecEnv API ---------------------------------------------------------------------
    def reset(self):
        """Resets every sub-env (with the seeds of :meth:`seed`, used once); returns the
        observations. Reset options are refused: the arenas take none."""
        for i, options in enumerate(self._options):
            if options:
                raise ConfigError(f"cwyc.sb3.VecEnv: sub-env {i} was given reset options "
                                  f"{sorted(options)}; the arenas take none")
        obs, info = self.vector_env.reset(seed=list(self._seeds))
        self.reset_infos = self._infos(info, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        self._needs_reset = False
        self._actions = None
        return self._convert(obs)

    def step_async(self, actions: np.ndarray) -> None:
        """Stores the actions, ``(num_envs, 2)``, for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self):
        """Steps every sub-env with the actions of :meth:`step_async`; returns ``(obs,
        rewards, dones, infos)``, the ended sub-envs already reset (see the class)."""
        if self._needs_reset:
            raise ResetNeeded("cwyc.sb3.VecEnv: step before reset: call reset() first")
        if self._actions is None:
            raise ConfigError("cwyc.sb3.VecEnv: step_wait() without step_async(actions)")
        actions, self._actions = self._actions, None
        obs, reward, terminated, truncated, info = self.vector_env.step(actions)
        dones = np.logical_or(terminated, truncated)
        infos = self._infos(info, self.num_envs)
        converted = self._convert(obs)
        for i in range(self.num_envs):
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            if dones[i]:
                infos[i]["terminal_observation"] = self._row(converted, i)
        if dones.any():
            obs, reset_info = self.vector_env.reset(options={"reset_mask": dones.copy()})
            first = self._infos(reset_info, self.num_envs)
            for i in np.flatnonzero(dones):
                self.reset_infos[i] = first[i]
            converted = self._convert(obs)
        return converted, np.asarray(reward, dtype=np.float32), dones, infos

    def close(self) -> None:
        self.vector_env.close()

    def get_images(self) -> list[Optional[np.ndarray]]:
        """One frame per sub-env with ``render_mode="rgb_array"`` (``render()`` tiles them)."""
        if self.render_mode != "rgb_array":
            warnings.warn(f"The render mode is {self.render_mode}, but this method assumes it is "
                          "`rgb_array` to obtain images.", stacklevel=2)
            return [None] * self.num_envs
        return [view.render() for view in self._views]

    def _targets(self, indices: Any) -> list[_SubEnv]:
        if indices is None:
            return list(self._views)
        if isinstance(indices, (int, np.integer)) and not isinstance(indices, (bool, np.bool_)):
            indices = [indices]
        if not isinstance(indices, Iterable):
            raise ConfigError(f"indices must be None, an int or a list of ints, got {_args.describe(indices)}")
        return [self._views[_args.integer(i, "indices", 0, self.num_envs - 1)] for i in indices]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """``attr_name`` of each sub-env of ``indices`` (see the class); an unknown name is an
        :class:`AttributeError`."""
        return [view.attr(attr_name) for view in self._targets(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Refused: the sub-envs are arenas of one Rust vector env and share its settings."""
        raise ConfigError(
            f"cwyc.sb3.VecEnv.set_attr({attr_name!r}): the sub-envs are arenas of one Rust vector "
            "env and share its settings; make a new VecEnv with the setting instead"
        )

    def env_method(self, method_name: str, *method_args, indices: Any = None, **method_kwargs) -> list[Any]:
        """Calls ``method_name`` (``compute_reward``, ``compute_terminated``,
        ``compute_truncated``, ``render``) of each sub-env of ``indices``."""
        targets = self._targets(indices)
        if method_name == "goal" or method_name not in ("render", "compute_reward", "compute_terminated",
                                                        "compute_truncated"):
            raise AttributeError(
                f"cwyc.sb3.VecEnv: a sub-env has no method {method_name!r} (known: compute_reward, "
                "compute_terminated, compute_truncated, render)"
            )
        return [view.attr(method_name)(*method_args, **method_kwargs) for view in targets]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        """``False`` for every sub-env: they are arenas inside the Rust vector env, wrapped in
        no Gymnasium wrapper."""
        return [False] * len(self._targets(indices))

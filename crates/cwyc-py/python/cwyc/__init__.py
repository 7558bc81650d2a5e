"""cwyc: the CWYC agent ("Control What You Can") with a Rust core.

This wheel exposes the tool-use arena of the paper (Sec. 3.1) as :class:`Arena`, a
reward-free physics world with named observation coordinates; Gymnasium environments on top of
it (:class:`ToolUseEnv`, registered as ``cwyc/ToolUse-v0``, :class:`ToolUseGoalEnv` and
:class:`ToolUseVectorEnv`); and the exception hierarchy rooted at :class:`CwycError`.
"""

import gymnasium as _gym

from ._cwyc import (
    ActionError,
    Arena,
    ConfigError,
    CwycError,
    SpawnError,
    VecArena,
    __version__,
    arena_presets,
)
from .envs import ToolUseEnv, ToolUseGoalEnv, ToolUseVectorEnv

if "cwyc/ToolUse-v0" not in _gym.registry:
    _gym.register(id="cwyc/ToolUse-v0", entry_point="cwyc.envs:ToolUseEnv")
    _gym.register(id="cwyc/ToolUseGoal-v0", entry_point="cwyc.envs:ToolUseGoalEnv")

__all__ = [
    "Arena",
    "VecArena",
    "ToolUseEnv",
    "ToolUseGoalEnv",
    "ToolUseVectorEnv",
    "arena_presets",
    "CwycError",
    "ConfigError",
    "ActionError",
    "SpawnError",
    "__version__",
]

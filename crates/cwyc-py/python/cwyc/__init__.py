"""cwyc: the CWYC agent ("Control What You Can") with a Rust core.

This wheel exposes the tool-use arena of the paper (Sec. 3.1) as :class:`Arena`, a
reward-free physics world with named observation coordinates; Gymnasium environments on top of
it (:class:`ToolUseEnv`, registered as ``cwyc/ToolUse-v0``, :class:`ToolUseGoalEnv` and
:class:`ToolUseVectorEnv`); training of the agent (:func:`train`, in Rust with the GIL
released); run logs as pandas DataFrames (:func:`read_log`); the paper's figures
(``python -m cwyc.figures RUN_DIR --out DIR``, :mod:`cwyc.figures`); a trained agent that acts
(:func:`load`, :class:`TrainedAgent`); and the exception
hierarchy rooted at :class:`CwycError`.
"""

import os as _os

# The agent's networks are small: candle's intra-op thread pool only adds overhead and
# contention with the rollout threads, so it is off unless the user asked for it. This must
# happen before the native module (and with it rayon) is loaded.
_os.environ.setdefault("RAYON_NUM_THREADS", "1")
_os.environ.setdefault("CANDLE_NUM_THREADS", "1")

import gymnasium as _gym  # noqa: E402

from ._cwyc import (  # noqa: E402
    ActionError,
    Arena,
    CheckpointError,
    ConfigError,
    LIMITS,
    CwycError,
    LogError,
    ResetNeeded,
    RunDirError,
    SpawnError,
    TrainingError,
    VecArena,
    __version__,
    arena_presets,
)
from .envs import ToolUseEnv, ToolUseGoalEnv, ToolUseVectorEnv  # noqa: E402
from .log import RunLog, read_log  # noqa: E402
from . import callbacks  # noqa: E402  (cwyc.callbacks.tensorboard / .wandb; extras imported lazily)
from .acting import TaskPolicy, TrainedAgent, load  # noqa: E402
from .diagnostics import SurpriseScore, surprise_score  # noqa: E402
from .training import (  # noqa: E402
    evaluate,
    goal_value_map,
    presets,
    reachability,
    read_summary,
    resolve_config,
    train,
)

#: ``max_episode_steps`` of the registered envs: the arena presets' episode length T_T.
EPISODE_LEN = Arena().episode_len

if "cwyc/ToolUse-v0" not in _gym.registry:
    # max_episode_steps: TimeLimit-based tools (SB3's HER, ``spec.max_episode_steps``) see the
    # episode length; vector_entry_point: ``gymnasium.make_vec`` gives the Rust vector env.
    _gym.register(
        id="cwyc/ToolUse-v0",
        entry_point="cwyc.envs:ToolUseEnv",
        vector_entry_point="cwyc.envs:ToolUseVectorEnv",
        max_episode_steps=EPISODE_LEN,
    )
    _gym.register(id="cwyc/ToolUseGoal-v0", entry_point="cwyc.envs:ToolUseGoalEnv", max_episode_steps=EPISODE_LEN)

__all__ = [
    "Arena",
    "VecArena",
    "ToolUseEnv",
    "ToolUseGoalEnv",
    "ToolUseVectorEnv",
    "arena_presets",
    "EPISODE_LEN",
    "train",
    "resolve_config",
    "presets",
    "read_summary",
    "read_log",
    "RunLog",
    "evaluate",
    "load",
    "TrainedAgent",
    "TaskPolicy",
    "reachability",
    "goal_value_map",
    "surprise_score",
    "SurpriseScore",
    "LIMITS",
    "CwycError",
    "ConfigError",
    "ActionError",
    "SpawnError",
    "ResetNeeded",
    "CheckpointError",
    "RunDirError",
    "TrainingError",
    "LogError",
    "__version__",
]

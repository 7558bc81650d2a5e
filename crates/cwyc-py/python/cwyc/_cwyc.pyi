"""Type stubs of the native module ``cwyc._cwyc``."""

from typing import Any, Callable, Sequence, Union

import numpy as np
import numpy.typing as npt

__version__: str

#: The inclusive range ``(lo, hi)`` of every bounded size and count, by name:
#: ``render_size, num_envs, threads, episodes, reachability_grid, starts, value_grid, seed,
#: rollouts, episode_len, hidden_width, hidden_layers, batch_size``.
LIMITS: dict[str, tuple[int, int]]

class CwycError(Exception):
    """Base class of every error raised by cwyc."""

class ConfigError(CwycError):
    """An invalid configuration: unknown key, value out of range, unknown preset."""

class ActionError(CwycError):
    """An invalid action: wrong length or a non-finite component."""

class SpawnError(CwycError):
    """No start arrangement or goal could be sampled."""

class Arena:
    """The tool-use arena (paper Sec. 3.1): a reward-free physics world."""

    def __init__(self, preset: str | None = "tool-use", config: str | None = None) -> None: ...
    def reset(self, seed: int) -> npt.NDArray[np.float32]: ...
    def step(self, action: npt.ArrayLike) -> npt.NDArray[np.float32]: ...
    def observation(self) -> npt.NDArray[np.float32]: ...
    def goal(self, task: Union[int, str]) -> npt.NDArray[np.float32]: ...
    def render(self, size: int = 320, highlight: int | None = None) -> npt.NDArray[np.uint8]: ...
    def config_toml(self) -> str: ...
    @property
    def coordinate_names(self) -> list[str]: ...
    @property
    def task_names(self) -> list[str]: ...
    @property
    def tasks(self) -> list[dict[str, Any]]: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def episode_len(self) -> int: ...
    @property
    def half_size(self) -> float: ...
    @property
    def steps(self) -> int: ...

class VecArena:
    """Many arenas stepped in one call, with the GIL released."""

    def __init__(self, n: int, preset: str | None = "tool-use", config: str | None = None) -> None: ...
    def __len__(self) -> int: ...
    def reset_one(self, i: int, seed: int) -> npt.NDArray[np.float32]: ...
    def step(self, actions: npt.ArrayLike) -> npt.NDArray[np.float32]: ...
    def observations(self) -> npt.NDArray[np.float32]: ...
    def goals(self, task: Union[int, str]) -> npt.NDArray[np.float32]: ...
    def render_one(self, i: int, size: int = 320, highlight: int | None = None) -> npt.NDArray[np.uint8]: ...

def arena_presets() -> list[tuple[str, str]]: ...

class CheckpointError(CwycError):
    """A checkpoint is missing, truncated, corrupt, of another version, or of another run."""

class RunDirError(CwycError):
    """A run directory holds another run, has no checkpoint to resume, or lacks a file."""

class TrainingError(CwycError):
    """A learning component failed during training (non-finite loss, bad state)."""

class LogError(CwycError):
    """A run log (log.mcap) could not be read or written."""

class ResetNeeded(CwycError):
    """A step before the first reset, or after the episode ended (terminated or truncated)."""

def train_world(
    make_adapter: Callable[[], object],
    description: str,
    preset: str | None = None,
    sets: Sequence[str] = ...,
    run_dir: str | None = None,
    resume: str = "never",
    threads: int = 1,
    progress: bool = False,
    max_cycles: int | None = None,
    callback: Callable[[str], object] | None = None,
    report_every: int = 1,
) -> tuple[str, str]: ...
def run_world(run_dir: str) -> tuple[str, str]: ...
def evaluate_world(
    run_dir: str,
    make_adapter: Callable[[], object],
    episodes: int = 20,
    stochastic: bool = False,
    threads: int = 1,
    checkpoint: str | None = None,
    seed: int | None = None,
) -> str: ...
def train(
    preset: str | None = None,
    env: str | None = None,
    config: tuple[str, str] | None = None,
    sets: Sequence[str] = ...,
    run_dir: str | None = None,
    resume: str = "never",
    threads: int | None = None,
    progress: bool = False,
    max_cycles: int | None = None,
    callback: Callable[[str], object] | None = None,
    report_every: int = 1,
) -> tuple[str, str]:
    """Trains with the GIL released; returns ``(run_dir, summary JSON)``. ``callback`` gets
    each reported cycle's status as JSON."""

def resolve_config(
    preset: str | None = None,
    env: str | None = None,
    config: tuple[str, str] | None = None,
    sets: Sequence[str] = ...,
) -> str:
    """The resolved experiment config as TOML."""

def presets() -> list[tuple[str, str]]: ...
def read_log_messages(
    path: str, topics: Sequence[str] | None = None
) -> tuple[list[tuple[int, str, int, str]], bool]:
    """``([(index, topic, log_time_ns, json), ...], complete)`` of an MCAP run log."""

def _write_raw_log(
    path: str, messages: Sequence[tuple[str, int, bytes]], finish: bool = True
) -> None:
    """Writes raw payloads as an MCAP run log (for tests of damaged logs)."""

def episode_seeds(seed: int, rollouts: Sequence[tuple[int, int]]) -> list[int]:
    """The reset seed of each logged training rollout ``(cycle, worker)`` (cycles 1-based)."""

def evaluate(
    run_dir: str,
    episodes: int = 20,
    stochastic: bool = False,
    threads: int | None = None,
    policy: str = "learned",
    checkpoint: str | None = None,
    seed: int | None = None,
) -> str:
    """Per-task success and chain hand-overs from the run's newest checkpoint or
    ``checkpoint`` (JSON), from start states of the run's seed or ``seed``."""

def reachability_map(
    run_dir: str, task: str = "heavy", grid: int = 10, starts: int = 20, threads: int | None = None
) -> str:
    """The reachability map (JSON) from the run's newest checkpoint."""

def goal_value_map(
    run_dir: str, current: str, next: str, grid: int = 41, start: int = 0
) -> str:
    """``G_{current→next}`` over the arena (JSON) from the run's newest checkpoint."""

class Actor:
    """A run's trained agent, loaded from a checkpoint, acting one step at a time (the native
    side of :class:`cwyc.TrainedAgent`)."""

    @property
    def world(self) -> str: ...
    @property
    def env_config(self) -> str | None: ...
    @property
    def tasks(self) -> list[str]: ...
    @property
    def task_specs(self) -> list[dict[str, Any]]: ...
    @property
    def coordinate_names(self) -> list[str]: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def episode_len(self) -> int: ...
    @property
    def checkpoint(self) -> str: ...
    @property
    def env_steps(self) -> int: ...
    @property
    def seed(self) -> int: ...
    def eval_seed(self, task: int, episode: int) -> int: ...
    def reset(
        self, task: int, goal: Sequence[float], seed: int | None = None, eval_episode: int | None = None
    ) -> None: ...
    def end_episode(self) -> None: ...
    def act(self, obs: Sequence[float], deterministic: bool) -> npt.NDArray[np.float32]: ...
    def episode(self) -> dict[str, Any] | None: ...
    def predict(
        self,
        task: int,
        obs: Sequence[Sequence[float]],
        goal: Sequence[Sequence[float]],
        deterministic: bool,
        seed: int | None = None,
    ) -> list[list[float]]: ...

def load_actor(run_dir: str, checkpoint: str | None = None, seed: int | None = None) -> Actor:
    """The trained agent of the run in ``run_dir`` (its newest usable checkpoint, or the
    checkpoint directory ``checkpoint``)."""

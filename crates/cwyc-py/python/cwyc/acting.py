"""Acting with a trained agent: :func:`load` a run's checkpoint, then step an environment with
the whole hierarchy's actions (:meth:`TrainedAgent.act`) or ask one task's policy
(:meth:`TrainedAgent.policy`), as Stable-Baselines3's ``SAC.load(...).predict(obs)`` and RL
Zoo's ``enjoy.py`` do.

The agent runs an episode exactly as :func:`cwyc.evaluate` (``cwyc eval``) runs one: the planner
B draws the chain for the final task at the episode's first ``act``, G proposes each subtask's
goal (again every ``agent.resample_goal_every`` steps of the run's config, and from the
hand-over state when a subtask is solved), and the active task's policy acts (its mode unless
``deterministic=False``).
An agent reset with an evaluation episode's stream (``reset(task, eval_episode=e)``) on an
arena reset with that episode's seed (:meth:`TrainedAgent.eval_seed`) reproduces that episode
of :func:`cwyc.evaluate` bit for bit. The Rust side is ``cwyc_core::experiment::acting``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any, Optional, Union

import numpy as np

from . import _args, _cwyc
from ._cwyc import Arena, ConfigError, ResetNeeded, RunDirError
from .training import _SEED_MAX, _checkpoint_dir, _make_world, _stored_world

__all__ = ["load", "TrainedAgent", "TaskPolicy"]

PathLike = Union[str, "os.PathLike[str]"]


def load(
    run_dir: PathLike,
    checkpoint: Union[int, PathLike, None] = None,
    *,
    env: Any = None,
    seed: Optional[int] = None,
) -> "TrainedAgent":
    """The trained agent of the run in ``run_dir``, ready to act.

    Args:
        run_dir: a run directory of :func:`cwyc.train` or ``cwyc train``.
        checkpoint: ``None`` for the newest usable checkpoint (as :func:`cwyc.evaluate` and
            resume choose it; a newer one that cannot be used is skipped with a
            ``RuntimeWarning``), or a cycle number (``40``), a name in ``run_dir/checkpoints``
            (``"cycle-00000040"``) or a checkpoint directory's path.
        env: for a run on your own environment only: that environment (an instance, a factory
            or its ``"module:callable"`` name, or a Gymnasium id, as given to
            :func:`cwyc.train`); its action space maps the agent's actions from ``[-1, 1]``
            onto the environment's box, as in training. Without it the factory the run's
            ``config.toml`` names is used; a run trained on an instance or on a factory that
            cannot be imported needs ``env=``.
        seed: the seed of the evaluation episodes (:meth:`TrainedAgent.eval_seed`) and of the
            default episode streams, instead of the run's (as ``cwyc.evaluate(seed=...)``).

    Raises:
        RunDirError: no run directory, config or checkpoint there (or no such ``checkpoint``),
            or ``env`` is not the run's environment (other observation or action widths).
        CheckpointError: a damaged checkpoint, or one of another run.
        ConfigError: a bad argument; ``env`` for an arena run, or missing where it is needed.
    """
    run_dir = _args.path(run_dir, "run_dir")
    seed = _args.optional_integer(seed, "seed", 0, _SEED_MAX)
    directory = None
    if checkpoint is not None:
        if os.path.isdir(run_dir):
            directory = _checkpoint_dir(run_dir, checkpoint)
        else:
            raise RunDirError(f"run directory {run_dir}: does not exist")
    actor = _cwyc.load_actor(run_dir, directory, seed)
    box = None
    if actor.world == "python":
        box = _action_box(run_dir, env, actor)
    elif env is not None:
        raise ConfigError(
            "env: only for a run on your own environment; an arena run acts in its own arena "
            "(TrainedAgent.arena())"
        )
    return TrainedAgent(actor, box)


def _action_box(run_dir: str, env: Any, actor: Any) -> tuple[np.ndarray, np.ndarray, Any, Any]:
    """``(low, high, shape, dtype)`` of the action space of a Python world's environment."""
    stored = _stored_world(run_dir) or {}
    if env is None and stored.get("factory") is None:
        raise ConfigError(
            "env: the run was trained on an environment given as an instance or as a factory "
            "that cannot be imported; give env= (the same environment) so that the agent's "
            "actions in [-1, 1] are mapped onto its action space"
        )
    _, make_adapter = _make_world(
        env, stored, goal_spaces=None, delta=None, hold_steps=1, coordinate_names=None, episode_len=None
    )
    adapter = make_adapter()
    n, k = len(actor.coordinate_names), actor.action_dim
    if adapter.obs_low.shape[0] != n or adapter.act_low.shape[0] != k:
        raise RunDirError(
            f"env: not the run's environment: it observes {adapter.obs_low.shape[0]} coordinates "
            f"and takes {adapter.act_low.shape[0]} action components, the run's {n} and {k}"
        )
    return adapter.act_low, adapter.act_high, adapter.act_shape, adapter.act_dtype


def _real_array(value: Any, name: str) -> np.ndarray:
    """``value`` as a float32 array of real numbers (ints or floats; no bools, complex
    numbers, strings or masked arrays)."""
    if isinstance(value, np.ma.MaskedArray):
        raise ConfigError(f"{name}: a masked array (its mask would be ignored); pass a plain array")
    try:
        arr = np.asarray(value)
    except Exception as e:  # ragged lists and the like
        raise ConfigError(f"{name} must be an array of real numbers: {e}") from None
    if arr.dtype.kind not in "iuf":
        raise ConfigError(f"{name} must be an array of real numbers, got {_args.describe(value)}")
    return arr.astype(np.float32)


def _finite(arr: np.ndarray, name: str) -> np.ndarray:
    """``arr`` if every value is finite, else a :class:`ConfigError` naming the first other."""
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        i = int(bad[0])
        v = arr.reshape(-1)[i]
        text = "NaN" if np.isnan(v) else ("inf" if v > 0 else "-inf")
        raise ConfigError(f"{name}[{i}] is {text}, not a finite number")
    return arr


def _shape(arr: np.ndarray) -> str:
    return "(" + ", ".join(str(d) for d in arr.shape) + ("," if arr.ndim == 1 else "") + ")"


class TrainedAgent:
    """A run's trained agent (:func:`cwyc.load`): the whole hierarchy acting one step at a time.

    An episode starts with :meth:`reset` or with an :meth:`act` naming a new ``task=``; it
    ends at the next one. Every ``act`` after the first reads its observation as the outcome of
    the previous action. Call ``reset`` whenever your environment resets (an ``act`` whose goal
    differs from the running episode's is refused, which catches most forgotten resets).

    Introspection: :attr:`task` (the final task), :attr:`chain`, :attr:`subtask` (whose policy
    acts), :attr:`goal` (its goal), :attr:`steps`, :attr:`solved_at`, :attr:`solved`,
    :attr:`done`, :attr:`truncated`.
    """

    def __init__(self, actor: Any, action_box: Optional[tuple]) -> None:
        self._actor = actor
        self._box = action_box
        self._specs = actor.task_specs
        self._tasks = tuple(actor.tasks)
        self._names = tuple(actor.coordinate_names)
        # (task index, goal or None, seed, eval_episode) of an episode whose first act is due.
        self._pending: Optional[tuple[int, Optional[np.ndarray], Optional[int], Optional[int]]] = None

    # -- what was loaded -------------------------------------------------------------------

    @property
    def tasks(self) -> tuple[str, ...]:
        """The task names, in index order."""
        return self._tasks

    @property
    def task_specs(self) -> list[dict[str, Any]]:
        """Per task: ``name, goal_coordinates, goal_indices, delta, hold_steps``."""
        return [dict(s) for s in self._specs]

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        """The name of every coordinate of the state the agent observes."""
        return self._names

    @property
    def obs_dim(self) -> int:
        """The width of the state the agent observes."""
        return len(self._names)

    @property
    def action_dim(self) -> int:
        """The width of an action."""
        return int(self._actor.action_dim)

    @property
    def episode_len(self) -> int:
        """The run's episode length T_T (where :func:`cwyc.evaluate` cuts an episode off)."""
        return int(self._actor.episode_len)

    @property
    def checkpoint(self) -> str:
        """The checkpoint directory loaded."""
        return self._actor.checkpoint

    @property
    def env_steps(self) -> int:
        """The env steps the agent was trained for."""
        return int(self._actor.env_steps)

    @property
    def seed(self) -> int:
        """The seed of the evaluation episodes and default episode streams."""
        return int(self._actor.seed)

    @property
    def world(self) -> str:
        """``"arena"`` or ``"python"`` (a run on your own environment)."""
        return self._actor.world

    @property
    def env_config(self) -> Optional[str]:
        """The run's arena as TOML (``cwyc.Arena(config=...)``, ``ToolUseEnv(config=...)``);
        ``None`` for your own environment."""
        return self._actor.env_config

    def arena(self) -> Arena:
        """A :class:`cwyc.Arena` of the run's own arena config (arena runs only)."""
        if self.env_config is None:
            raise ConfigError("arena: the run was trained on your own environment, not the arena")
        return Arena(config=self.env_config)

    def task_index(self, task: Union[str, int]) -> int:
        """The index of ``task`` (a name or an index)."""
        if isinstance(task, str):
            if task not in self._tasks:
                raise ConfigError(f"task: unknown task {task!r} (known: {', '.join(self._tasks)})")
            return self._tasks.index(task)
        return _args.integer(task, "task (a task name or index)", 0, len(self._tasks) - 1)

    def eval_seed(self, task: Union[str, int], episode: int = 0) -> int:
        """The arena seed of :func:`cwyc.evaluate`'s episode ``episode`` of ``task`` (under
        :attr:`seed`): ``arena.reset(agent.eval_seed(t, e))`` with ``agent.reset(t,
        eval_episode=e)`` replays it."""
        i = self.task_index(task)
        e = _args.integer(episode, "episode", 0, _SEED_MAX)
        return int(self._actor.eval_seed(i, e))

    # -- episodes -------------------------------------------------------------------------

    def reset(
        self,
        task: Union[str, int, None] = None,
        *,
        goal: Any = None,
        seed: Optional[int] = None,
        eval_episode: Optional[int] = None,
    ) -> None:
        """Ends the running episode; with ``task``, the next :meth:`act` starts one with that
        final task (B draws its chain then, and G proposes the first subgoal from that act's
        observation).

        Args:
            task: the final task (a name or an index); ``None`` only ends the episode.
            goal: the environment's goal for ``task`` (``arena.goal(task)``); may instead come
                with the first ``act``.
            seed: the episode's random stream (B's ε-greedy draw, G's exploration noise,
                sampled actions) derived from it; default: the agent's next stream (derived from
                :attr:`seed` and a count of episodes), so a program that starts its episodes in
                the same way gets the same ones.
            eval_episode: the stream of :func:`cwyc.evaluate`'s episode of that number instead
                (reset the arena with :meth:`eval_seed` to replay it).
        """
        # Every argument is checked before the running episode ends: a refused reset changes nothing.
        if task is None:
            if goal is not None or seed is not None or eval_episode is not None:
                raise ConfigError("task: required with goal=, seed= or eval_episode= (the episode's final task)")
            self._actor.end_episode()
            self._pending = None
            return
        i = self.task_index(task)
        g = None if goal is None else self._goal_vector(goal, i, "goal")
        seed = _args.optional_integer(seed, "seed", 0, _SEED_MAX)
        eval_episode = _args.optional_integer(eval_episode, "eval_episode", 0, _SEED_MAX)
        if seed is not None and eval_episode is not None:
            raise ConfigError("seed and eval_episode: give one (eval_episode's stream is the evaluation's)")
        self._actor.end_episode()
        self._pending = (i, g, seed, eval_episode)

    def act(
        self,
        obs: Any,
        task: Union[str, int, None] = None,
        goal: Any = None,
        deterministic: bool = True,
    ) -> np.ndarray:
        """The agent's action for ``obs``.

        Args:
            obs: the environment's state (``obs_dim`` floats, as :class:`cwyc.Arena` returns
                it), or the ``[s, g]`` observation of :class:`cwyc.ToolUseEnv` (the goal taken
                from it), or the dict observation of :class:`cwyc.ToolUseGoalEnv`
                (``observation`` and ``desired_goal``).
            task: the final task (a name or an index); one other than the running episode's
                starts a new episode; needed when no episode is running or due.
            goal: the environment's goal for the final task, needed at an episode's first act
                unless the observation holds it; later ones must repeat it or leave it out.
            deterministic: the policies' modes (as :func:`cwyc.evaluate`), else samples.

        Returns:
            The action, float32 of shape ``(action_dim,)`` in ``[-1, 1]`` for the arena; on your
            own environment mapped onto its action space (its shape and dtype), as in training.

        Raises:
            ResetNeeded: no episode is running or due and no ``task`` is given.
            ConfigError: an observation or goal of the wrong shape, not finite, or a goal other
                than the running episode's; an unknown task.
        """
        deterministic = _args.boolean(deterministic, "deterministic")
        # Everything is checked before an episode ends or starts: a refused act changes nothing.
        running = self._actor.episode()
        pending = self._pending
        current = pending[0] if pending is not None else (running["task"] if running else None)
        if task is not None:
            i = self.task_index(task)
            if i != current:
                pending, running = (i, None, None, None), None
        elif current is None:
            raise ResetNeeded(
                "act before an episode: pass task= (the final task) or call reset(task) first"
            )
        else:
            i = current
        state, seen = self._split(obs, i)
        given = None if goal is None else self._goal_vector(goal, i, "goal")
        if given is not None and seen is not None and not np.array_equal(given, seen):
            raise ConfigError(f"goal: {given.tolist()} differs from the observation's goal {seen.tolist()}")
        g = given if given is not None else seen
        if pending is not None:
            _, due, seed, eval_episode = pending
            if due is not None and g is not None and not np.array_equal(due, g):
                raise ConfigError(f"goal: {g.tolist()} differs from reset's goal {due.tolist()}")
            g = due if due is not None else g
            if g is None:
                name = self._tasks[i]
                raise ConfigError(
                    f"goal: the episode of task {name!r} needs its goal at its first act: pass goal= "
                    f"(the environment's goal for it, e.g. arena.goal({name!r})), or the [s, g] "
                    "observation of cwyc.ToolUseEnv"
                )
            self._actor.end_episode()
            self._pending = None
            self._actor.reset(i, g.tolist(), seed, eval_episode)
        elif g is not None:
            final = np.asarray(running["final_goal"], dtype=np.float32)
            if not np.array_equal(g, final):
                raise ConfigError(
                    f"goal: {g.tolist()} differs from this episode's goal {final.tolist()}: after your "
                    "environment resets, call agent.reset() (or act with task=) to start a new episode"
                )
        action = self._actor.act(state.tolist(), deterministic)
        return self._to_env(action)

    # -- the running episode --------------------------------------------------------------

    def _episode(self) -> Optional[dict[str, Any]]:
        return self._actor.episode()

    @property
    def task(self) -> Optional[str]:
        """The running (or due) episode's final task; ``None`` without one."""
        if self._pending is not None:
            return self._tasks[self._pending[0]]
        e = self._episode()
        return None if e is None else self._tasks[e["task"]]

    @property
    def chain(self) -> Optional[tuple[str, ...]]:
        """The chain B drew for the running episode (the final task last); ``None`` before the
        episode's first act."""
        e = None if self._pending is not None else self._episode()
        return None if e is None else tuple(self._tasks[c] for c in e["chain"])

    @property
    def subtask(self) -> Optional[str]:
        """The task whose policy acts now (the final task once solved); ``None`` before the
        episode's first act."""
        e = None if self._pending is not None else self._episode()
        return None if e is None else self._tasks[e["subtask"]]

    @property
    def goal(self) -> Optional[np.ndarray]:
        """The goal the active task's policy acts towards (G's subgoal for a subtask, the
        environment's goal for the final task); ``None`` before the episode's first act."""
        e = None if self._pending is not None else self._episode()
        return None if e is None or e["goal"] is None else np.array(e["goal"], dtype=np.float32)

    @property
    def steps(self) -> int:
        """Steps of the running episode: the observations after its first that :meth:`act` read."""
        e = None if self._pending is not None else self._episode()
        return 0 if e is None else int(e["steps"])

    @property
    def solved_at(self) -> tuple[Optional[int], ...]:
        """Per position of :attr:`chain`, the step (0-based, the action's index) after which its
        task was solved and handed over, else ``None`` (as the log's ``rollouts`` topic)."""
        e = None if self._pending is not None else self._episode()
        return () if e is None else tuple(e["solved_at"])

    @property
    def solved(self) -> bool:
        """Whether the running episode's final task has been solved."""
        e = None if self._pending is not None else self._episode()
        return bool(e is not None and e["solved"])

    @property
    def done(self) -> bool:
        """Whether the running episode is over where :func:`cwyc.evaluate`'s would be: its final
        task solved, or ``episode_len`` steps taken. The agent keeps acting after that (with the
        final task's policy towards its goal once it is solved)."""
        e = None if self._pending is not None else self._episode()
        return bool(e is not None and e["done"])

    @property
    def truncated(self) -> bool:
        """Whether ``episode_len`` steps passed without solving the final task."""
        e = None if self._pending is not None else self._episode()
        return bool(e is not None and e["truncated"])

    # -- one learner ----------------------------------------------------------------------

    def policy(self, task: Union[str, int]) -> "TaskPolicy":
        """Task ``task``'s policy alone: ``agent.policy("tool").predict(obs, goal)``."""
        return TaskPolicy(self, self.task_index(task))

    # -- helpers --------------------------------------------------------------------------

    def _goal_vector(self, goal: Any, task: int, name: str) -> np.ndarray:
        g = _real_array(goal, name)
        dim = len(self._specs[task]["goal_indices"])
        if g.shape != (dim,):
            spec = self._specs[task]
            raise ConfigError(
                f"{name}: task {spec['name']!r} has a {dim}-d goal ({', '.join(spec['goal_coordinates'])}), "
                f"got shape {_shape(g)}"
            )
        return _finite(g, name)

    def _split(self, obs: Any, task: int) -> tuple[np.ndarray, Optional[np.ndarray]]:
        """The state and, if the observation holds one, the goal."""
        n = self.obs_dim
        if isinstance(obs, Mapping):
            if "observation" not in obs or "desired_goal" not in obs:
                raise ConfigError(
                    "obs: a dict observation needs 'observation' and 'desired_goal' (cwyc.ToolUseGoalEnv's), "
                    f"got keys {sorted(map(str, obs))}"
                )
            state = _real_array(obs["observation"], "obs['observation']")
            if state.shape != (n,):
                raise ConfigError(f"obs['observation']: the agent observes {n} coordinates, got shape {_shape(state)}")
            return _finite(state, "obs['observation']"), self._goal_vector(obs["desired_goal"], task, "obs['desired_goal']")
        arr = _real_array(obs, "obs")
        dim = len(self._specs[task]["goal_indices"])
        if arr.shape in ((n,), (n + dim,)):
            _finite(arr, "obs")
        if arr.shape == (n,):
            return arr, None
        if arr.shape == (n + dim,):
            return arr[:n], arr[n:]
        raise ConfigError(
            f"obs: the agent observes {n} coordinates ({', '.join(self._names[:3])}, …); give the state "
            f"(shape ({n},)), the [s, g] observation of cwyc.ToolUseEnv (shape ({n + dim},)) or the dict "
            f"of cwyc.ToolUseGoalEnv, got shape {_shape(arr)}"
        )

    def _to_env(self, action: Any) -> np.ndarray:
        """An action from ``[-1, 1]`` as the environment takes it (as training's adapter)."""
        if self._box is None:
            return np.asarray(action, dtype=np.float32)
        low, high, shape, dtype = self._box
        a = np.asarray(action, dtype=np.float64)
        a = low + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (high - low)
        return a.reshape(shape).astype(dtype)

    def __repr__(self) -> str:
        return (
            f"TrainedAgent({self.checkpoint!r}, {self.env_steps} env steps, tasks {', '.join(self._tasks)})"
        )


class TaskPolicy:
    """One task's learned policy of a :class:`TrainedAgent` (:meth:`TrainedAgent.policy`):
    ``π_task(s, g)`` for states and goals of your choice, without B, G or hand-overs."""

    def __init__(self, agent: TrainedAgent, index: int) -> None:
        self._agent = agent
        self._index = index
        spec = agent._specs[index]
        #: The task's name.
        self.task: str = spec["name"]
        #: The coordinates of its goal space.
        self.goal_coordinates: tuple[str, ...] = tuple(spec["goal_coordinates"])
        #: Its precision δ.
        self.delta: float = float(spec["delta"])

    @property
    def goal_dim(self) -> int:
        """The width of the task's goals."""
        return len(self.goal_coordinates)

    def predict(
        self,
        obs: Any,
        goal: Any,
        deterministic: bool = True,
        seed: Optional[int] = None,
    ) -> np.ndarray:
        """The policy's action for state ``obs`` and goal ``goal``.

        ``obs`` is ``(obs_dim,)`` or a batch ``(n, obs_dim)``; ``goal`` is ``(goal_dim,)`` or
        ``(n, goal_dim)`` (one of them may be a single row for the whole batch). The mode when
        ``deterministic``; else samples, from a stream derived from ``seed`` or, without one,
        the next samples of the task's own stream. Returns ``(action_dim,)`` or
        ``(n, action_dim)``, mapped onto your environment's action space as
        :meth:`TrainedAgent.act` does.
        """
        deterministic = _args.boolean(deterministic, "deterministic")
        seed = _args.optional_integer(seed, "seed", 0, _SEED_MAX)
        n, k = self._agent.obs_dim, self.goal_dim
        o = _real_array(obs, "obs")
        g = _real_array(goal, "goal")
        if o.ndim not in (1, 2) or o.shape[-1] != n:
            raise ConfigError(f"obs: shape ({n},) or (n, {n}) expected, got {_shape(o)}")
        if g.ndim not in (1, 2) or g.shape[-1] != k:
            raise ConfigError(f"goal: task {self.task!r} has {k}-d goals: shape ({k},) or (n, {k}) expected, got {_shape(g)}")
        batch = o.ndim == 2 or g.ndim == 2
        o2, g2 = np.atleast_2d(o), np.atleast_2d(g)
        rows = max(len(o2), len(g2))
        if len(o2) not in (1, rows) or len(g2) not in (1, rows):
            raise ConfigError(f"obs and goal: {len(o2)} and {len(g2)} rows (equal, or one of them 1)")
        if rows == 0:
            return np.zeros((0, self._agent.action_dim), dtype=np.float32)
        o2 = np.broadcast_to(o2, (rows, n))
        g2 = np.broadcast_to(g2, (rows, k))
        out = self._agent._actor.predict(self._index, o2.tolist(), g2.tolist(), deterministic, seed)
        actions = [self._agent._to_env(a) for a in out]
        return np.stack(actions) if batch else actions[0]

    def __repr__(self) -> str:
        return f"TaskPolicy({self.task!r}, goal {', '.join(self.goal_coordinates)})"

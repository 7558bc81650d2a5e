"""Reading a run log (``log.mcap``) into pandas DataFrames: :func:`read_log`; its scalars
under TensorBoard / W&B tags (:func:`scalars`) and their export as a TensorBoard event file
(:func:`export_tensorboard`, ``python -m cwyc.log RUN --tensorboard DIR``).

One DataFrame per topic, one row per message (``/rollouts``: one per rollout;
``/goal_proposal/weights``: one per network and message), every frame with the columns
``log_time`` (ns of simulated time, ``env_steps · dt``), ``cycle`` and ``env_steps`` first.
Per-task maps become one column per task; the layout of each topic is documented in
``docs/python.md`` and in :data:`TOPICS`.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Iterable
from typing import Any, Optional, Union

import numpy as np
import pandas as pd

from . import _args, _cwyc
from ._cwyc import ConfigError, CwycError, LogError

PathLike = Union[str, "os.PathLike[str]"]

__all__ = ["read_log", "RunLog", "TOPICS", "planner_matrix", "weight_matrix", "scalars",
           "export_tensorboard", "competence_tag", "timing_tag"]

# ``python -m cwyc.log``: ``import cwyc`` has already imported this module, which runpy warns
# about before running it as ``__main__``; ``__main__`` below calls the package's ``main``.
warnings.filterwarnings("ignore", message=r"'cwyc\.log' found in sys\.modules",
                        category=RuntimeWarning)

#: Topic → key of :func:`read_log`'s result.
TOPICS = {
    "/meta": "meta",
    "/competence": "competence",
    "/allocation": "allocation",
    "/planner": "planner",
    "/rollouts": "rollouts",
    "/surprise": "surprise",
    "/losses": "losses",
    "/goal_proposal/weights": "weights",
    "/timing": "timing",
    "/arena": "arena",
}

_BASE = ["log_time", "cycle", "env_steps"]
_FIRST = {
    "/meta": ["version", "preset", "world", "env_preset", "seed", "tasks", "coordinates", "pairs",
              "max_competence", "half_size", "config"],
    "/competence": ["overall"],
    "/rollouts": ["worker", "final_task", "chain", "solved_at", "success", "steps"],
    "/surprise": ["worker", "task", "steps", "active", "count"],
    "/losses": ["forward_model"],
    "/goal_proposal/weights": ["current", "next", "network", "positives", "min_abs",
                               "subgoal_error", "subgoal_within"],
    "/timing": ["wall_time_s", "cycle_s"],
}


class RunLog(dict):
    """The result of :func:`read_log`: a ``dict`` from topic key (:data:`TOPICS`) to DataFrame,
    with the run's metadata and whether the log was complete.

    Attributes:
        meta: The ``/meta`` message as a dict (tasks, coordinates, pairs, max_competence,
            half_size, preset, env_preset, seed, config TOML); empty if the log lacks it.
        complete: ``False`` if the log's writer was killed (the messages up to its last flush
            were read).
        path: The log file.
    """

    meta: dict[str, Any]
    complete: bool
    path: str

    @property
    def tasks(self) -> list[str]:
        """Task names in index order."""
        return list(self.meta.get("tasks", []))


def _frame(rows: list[dict[str, Any]], first: list[str], tasks: list[str]) -> pd.DataFrame:
    df = pd.DataFrame(rows)
    if df.empty:
        return pd.DataFrame(columns=first)
    order = {t: i for i, t in enumerate(["start", *tasks])}

    def key(col: str) -> tuple:
        # Task names sort in task order (``start`` first), other parts alphabetically.
        parts = re.split(r"\.|<-|->", col)
        return tuple((0, order[p]) if p in order else (1, p) for p in parts)

    rest = sorted((c for c in df.columns if c not in first), key=key)
    return df[[c for c in first if c in df.columns] + rest]


def _flat(prefix: str, d: dict[str, Any], out: dict[str, Any]) -> None:
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            _flat(key, v, out)
        else:
            out[key] = v


# -- the types of the topics' fields (a CRC-valid record of the wrong type is a LogError) --
_KINDS = {
    "int": ("an integer", lambda v: isinstance(v, int) and not isinstance(v, bool)),
    # A number; NaN and infinities are written as null.
    "num": ("a number or null", lambda v: v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))),
    "opt_int": ("an integer or null", lambda v: v is None or (isinstance(v, int) and not isinstance(v, bool))),
    "str": ("a string", lambda v: isinstance(v, str)),
    "bool": ("a bool", lambda v: isinstance(v, bool)),
}


def _want(v: Any, kind: str, what: str) -> Any:
    name, ok = _KINDS[kind]
    if not ok(v):
        raise TypeError(f"{what} must be {name}, got {_args.describe(v)}")
    return v


def _list_of(v: Any, kind: str, what: str) -> list:
    if not isinstance(v, list):
        raise TypeError(f"{what} must be a list, got {_args.describe(v)}")
    for i, x in enumerate(v):
        _want(x, kind, f"{what}[{i}]")
    return v


def _map_of(v: Any, kind: str, what: str) -> dict:
    if not isinstance(v, dict):
        raise TypeError(f"{what} must be an object, got {_args.describe(v)}")
    for k, x in v.items():
        _want(x, kind, f"{what}.{k}")
    return v


def _counters(m: dict[str, Any]) -> dict[str, Any]:
    return {"cycle": _want(m["cycle"], "int", "cycle"), "env_steps": _want(m["env_steps"], "int", "env_steps")}


def _competence(t: int, m: dict[str, Any]) -> dict[str, Any]:
    row = {"log_time": t, **_counters(m)}
    row["overall"] = _want(m["overall"], "num", "overall")
    row.update(_map_of(m["per_task"], "num", "per_task"))
    return row


def _generic(t: int, m: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"log_time": t}
    _flat("", m, row)
    # /allocation, /losses, /timing hold numbers only (null for NaN).
    for k, v in row.items():
        _want(v, "num", k)
    return row


def _planner(t: int, m: dict[str, Any]) -> dict[str, Any]:
    row = {"log_time": t, **_counters(m)}
    cols = _list_of(m["columns"], "str", "columns")
    if not isinstance(m["rows"], dict):
        raise TypeError(f"rows must be an object, got {_args.describe(m['rows'])}")
    for task, values in m["rows"].items():
        for c, v in zip(cols, _list_of(values, "num", f"rows.{task}")):
            row[f"{task}<-{c}"] = v
    return row


def _rollout(t: int, m: dict[str, Any]) -> dict[str, Any]:
    _counters(m)
    for k, kind in (("worker", "int"), ("final_task", "str"), ("success", "bool"), ("steps", "int")):
        _want(m[k], kind, k)
    row = {"log_time": t}
    row.update(m)
    row["chain"] = tuple(_list_of(m["chain"], "str", "chain"))
    row["solved_at"] = tuple(_list_of(m["solved_at"], "opt_int", "solved_at"))
    return row


def _surprise(t: int, m: dict[str, Any]) -> dict[str, Any]:
    _counters(m)
    _want(m["worker"], "int", "worker")
    _want(m["task"], "str", "task")
    row = {"log_time": t}
    row.update(m)
    row["steps"] = tuple(_list_of(m["steps"], "int", "steps"))
    row["active"] = tuple(_list_of(m["active"], "str", "active"))
    row["count"] = len(m["steps"])
    return row


def _float_or_nan(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _weights(t: int, m: dict[str, Any]) -> list[dict[str, Any]]:
    _counters(m)
    if not isinstance(m["networks"], list):
        raise TypeError(f"networks must be a list, got {_args.describe(m['networks'])}")
    for i, n in enumerate(m["networks"]):
        if not isinstance(n, dict):
            raise TypeError(f"networks[{i}] must be an object, got {_args.describe(n)}")
        _want(n["current"], "str", f"networks[{i}].current")
        _want(n["next"], "str", f"networks[{i}].next")
        _want(n["positives"], "int", f"networks[{i}].positives")
        _list_of(n["min_abs"], "num", f"networks[{i}].min_abs")
        for k in ("subgoal_error", "subgoal_within"):
            _want(n.get(k), "num", f"networks[{i}].{k}")
    return [
        {
            "log_time": t,
            "cycle": m["cycle"],
            "env_steps": m["env_steps"],
            "current": n["current"],
            "next": n["next"],
            "network": f"{n['current']}->{n['next']}",
            "positives": n["positives"],
            "min_abs": np.asarray(n["min_abs"], dtype=np.float32),
            # Logs before these fields, and networks without an ideal subgoal: NaN.
            "subgoal_error": _float_or_nan(n.get("subgoal_error")),
            "subgoal_within": _float_or_nan(n.get("subgoal_within")),
        }
        for n in m["networks"]
    ]


def _arena(t: int, m: dict[str, Any]) -> dict[str, Any]:
    return {"log_time": t, "scene": m}


def _wanted(topics: Any, arena: bool) -> list[str]:
    """The topic names ``topics`` selects (``None``: all but ``/arena``; a ``str``: one topic;
    else an iterable of topic keys or names)."""
    if topics is None:
        return [t for t in TOPICS if t != "/arena" or arena]
    if isinstance(topics, str):
        topics = [topics]
    elif isinstance(topics, (bytes, bytearray)) or not isinstance(topics, Iterable):
        raise ConfigError(
            f"topics must be None, a topic or an iterable of topics, got {_args.describe(topics)}"
        )
    keys = {v: k for k, v in TOPICS.items()}
    wanted = []
    for t in topics:
        if not isinstance(t, str):
            raise ConfigError(f"topics: every topic must be a str, got {_args.describe(t)}")
        name = t if t.startswith("/") else keys.get(t, "/" + t)
        if name not in TOPICS:
            raise ConfigError(f"topics: unknown topic {t!r} (topics: {', '.join(TOPICS.values())})")
        if name not in wanted:
            wanted.append(name)
    if arena and "/arena" not in wanted:
        wanted.append("/arena")
    return wanted


def _row(topic: str, t: int, m: Any, rows: dict[str, list[dict[str, Any]]]) -> None:
    """Appends the row(s) of one message; a message without the topic's layout raises
    (KeyError, TypeError, ...), which :func:`read_log` turns into a :class:`LogError`."""
    if topic != "/arena" and not isinstance(m, dict):
        raise TypeError(f"a {type(m).__name__} where a JSON object was expected")
    if topic == "/meta":
        tasks = m.get("tasks", [])
        if not isinstance(tasks, list) or not all(isinstance(x, str) for x in tasks):
            raise TypeError(f"meta: tasks must be a list of names, got {_args.describe(tasks)}")
        rows[topic].append({"log_time": t, **m})
    elif topic == "/competence":
        rows[topic].append(_competence(t, m))
    elif topic == "/planner":
        rows[topic].append(_planner(t, m))
    elif topic == "/rollouts":
        rows[topic].append(_rollout(t, m))
    elif topic == "/surprise":
        rows[topic].append(_surprise(t, m))
    elif topic == "/goal_proposal/weights":
        rows[topic].extend(_weights(t, m))
    elif topic == "/arena":
        if not isinstance(m, dict) or not isinstance(m.get("entities", []), list):
            raise TypeError("a scene must be a JSON object (a foxglove.SceneUpdate)")
        rows[topic].append(_arena(t, m))
    elif topic in rows:
        rows[topic].append(_generic(t, m))


def read_log(
    path: PathLike, topics: Union[str, Iterable[str], None] = None, *, arena: bool = False
) -> RunLog:
    """Reads a run log into one DataFrame per topic.

    Works on the log of a run in progress or of one whose writer was killed: then the
    messages up to the last flush (every cycle's end) are returned and ``complete`` is False.

    Args:
        path: ``log.mcap``, or a run directory holding one.
        topics: A topic key or name (``"competence"`` or ``"/competence"``), or an iterable of
            them; default: all but ``arena``.
        arena: Also read ``/arena`` (the Foxglove scenes, large: one raw dict per message).

    Returns:
        A :class:`RunLog` (a dict) with the keys ``meta, competence, allocation, planner,
        rollouts, surprise, losses, weights, timing`` (and ``arena``), each a DataFrame
        (empty with the base columns when the log has no such message).

    Raises:
        FileNotFoundError: no such file.
        ConfigError: ``path``, ``topics`` or ``arena`` of the wrong type, an unknown topic.
        LogError: not an MCAP file, a damaged file, or a message that is not JSON or lacks its
            topic's layout (the message names the topic and the message's index in the file).
    """
    path = _args.path(path, "path")
    arena = _args.boolean(arena, "arena")
    wanted = _wanted(topics, arena)
    if os.path.isdir(path):
        path = os.path.join(path, "log.mcap")
    request = sorted(set(wanted) | {"/meta"})
    messages, complete = _cwyc.read_log_messages(path, request)
    rows: dict[str, list[dict[str, Any]]] = {t: [] for t in request}
    meta: dict[str, Any] = {}
    seen: dict[str, int] = {}
    for index, topic, t, text in messages:
        k = seen.get(topic, 0)
        seen[topic] = k + 1
        try:
            m = json.loads(text)
            _row(topic, t, m, rows)
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
            raise LogError(
                f"log {path}: message #{index} (topic {topic}, its #{k}) does not have the "
                f"topic's layout: {type(e).__name__}: {e}"
            ) from None
        if topic == "/meta":
            meta = m
    out = RunLog()
    tasks = list(meta.get("tasks", []))
    for topic in wanted:
        first = ["log_time"] if topic in ("/meta", "/arena") else list(_BASE)
        first += _FIRST.get(topic, [])
        out[TOPICS[topic]] = _frame(rows[topic], first, tasks)
    out.meta = meta
    out.complete = bool(complete)
    out.path = path
    for df in out.values():
        df.attrs["complete"] = out.complete
    return out


def planner_matrix(planner: pd.DataFrame, row: int = -1) -> pd.DataFrame:
    """The B matrix of one ``planner`` row (default: the last cycle) as a task × predecessor
    DataFrame (index: tasks; columns: ``start``, then the tasks)."""
    if planner.empty:
        raise ValueError("the planner frame is empty")
    r = planner.iloc[row]
    cells = [c for c in planner.columns if "<-" in c]
    tasks = list(dict.fromkeys(c.split("<-", 1)[0] for c in cells))
    cols = list(dict.fromkeys(c.split("<-", 1)[1] for c in cells))
    data = [[float(r.get(f"{t}<-{c}", np.nan)) for c in cols] for t in tasks]
    return pd.DataFrame(data, index=tasks, columns=cols)


def weight_matrix(min_abs: Any, pairs: list[list[int]], n: int) -> np.ndarray:
    """A network's ``min_abs`` vector (one value per coordinate pair of ``meta["pairs"]``) as
    a symmetric ``n × n`` coordinate matrix (diagonal 0)."""
    w = np.zeros((n, n), dtype=np.float32)
    for v, (i, j) in zip(np.asarray(min_abs, dtype=np.float32), pairs):
        w[i, j] = w[j, i] = v
    return w


# -- scalars: the tag names shared by the live callbacks (cwyc.callbacks) and the export --

#: The topics :func:`scalars` reads.
SCALAR_TOPICS = ("competence", "allocation", "planner", "losses", "timing", "weights")

# The counters every frame starts with; never a scalar of their own (env_steps is the step).
_COUNTERS = ("log_time", "cycle", "env_steps")


def _name(name: str) -> str:
    # TensorBoard's writers allow letters, digits and ``_ - . /`` in a tag (tensorboardX
    # replaces the rest by ``_``): so do the tags here, for TensorBoard and W&B alike.
    return re.sub(r"[^-\w.]", "_", name)


def competence_tag(name: str) -> str:
    """The tag of a task's competence (``competence/<task>``), of ``overall`` or of
    ``best_overall``."""
    return f"competence/{_name(name)}"


def timing_tag(name: str) -> str:
    """The tag of a ``/timing`` field (``timing/cycle_s``)."""
    return f"timing/{_name(name)}"


def _network(name: str) -> str:
    # A goal-proposal network ``<current>-><next>`` as ``<current>/<next>``.
    current, _, nxt = name.partition("->")
    return f"{_name(current)}/{_name(nxt)}"


def _allocation_tag(column: str) -> str:
    # probability.<task> is the allocation itself (Fig. 1c); q., progress., chosen. nest.
    kind, _, task = column.partition(".")
    return f"allocation/{_name(task)}" if kind == "probability" else f"allocation/{_name(kind)}/{_name(task)}"


def _planner_tag(column: str) -> str:
    task, _, pred = column.partition("<-")
    return f"planner/B/{_name(task)}/{_name(pred)}"


def _loss_tag(column: str) -> str:
    # sac.<task>.<stat> and goal_proposal.<current>-><next> keep a task name with a dot whole.
    if column.startswith("sac.") and column.count(".") >= 2:
        task, stat = column[len("sac."):].rsplit(".", 1)
        return f"loss/sac/{_name(task)}/{_name(stat)}"
    if column.startswith("goal_proposal."):
        return f"loss/goal_proposal/{_network(column[len('goal_proposal.'):])}"
    return "loss/" + "/".join(_name(p) for p in column.split("."))


# The fields of a goal-proposal network that are scalars (``goal_proposal/<net>/<field>``).
_GOAL_FIELDS = ("positives", "subgoal_error", "subgoal_within")


def _goal_tag(network: str, field: str) -> str:
    # ``network`` as read_log's weights frame names it, ``<current>-><next>``.
    return f"goal_proposal/{_network(network)}/{_name(field)}"


# Topic → the tag of a column of its frame (the columns :func:`_row` makes of a message); the
# export's ``/competence`` adds ``best_overall`` (:func:`scalars`).
_TAGS = {
    "/allocation": _allocation_tag,
    "/planner": _planner_tag,
    "/losses": _loss_tag,
    "/timing": timing_tag,
}


def _message_scalars(topic: str, message: Any) -> dict[str, Any]:
    """One message of a scalar topic (its JSON as a dict, as the log holds it and as the
    training status carries it) as ``{tag: value}`` (``None`` where a value is missing): the
    columns :func:`read_log` makes of it, under the tags :func:`scalars` gives those columns.
    A message without the topic's layout raises as in :func:`read_log` (``KeyError``,
    ``TypeError``, ...)."""
    rows: dict[str, list[dict[str, Any]]] = {topic: []}
    _row(topic, 0, message, rows)
    tag = _TAGS[topic]
    return {tag(c): v for row in rows[topic] for c, v in row.items() if c not in _COUNTERS}


def _goal_scalars(networks: Any) -> dict[str, Any]:
    """The goal proposal's statistics of a training status (``status["goal_proposal"]``, a
    list of ``{current, next, positives, subgoal_error, subgoal_within}``) as ``{tag:
    value}``, the tags of :func:`scalars`'s ``weights`` columns."""
    if not isinstance(networks, list):
        raise TypeError(f"must be a list of networks, got {_args.describe(networks)}")
    out: dict[str, Any] = {}
    for i, n in enumerate(networks):
        if not isinstance(n, dict):
            raise TypeError(f"[{i}] must be an object, got {_args.describe(n)}")
        current = _want(n["current"], "str", f"[{i}].current")
        nxt = _want(n["next"], "str", f"[{i}].next")
        for field in _GOAL_FIELDS:
            out[_goal_tag(f"{current}->{nxt}", field)] = _want(n.get(field), "num", f"[{i}].{field}")
    return out


def _by_step(df: pd.DataFrame, tag: Any) -> pd.DataFrame:
    """``df``'s value columns renamed by ``tag``, indexed by ``env_steps``."""
    values = df.drop(columns=[c for c in _COUNTERS if c in df.columns])
    values = values.astype(float)  # read_log checked: numbers, None (NaN) where missing
    values.columns = [tag(c) for c in values.columns]
    values.index = pd.Index(df["env_steps"].astype("int64"), name="env_steps")
    return values


def scalars(log: Union[RunLog, PathLike]) -> pd.DataFrame:
    """Every scalar of a run log under its TensorBoard / W&B tag: one row per logged env
    step (the index, ``env_steps``), one column per tag, NaN where a tag has no value.

    The tags (``<task>`` each task, ``<pred>`` ``start`` or a task, ``<net>`` a goal-proposal
    network ``<current>/<next>``; characters other than letters, digits and ``_ - .`` in a
    name become ``_``, as TensorBoard's writers do): ``competence/<task>``, ``competence/overall``,
    ``competence/best_overall`` (the running maximum of ``overall``), ``allocation/<task>``
    (the selector's probability), ``allocation/{q,progress,chosen}/<task>``,
    ``planner/B/<task>/<pred>``, ``loss/forward_model``, ``loss/sac/<task>/<stat>``,
    ``loss/goal_proposal/<net>``, ``timing/<field>`` and
    ``goal_proposal/<net>/{positives,subgoal_error,subgoal_within}``. The live callbacks of
    :mod:`cwyc.callbacks` write the same tags with the same values at the same steps (the
    training status carries the records the cycle logged; :func:`cwyc.callbacks.scalars`).

    Args:
        log: A :class:`RunLog` (the topics it lacks are left out) or a path for
            :func:`read_log`.
    """
    if not isinstance(log, RunLog):
        log = read_log(log, topics=list(SCALAR_TOPICS))
    parts = []
    comp = log.get("competence")
    if comp is not None and not comp.empty:
        c = _by_step(comp, competence_tag)
        c[competence_tag("best_overall")] = c[competence_tag("overall")].cummax()
        parts.append(c)
    for topic in ("/allocation", "/planner", "/losses", "/timing"):
        df = log.get(TOPICS[topic])
        if df is not None and not df.empty:
            parts.append(_by_step(df, _TAGS[topic]))
    weights = log.get("weights")
    if weights is not None and not weights.empty:
        for field in _GOAL_FIELDS:
            wide = weights.pivot_table(index="env_steps", columns="network", values=field,
                                       aggfunc="last", dropna=False)
            wide.columns = [_goal_tag(net, field) for net in wide.columns]
            wide.index = wide.index.astype("int64")
            parts.append(wide.astype(float))
    if not parts:
        return pd.DataFrame(index=pd.Index([], dtype="int64", name="env_steps"))
    out = pd.concat(parts, axis=1, sort=True)
    out.index.name = "env_steps"
    return out


_EVENT_FILE = re.compile(r"^events\.out\.tfevents\.")


def export_tensorboard(
    run: PathLike, out: PathLike, *, overwrite: bool = False, flush_secs: int = 120
) -> str:
    """Writes a finished (or running) run's log as one TensorBoard event file in ``out``.

    Every column of :func:`scalars` becomes a scalar series with ``global_step`` = env steps
    (NaN cells are left out), the tags of the live callback
    :func:`cwyc.callbacks.tensorboard`; wall times are the log's ``timing/wall_time_s``
    after the run's start, the start taken as the log file's modification time less the last
    ``wall_time_s`` (so TensorBoard's *relative* axis is the training's wall time). The file is
    written in a temporary folder inside ``out`` and moved into it when complete.

    Args:
        run: A run directory or its ``log.mcap``.
        out: The folder of the event file (created if missing). Keep live and exported runs
            in sibling folders (``tb/live``, ``tb/export``) to compare them in TensorBoard.
        overwrite: Replace the event files already in ``out`` (``events.out.tfevents.*``;
            without it they are an error, since TensorBoard would merge them with this one).
        flush_secs: Passed to the writer.

    Returns:
        The event file's path.

    Raises:
        FileNotFoundError: no such run or log.
        ConfigError: an argument of the wrong type; ``out`` holds event files and
            ``overwrite`` is false, or ``out`` is a file.
        LogError: a damaged log (:func:`read_log`).
        CwycError: ``out`` cannot be written (the message names it);
            :class:`cwyc.callbacks.MissingExtraError` without ``tensorboardX``.
    """
    from .callbacks import _summary_writer  # tensorboardX, or MissingExtraError

    run = _args.path(run, "run")
    out = _args.path(out, "out")
    overwrite = _args.boolean(overwrite, "overwrite")
    flush_secs = _args.integer(flush_secs, "flush_secs", 1)
    log_path = os.path.join(run, "log.mcap") if os.path.isdir(run) else run
    if not os.path.exists(log_path):
        raise FileNotFoundError(f"run: no run directory or log file {run}")
    if os.path.exists(out) and not os.path.isdir(out):
        raise ConfigError(f"out: {out} is a file, not a folder")
    old = sorted(f for f in os.listdir(out) if _EVENT_FILE.match(f)) if os.path.isdir(out) else []
    if old and not overwrite:
        raise ConfigError(
            f"out: {out} already holds TensorBoard event files ({', '.join(old)}); TensorBoard "
            "would merge them with the export: choose another folder or overwrite them "
            "(overwrite=True, --overwrite)"
        )
    table = scalars(read_log(log_path, topics=list(SCALAR_TOPICS)))
    wall = table.get(timing_tag("wall_time_s"))
    start = None
    if wall is not None and wall.notna().any():
        start = os.path.getmtime(log_path) - float(wall.dropna().iloc[-1])
    try:
        os.makedirs(out, exist_ok=True)
        tmp = tempfile.mkdtemp(prefix=".cwyc-export-", dir=out)
    except OSError as e:
        raise CwycError(f"out: cannot write {out}: {e}") from None
    try:
        writer = _summary_writer(tmp, flush_secs, "out")
        try:
            columns = list(table.columns)
            for step, row in zip(table.index, table.itertuples(index=False, name=None)):
                walltime = None
                if start is not None and wall is not None and not np.isnan(wall.loc[step]):
                    walltime = start + float(wall.loc[step])
                for tag, value in zip(columns, row):
                    if not np.isnan(value):
                        writer.add_scalar(tag, float(value), int(step), walltime=walltime)
        finally:
            writer.close()
        (name,) = [f for f in os.listdir(tmp) if _EVENT_FILE.match(f)]
        target = os.path.join(out, name)
        os.replace(os.path.join(tmp, name), target)
        for f in old:
            if os.path.join(out, f) != target:
                os.remove(os.path.join(out, f))
    except OSError as e:
        raise CwycError(f"out: cannot write {out}: {e}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def main(argv: Optional[list[str]] = None) -> int:
    """``python -m cwyc.log RUN --tensorboard DIR [--overwrite]``: exit code 0, or 2 with the
    error on stderr."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(
        prog="python -m cwyc.log",
        description="Export a run's log (log.mcap) as a TensorBoard event file, with the tags "
        "of the live callback cwyc.callbacks.tensorboard (global step: env steps).",
    )
    ap.add_argument("run", metavar="RUN", help="a run directory or its log.mcap")
    ap.add_argument("--tensorboard", metavar="DIR", required=True,
                    help="the folder of the event file (created if missing)")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace the event files already in DIR")
    args = ap.parse_args(argv)
    try:
        path = export_tensorboard(args.run, args.tensorboard, overwrite=args.overwrite)
    except (CwycError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    import sys as _sys

    from cwyc.log import main as _main  # the package's module, not a second copy as __main__

    _sys.exit(_main())

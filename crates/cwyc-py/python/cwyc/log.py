"""Reading a run log (``log.mcap``) into pandas DataFrames: :func:`read_log`.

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
from collections.abc import Iterable
from typing import Any, Optional, Union

import numpy as np
import pandas as pd

from . import _args, _cwyc
from ._cwyc import ConfigError, LogError

PathLike = Union[str, "os.PathLike[str]"]

__all__ = ["read_log", "RunLog", "TOPICS", "planner_matrix", "weight_matrix"]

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

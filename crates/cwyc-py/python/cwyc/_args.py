"""Strict checks of Python arguments (the Python twin of ``src/args.rs``).

A bool is not an integer, a float is not an integer, a string is not a number: every rejected
argument raises :class:`~cwyc.ConfigError` (or the error class given) naming the argument and,
for a value out of range, the allowed range. The bounds of sizes and counts are the native
module's :data:`LIMITS`, so both sides check the same numbers.
"""

from __future__ import annotations

import operator
import os
from collections.abc import Mapping
from typing import Any, Optional

import numpy as np

from ._cwyc import LIMITS, ConfigError

__all__ = ["LIMITS", "describe", "integer", "optional_integer", "boolean", "string",
           "optional_string", "path", "optional_path", "mapping", "bounds"]


def describe(value: Any) -> str:
    """``type repr`` for a message, the repr cut to a readable length."""
    try:
        text = repr(value)
    except Exception:  # a broken __repr__ must not hide the real error
        text = "?"
    if len(text) > 60:
        text = text[:60] + "…"
    return f"{type(value).__name__} {text}"


def bounds(name: str) -> tuple[int, int]:
    """The inclusive range ``(lo, hi)`` of the bound ``name`` of :data:`LIMITS`."""
    lo, hi = LIMITS[name]
    return int(lo), int(hi)


def integer(value: Any, name: str, lo: int, hi: Optional[int] = None, error: type = ConfigError) -> int:
    """``value`` as an ``int`` in ``[lo, hi]`` (``hi=None``: no upper bound). Python ints and
    objects with ``__index__`` (NumPy integers) pass; bools, floats and strings do not."""
    rng = f"[{lo}, {hi}]" if hi is not None else f"[{lo}, ∞)"
    if isinstance(value, (bool, np.bool_)):
        raise error(f"{name} must be an integer in {rng}, got {describe(value)}")
    try:
        v = operator.index(value)
    except TypeError:
        raise error(f"{name} must be an integer in {rng}, got {describe(value)}") from None
    if v < lo or (hi is not None and v > hi):
        raise error(f"{name} must be an integer in {rng}, got {v}")
    return v


def optional_integer(value: Any, name: str, lo: int, hi: Optional[int] = None) -> Optional[int]:
    """``None`` or :func:`integer`."""
    return None if value is None else integer(value, name, lo, hi)


def boolean(value: Any, name: str) -> bool:
    """A Python or NumPy bool (not an integer, not a string)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"{name} must be a bool, got {describe(value)}")
    return bool(value)


def string(value: Any, name: str, choices: Optional[tuple[str, ...]] = None) -> str:
    """A ``str`` (one of ``choices`` if given)."""
    if not isinstance(value, str):
        raise ConfigError(f"{name} must be a str, got {describe(value)}")
    if choices is not None and value not in choices:
        raise ConfigError(
            f"{name} must be one of {', '.join(repr(c) for c in choices)}, got {value!r}"
        )
    return value


def optional_string(value: Any, name: str) -> Optional[str]:
    """``None`` or a ``str``."""
    return None if value is None else string(value, name)


def path(value: Any, name: str) -> str:
    """A ``str`` or ``os.PathLike`` path (not bytes, no NUL character), as ``str``."""
    if isinstance(value, (bytes, bytearray)) or not isinstance(value, (str, os.PathLike)):
        raise ConfigError(f"{name} must be a path (str or os.PathLike), got {describe(value)}")
    try:
        p = os.fspath(value)
    except TypeError as e:
        raise ConfigError(f"{name} must be a path (str or os.PathLike): {e}") from None
    if not isinstance(p, str):
        raise ConfigError(f"{name} must be a text path, got {describe(p)}")
    if "\0" in p:
        raise ConfigError(f"{name} must not contain a NUL character, got {p!r}")
    if not p:
        raise ConfigError(f"{name} must not be empty")
    return p


def optional_path(value: Any, name: str) -> Optional[str]:
    """``None`` or :func:`path`."""
    return None if value is None else path(value, name)


def mapping(value: Any, name: str) -> Mapping:
    """``None`` (as ``{}``) or a mapping."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ConfigError(f"{name} must be a dict (mapping) or None, got {describe(value)}")
    return value

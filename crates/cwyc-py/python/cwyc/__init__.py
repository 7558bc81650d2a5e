"""cwyc: the CWYC agent ("Control What You Can") with a Rust core.

This wheel exposes the tool-use arena of the paper (Sec. 3.1) as :class:`Arena`, a
reward-free physics world with named observation coordinates, and the exception hierarchy
rooted at :class:`CwycError`.
"""

from ._cwyc import (
    ActionError,
    Arena,
    ConfigError,
    CwycError,
    SpawnError,
    __version__,
    arena_presets,
)

__all__ = [
    "Arena",
    "arena_presets",
    "CwycError",
    "ConfigError",
    "ActionError",
    "SpawnError",
    "__version__",
]

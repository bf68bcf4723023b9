"""rimless: a toolkit for limit-cycle walking research (see the README).

Subpackages load on first use: after ``import rimless``, ``rimless.control`` (every built-in
controller registered), ``rimless.sim``, ``rimless.native``... are there without importing
each first.
"""

from __future__ import annotations

import importlib
from typing import Any

#: The version of the package (the one source: the wheel's metadata and ``rimless --version``
#: read it; CHANGELOG.md says what each version added).
__version__ = "0.10.0"


def __getattr__(name: str) -> Any:
    if name.startswith("_"):
        raise AttributeError(name)
    try:
        return importlib.import_module(f"rimless.{name}")
    except ModuleNotFoundError as e:
        if e.name != f"rimless.{name}":
            raise
        raise AttributeError(f"module 'rimless' has no attribute {name!r}") from None

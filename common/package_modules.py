"""Import every module of a package, in name order: how the toolkit's registries (threat kinds,
report sections, the verifier's set domains) find the one file that adds an entry."""

from __future__ import annotations

import importlib
import pkgutil
from types import ModuleType


def import_all(package: ModuleType) -> None:
    """Import each module found on `package.__path__` (its folders as they are now), sorted by name."""
    for m in sorted(pkgutil.iter_modules(package.__path__), key=lambda m: m.name):
        importlib.import_module(f"{package.__name__}.{m.name}")

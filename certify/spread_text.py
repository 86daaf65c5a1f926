"""How a mean's spread is written for people: one sample gives no spread, so its standard
deviation and standard error are None (JSON null), printed as "n/a", never as ± 0."""

from __future__ import annotations


def plus_minus(spread: float | None, spec: str = ".2f") -> str:
    """'± 1.23', or '± n/a' where the spread is undefined (fewer than two samples)."""
    return "± n/a" if spread is None else f"± {spread:{spec}}"

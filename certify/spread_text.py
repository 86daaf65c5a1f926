"""How numbers are written for people: three significant digits throughout, and a mean with its
spread, where one sample gives no spread (its standard deviation and standard error are None,
JSON null), printed as "n/a", never as ± 0."""

from __future__ import annotations


def plus_minus(spread: float | None, spec: str = ".2f") -> str:
    """'± 1.23', or '± n/a' where the spread is undefined (fewer than two samples)."""
    return "± n/a" if spread is None else f"± {spread:{spec}}"


def fmt(v) -> str:
    """The report's one number format: three significant digits (scientific beyond 1e4 and below
    1e-3), '—' for a missing value, 'inf' as is."""
    if isinstance(v, str):
        return v
    if v is None:
        return "—"
    if abs(v) >= 1e4 or (abs(v) < 1e-3 and v != 0):
        return f"{v:.2e}"
    return f"{v:.3g}"


def fmt_pm(mean, sem) -> str:
    """mean ± sem, both in the report's format."""
    return f"{fmt(mean)} {plus_minus(sem, '.2g')}"

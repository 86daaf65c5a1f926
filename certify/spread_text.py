"""How numbers are written for people: three significant digits throughout, and a mean with its
spread, where one sample gives no spread (its standard deviation and standard error are None,
JSON null), printed as "n/a", never as ± 0."""

from __future__ import annotations

SPREADS = ("sem", "std")


def plus_minus(spread: float | None, spec: str = ".2f", kind: str = "sem") -> str:
    """'± 1.23 sem' (or 'std': which spread it is, always said, since SB3 and rl-zoo3 print the
    standard deviation where this toolkit's tables give the standard error), or '± n/a' where the
    spread is undefined (fewer than two samples)."""
    if kind not in SPREADS:
        raise ValueError(f"kind must be one of {SPREADS}, got {kind!r}")
    return f"± n/a {kind}" if spread is None else f"± {spread:{spec}} {kind}"


def mean_std_sem(mean: float, std: float | None, sem: float | None) -> str:
    """'-190.40 ± 12.31 std (sem 1.23)': the form SB3's evaluate_policy users read, the sem beside it."""
    return f"{mean:.2f} {plus_minus(std, '.2f', 'std')} (sem {'n/a' if sem is None else format(sem, '.2f')})"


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

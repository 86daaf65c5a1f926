"""Both sides of an inequality lhs <= rhs, evaluated on concrete objects."""

from __future__ import annotations

from dataclasses import dataclass

TOL = 1e-9


@dataclass(frozen=True)
class Sides:
    lhs: float
    rhs: float

    @property
    def holds(self) -> bool:
        return self.lhs <= self.rhs + TOL * (1.0 + abs(self.rhs))

    @property
    def margin(self) -> float:
        return self.rhs - self.lhs

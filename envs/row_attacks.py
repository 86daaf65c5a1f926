"""Per-row GNSS bias attacks for searches that fly one candidate per row of a batched env
(certify.attacks.gnss_search): a constant bias per row, or a bias sequence per row."""

from __future__ import annotations

import numpy as np

from .spoofing import FixedBiasAttack


class RowBiasAttack(FixedBiasAttack):
    """A given constant bias per row for the whole episode, (B, 3): the candidates of a searched
    constant bias (certify.attacks.gnss_search), one per row of a batched env."""

    def __init__(self, biases) -> None:
        b = np.asarray(biases, dtype=np.float64)
        if b.ndim != 2 or b.shape[1] != 3 or not np.all(np.isfinite(b)):
            raise ValueError(f"RowBiasAttack needs a (rows, 3) array of finite biases, got shape {b.shape}")
        super().__init__(bias=np.zeros(3))
        self.rows_bias = b
        self.magnitude = float(np.max(np.linalg.norm(b, axis=1))) if len(b) else 0.0

    def reset(self, rows: np.ndarray, info: dict, rngs: list[np.random.Generator], num_rows: int) -> None:
        if num_rows != len(self.rows_bias):
            raise ValueError(f"RowBiasAttack holds {len(self.rows_bias)} biases for {num_rows} rows")
        super().reset(rows, info, rngs, num_rows)
        self.bias[rows] = self.rows_bias[rows]


class RowScheduleAttack(FixedBiasAttack):
    """A given bias sequence per row, (B, T, 3): the bias at step t of row r is schedule[r, t]
    (the last entry held after T steps); the candidates of a searched time-varying bias
    (certify.attacks.gnss_search), one per row of a batched env."""

    def __init__(self, schedule) -> None:
        s = np.asarray(schedule, dtype=np.float64)
        if s.ndim != 3 or s.shape[2] != 3 or s.shape[1] < 1 or not np.all(np.isfinite(s)):
            raise ValueError(f"RowScheduleAttack needs a (rows, steps, 3) array of finite biases, got shape {s.shape}")
        super().__init__(bias=np.zeros(3))
        self.schedule = s
        self.magnitude = float(np.max(np.linalg.norm(s, axis=2))) if s.size else 0.0

    def reset(self, rows: np.ndarray, info: dict, rngs: list[np.random.Generator], num_rows: int) -> None:
        if num_rows != len(self.schedule):
            raise ValueError(f"RowScheduleAttack holds {len(self.schedule)} sequences for {num_rows} rows")
        super().reset(rows, info, rngs, num_rows)

    def active(self) -> np.ndarray:
        t = np.minimum(self._t, self.schedule.shape[1] - 1)
        return self.schedule[np.arange(len(self.schedule)), t]

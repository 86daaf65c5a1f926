"""Uniform replay buffer over numpy arrays (a ring), filled in batches from the vector env."""

from __future__ import annotations

import numpy as np


class ReplayBuffer:
    """Transitions (obs, act, rew, next_obs, done). Shapes: obs (N, obs_dim), act (N, act_dim),
    rew (N,), done (N,) in {0, 1} (terminal, not truncated: truncation still bootstraps)."""

    FIELDS = ("obs", "act", "rew", "next_obs", "done")

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.act = np.zeros((capacity, act_dim), dtype=np.float32)
        self.rew = np.zeros(capacity, dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.done = np.zeros(capacity, dtype=np.float32)
        self.pos = 0
        self.size = 0

    def add(self, obs, act, rew, next_obs, done) -> None:
        """Add a batch of n transitions (arrays with a leading axis n)."""
        n = len(rew)
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx], self.act[idx], self.rew[idx] = obs, act, rew
        self.next_obs[idx], self.done[idx] = next_obs, done
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, rng: np.random.Generator, batch_size: int) -> dict[str, np.ndarray]:
        idx = rng.integers(0, self.size, batch_size)
        return {f: getattr(self, f)[idx] for f in self.FIELDS}

    def arrays(self) -> dict[str, np.ndarray]:
        """The filled part, for checkpoints (in insertion-ring order, with pos/size alongside)."""
        return {f: getattr(self, f)[: self.size] for f in self.FIELDS}

    def load_arrays(self, arrays: dict[str, np.ndarray], pos: int) -> None:
        n = len(arrays["rew"])
        if n > self.capacity:
            raise ValueError("replay checkpoint larger than the buffer")
        for f in self.FIELDS:
            getattr(self, f)[:n] = arrays[f]
        self.size, self.pos = n, int(pos) % self.capacity


class AdaptationBuffer(ReplayBuffer):
    """CurAd's D_adv (Algorithm 3): ReplayBuffer transitions whose `obs` is the adversarial
    observation Φ_adv the policy saw, plus `clean_obs` (N, obs_dim), the same state seen clean
    (the expert's TD errors are computed on it), and `stage` (N,), the curriculum stage (1-based)
    that collected the transition."""

    FIELDS = ("obs", "act", "rew", "next_obs", "done", "clean_obs", "stage")

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        super().__init__(capacity, obs_dim, act_dim)
        self.clean_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.stage = np.zeros(capacity, dtype=np.float32)

    def add(self, obs, act, rew, next_obs, done, clean_obs=None, stage=None) -> None:
        n = len(rew)
        idx = (self.pos + np.arange(n)) % self.capacity
        self.clean_obs[idx] = obs if clean_obs is None else clean_obs
        self.stage[idx] = 0 if stage is None else stage
        super().add(obs, act, rew, next_obs, done)

    def sample_indices(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        return rng.integers(0, self.size, batch_size)

    def take(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        return {f: getattr(self, f)[idx] for f in self.FIELDS}

    def transitions(self, idx: np.ndarray, clean: bool = False) -> dict[str, np.ndarray]:
        """The ReplayBuffer fields of rows idx, their `obs` the adversarial observation or, with
        clean=True, the same state seen clean."""
        rows = self.take(idx)
        if clean:
            rows["obs"] = rows["clean_obs"]
        return {f: rows[f] for f in ReplayBuffer.FIELDS}

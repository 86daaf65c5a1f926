"""Actor and critic MLPs with the observation normalizer built in as a fixed affine first layer.

Folding the normalizer into the network keeps one definition of "the policy as a function of the
raw observation Φ": the certificate's Lipschitz constants, the PGD attack and the TD errors all
differentiate the same module.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn


class Normalizer(nn.Module):
    """x ↦ (x - mean) / std with running statistics (Chan et al. parallel update), float64 counts.

    Buffers `mean`, `std` are what the network uses; `update` folds in a batch of raw
    observations. Frozen normalizers (the default after loading) ignore `update`.
    """

    def __init__(self, dim: int, eps: float = 1e-4) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))
        self.eps = eps
        self.count = 0.0
        self._m = np.zeros(dim)
        self._m2 = np.zeros(dim)
        self.frozen = False

    def update(self, x: np.ndarray) -> None:
        """x: (B, dim) raw observations."""
        if self.frozen:
            return
        x = np.asarray(x, dtype=np.float64).reshape(-1, self._m.shape[0])
        n = x.shape[0]
        if n == 0:
            return
        bm = x.mean(axis=0)
        bm2 = ((x - bm) ** 2).sum(axis=0)
        tot = self.count + n
        delta = bm - self._m
        self._m = self._m + delta * n / tot
        self._m2 = self._m2 + bm2 + delta**2 * self.count * n / tot
        self.count = tot
        var = self._m2 / max(self.count, 1.0)
        self.mean.copy_(torch.as_tensor(self._m, dtype=self.mean.dtype))
        self.std.copy_(torch.as_tensor(np.sqrt(var + self.eps), dtype=self.std.dtype))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def stats(self) -> dict:
        return {"count": self.count, "m": self._m.tolist(), "m2": self._m2.tolist()}

    def load_stats(self, stats: dict) -> None:
        self.count = float(stats["count"])
        self._m = np.asarray(stats["m"], dtype=np.float64)
        self._m2 = np.asarray(stats["m2"], dtype=np.float64)


def mlp(sizes: Sequence[int], out_act: nn.Module | None = None) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if out_act is not None:
        layers.append(out_act)
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """π(Φ) ∈ [-1, 1]^act_dim. Input (B, obs_dim) raw observations; output (B, act_dim)."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (128, 128), normalizer: Normalizer | None = None
    ):
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, tuple(hidden)
        self.normalizer = normalizer if normalizer is not None else Normalizer(obs_dim)
        self.body = mlp([obs_dim, *hidden, act_dim], nn.Tanh())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(self.normalizer(obs))


class Critic(nn.Module):
    """Q(Φ, a). Inputs (B, obs_dim) raw observations and (B, act_dim) actions; output (B,)."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (128, 128), normalizer: Normalizer | None = None
    ):
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, tuple(hidden)
        self.normalizer = normalizer if normalizer is not None else Normalizer(obs_dim)
        self.body = mlp([obs_dim + act_dim, *hidden, 1])

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.body(torch.cat([self.normalizer(obs), act], dim=-1)).squeeze(-1)


ROW_QUANTUM = 8  # NumpyPolicy pads a batch to a multiple of this many rows (see there)


class NumpyPolicy:
    """Wrap an actor (or any obs → action module) as a numpy callable for the environment.

    A row's action does not depend on the batch it is evaluated in: the float32 GEMM takes its
    last rows through an edge kernel that sums in another order when the batch is not a multiple
    of its tile (measured with MKL: batches of 1-3 and 9-11 rows, and the last rows of a batch
    of 6, differ by up to 1e-6 from the same rows in a larger batch), which a 500-step episode can
    amplify to several percent of its return. So the batch is padded (with copies of its last
    row) to a multiple of ROW_QUANTUM rows, and an episode replayed alone, or in another batch,
    flies the same actions. obs (B, d) -> actions (B, 3) float64."""

    def __init__(self, actor: nn.Module) -> None:
        self.actor = actor

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
        single = x.ndim == 1
        out = batch_invariant(self.actor, x[None] if single else x).numpy().astype(np.float64)
        return out[0] if single else out


def batch_invariant(actor: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """actor(x) for x (B, d), each row computed as in any other batch (NumpyPolicy's docstring):
    x padded with copies of its last row to a multiple of ROW_QUANTUM rows, the result cut back
    to B rows. Differentiable in x (the torch ports of the closed loop call it too)."""
    rows, pad = x.shape[0], -x.shape[0] % ROW_QUANTUM
    if pad and rows:
        x = torch.cat([x, x[-1:].expand(pad, *x.shape[1:])])
    return actor(x)[:rows]

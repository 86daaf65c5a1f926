"""Differentiable exact 1-D W1 in torch: the curriculum's critic loss (paper Algorithm 3).

Same formula as `certify.stats.wasserstein.w1` (which checks this one in tests):
W1 = Σ_i |F_x(z_i) - F_y(z_i)| (z_{i+1} - z_i) over the merged sorted support z. The CDF
differences are piecewise constant, so the gradient flows through the sorted positions:
d W1 / d x_j = w_j · sign(F_x - F_y) left-limit/right-limit average at x_j (almost everywhere).
"""

from __future__ import annotations

import torch


def w1_torch(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """W1 between the uniform empirical distributions of x (n,) and y (m,). O((n+m) log(n+m))."""
    x, y = x.reshape(-1), y.reshape(-1)
    if x.numel() == y.numel():
        return (torch.sort(x).values - torch.sort(y).values).abs().mean()
    z = torch.cat([x, y])
    order = torch.argsort(z.detach(), stable=True)
    zs = z[order]
    mass = torch.cat([torch.full_like(x, 1.0 / x.numel()), torch.full_like(y, -1.0 / y.numel())])[order]
    diff = torch.cumsum(mass, 0)[:-1]
    return (diff.abs() * (zs[1:] - zs[:-1])).sum()

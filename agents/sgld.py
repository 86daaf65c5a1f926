"""Preconditioned stochastic gradient Langevin dynamics (paper Appendix B, eq. B.3-B.4), as a
torch.optim-style optimizer that perturbs the gradient and then steps a base optimizer.

Per parameter element, with decay ρ and noise scale ψ:
    μ_n = ρ μ_{n-1} + (1 - ρ) g_n
    C_n = ρ C_{n-1} + (1 - ρ) (g_n - μ_n)(g_n - μ_{n-1})      (diagonal, eq. B.4)
    ζ_n ~ N(μ_n, max(C_n, 0))          (or N(0, max(C_n, 0)) with centered_noise=True)
    g'_n = g_n + ψ ζ_n,  then the base optimizer steps on g'_n.
With ψ = 0 it is exactly the base optimizer (tested). Cost O(#params) per step.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch


class PreconditionedSGLD(torch.optim.Optimizer):
    def __init__(
        self,
        params: Iterable,
        base: type[torch.optim.Optimizer] = torch.optim.Adam,
        psi: float = 1e-2,
        rho: float = 0.99,
        centered_noise: bool = False,
        generator: torch.Generator | None = None,
        **base_kwargs,
    ) -> None:
        if psi < 0 or not 0 <= rho < 1:
            raise ValueError(f"PreconditionedSGLD needs psi >= 0 and 0 <= rho < 1, got {psi}, {rho}")
        params = list(params)
        super().__init__(params, {"psi": psi, "rho": rho, "centered_noise": centered_noise})
        self.base = base(params, **base_kwargs)
        self.generator = generator

    @torch.no_grad()
    def step(self, closure=None):
        loss = closure() if closure is not None else None
        for group in self.param_groups:
            psi, rho = group["psi"], group["rho"]
            if psi == 0:
                continue
            for p in group["params"]:
                if p.grad is None:
                    continue
                g = p.grad
                st = self.state[p]
                if not st:
                    st["mu"] = torch.zeros_like(p)
                    st["cov"] = torch.zeros_like(p)
                mu_prev = st["mu"]
                mu = rho * mu_prev + (1 - rho) * g
                st["cov"] = rho * st["cov"] + (1 - rho) * (g - mu) * (g - mu_prev)
                st["mu"] = mu
                noise = torch.randn(p.shape, generator=self.generator, dtype=p.dtype) * st["cov"].clamp_min(0).sqrt()
                if not group["centered_noise"]:
                    noise = noise + mu
                g.add_(noise, alpha=psi)
        self.base.step()
        return loss

    def zero_grad(self, set_to_none: bool = True) -> None:
        self.base.zero_grad(set_to_none=set_to_none)

    def state_dict(self):
        return {"sgld": super().state_dict(), "base": self.base.state_dict()}

    def load_state_dict(self, state_dict) -> None:
        super().load_state_dict(state_dict["sgld"])
        self.base.load_state_dict(state_dict["base"])

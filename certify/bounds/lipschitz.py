"""Lipschitz constants (ℓ2) of actor and critic in their state input: brackets, each labelled.

- `empirical_lower_bound`: projected gradient ascent on ||∇f(x)|| inside a box from many
  starts, plus the data's own maximum. An ESTIMATE: a LOWER bound on the true constant.
- `product_of_norms`: Π ||W_i||_2. A SOUND upper bound (ReLU is 1-Lipschitz).
- `lipsdp_neuron`: LipSDP-Neuron (Fazlyab et al. 2019) solved with cvxpy/SCS, then made sound:
  the solver's multipliers T are kept, ρ is raised until the LMI's largest eigenvalue
  (numpy.linalg.eigvalsh, float64) is <= 0; L = sqrt(ρ). A SOUND upper bound (up to float64
  eigenvalue error, far below the reported digits).
- `local_output_bounds` (auto_LiRPA, through `common.lirpa_compat`): sound bounds on the
  outputs over an ℓ∞ ball around each state, hence on the deviation sup |f(x') - f(x)|.

Networks are lists of (W, b) for y = W_L relu(... relu(W_0 x + b_0) ...) + b_L, as numpy.
`critic_state_layers` / `actor_layers` turn the toolkit's modules into that form, the
normalizer folded into the first layer and, for the critic, the action columns dropped (a fixed
action only shifts the first bias, so the constant holds uniformly over actions). The actor's
tanh head is 1-Lipschitz and kept outside: its bounds are bounds of the pre-tanh map, hence of π.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

Layers = list[tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class LipschitzBound:
    value: float
    kind: str  # "lower bound (estimate)" | "sound upper bound"
    method: str
    detail: dict


def _linear_layers(seq: torch.nn.Sequential) -> Layers:
    return [
        (m.weight.detach().double().numpy(), m.bias.detach().double().numpy())
        for m in seq
        if isinstance(m, torch.nn.Linear)
    ]


def actor_layers(actor) -> Layers:
    """The actor Φ ↦ pre-tanh output, normalizer folded in."""
    layers = _linear_layers(actor.body)
    mean = actor.normalizer.mean.double().numpy()
    std = actor.normalizer.std.double().numpy()
    w0, b0 = layers[0]
    layers[0] = (w0 / std, b0 - w0 @ (mean / std))
    return layers


def critic_state_layers(critic, action: np.ndarray | None = None) -> Layers:
    """The critic Φ ↦ Q(Φ, a) for a fixed action a (default 0), normalizer folded in."""
    layers = _linear_layers(critic.body)
    obs_dim = critic.obs_dim
    mean = critic.normalizer.mean.double().numpy()
    std = critic.normalizer.std.double().numpy()
    w0, b0 = layers[0]
    ws, wa = w0[:, :obs_dim], w0[:, obs_dim:]
    a = np.zeros(wa.shape[1]) if action is None else np.asarray(action, dtype=np.float64)
    layers[0] = (ws / std, b0 - ws @ (mean / std) + wa @ a)
    return layers


def as_module(layers: Layers) -> torch.nn.Sequential:
    """The network as a float32 torch Sequential of Linear/ReLU layers (what auto_LiRPA bounds)."""
    mods: list[torch.nn.Module] = []
    for i, (w, b) in enumerate(layers):
        lin = torch.nn.Linear(w.shape[1], w.shape[0])
        with torch.no_grad():
            lin.weight.copy_(torch.as_tensor(w, dtype=torch.float32))
            lin.bias.copy_(torch.as_tensor(b, dtype=torch.float32))
        mods.append(lin)
        if i < len(layers) - 1:
            mods.append(torch.nn.ReLU())
    return torch.nn.Sequential(*mods).eval()


def forward(layers: Layers, x: torch.Tensor) -> torch.Tensor:
    for i, (w, b) in enumerate(layers):
        x = x @ torch.as_tensor(w.T) + torch.as_tensor(b)
        if i < len(layers) - 1:
            x = torch.relu(x)
    return x


def _grad_norms(layers: Layers, x: torch.Tensor) -> torch.Tensor:
    """A slope the network attains at each point, as a finite-difference quotient: with v the top
    right singular vector of the Jacobian at x (autograd), ||f(x + hv) - f(x - hv)|| / (2h), less
    a float64 rounding allowance. Any such quotient is <= the Lipschitz constant, also at a ReLU
    kink, where autograd's relu'(0) = 0 gives the gradient of no linear piece (which can exceed
    the constant); off the kinks, within h of x, it equals the gradient's norm. x: (B, d)."""
    x = x.detach().to(torch.float64)
    with torch.no_grad():
        jac = _jacobian(layers, x)
        v = torch.linalg.svd(jac, full_matrices=False).Vh[:, 0, :]  # (B, d), unit rows
        h = 1e-6 * (1.0 + x.abs().amax(dim=1, keepdim=True))
        hi, lo = forward(layers, x + h * v), forward(layers, x - h * v)
        diff = (hi - lo).norm(dim=1)
        width = max(w.shape[1] for w, _ in layers) + 1
        rounding = 4.0 * len(layers) * width * 2.0**-53 * (hi.abs().sum(1) + lo.abs().sum(1) + 1.0)
        return torch.clamp(diff - rounding, min=0.0) / (2.0 * h[:, 0])


def _jacobian(layers: Layers, x: torch.Tensor) -> torch.Tensor:
    """(B, out, d) Jacobian of the network at x, by autograd."""
    with torch.enable_grad():
        x = x.clone().requires_grad_(True)
        y = forward(layers, x)
        return torch.stack([torch.autograd.grad(y[:, k].sum(), x, retain_graph=True)[0] for k in range(y.shape[1])], dim=1)


def empirical_lower_bound(
    layers: Layers, data: np.ndarray, low: np.ndarray, high: np.ndarray, starts: int = 256, steps: int = 50,
    seed: int = 0,
) -> LipschitzBound:  # fmt: skip
    """max ||∇f|| over the data and over projected gradient ascent from `starts` points in the box.

    ReLU networks are piecewise linear, so the gradient norm is piecewise constant: the ascent
    uses the gradient of a smoothed copy (softplus, β = 10) to move between linear pieces, and
    scores every iterate with a finite-difference slope along the Jacobian's top direction (see
    `_grad_norms`: a quotient |f(a) - f(b)|/|a - b| the network attains, so never above the true
    constant, even at a ReLU kink). The maximum is a valid lower bound on the Lipschitz constant.
    """
    rng = np.random.default_rng(seed)
    data = np.asarray(data, dtype=np.float64)
    best_data = float(_grad_norms(layers, torch.as_tensor(data)).detach().max()) if len(data) else 0.0
    lo, hi = torch.as_tensor(low, dtype=torch.float64), torch.as_tensor(high, dtype=torch.float64)
    x = lo + (hi - lo) * torch.as_tensor(rng.random((starts, len(low))))
    if len(data):
        pick = data[rng.integers(0, len(data), starts // 2)]
        x[: starts // 2] = torch.as_tensor(pick)
    step = 0.02 * (hi - lo)
    best = float(_grad_norms(layers, x).detach().max())
    for _ in range(steps):
        x = x.detach().requires_grad_(True)
        xs = x
        h = xs
        for i, (w, b) in enumerate(layers):
            h = h @ torch.as_tensor(w.T) + torch.as_tensor(b)
            if i < len(layers) - 1:
                h = torch.nn.functional.softplus(h, beta=10.0)
        if h.shape[1] == 1:
            (g,) = torch.autograd.grad(h.sum(), xs, create_graph=True)
            obj = g.norm(dim=1).sum()
        else:
            obj = h.norm(dim=1).sum()
        (gx,) = torch.autograd.grad(obj, xs)
        x = torch.minimum(torch.maximum(x.detach() + step * gx.sign(), lo), hi)
        best = max(best, float(_grad_norms(layers, x).detach().max()))
    value = max(best, best_data)
    return LipschitzBound(value, "lower bound (estimate)", "gradient ascent + data max",
                          {"data_max": best_data, "ascent_max": best, "starts": starts, "steps": steps})  # fmt: skip


def product_of_norms(layers: Layers) -> LipschitzBound:
    norms = [float(np.linalg.norm(w, 2)) for w, _ in layers]
    return LipschitzBound(
        float(np.prod(norms)), "sound upper bound", "product of spectral norms", {"layer_norms": norms}
    )


def _lmi_blocks(weights: list[np.ndarray], t_blocks: list, rho, cp=None):
    """The LipSDP-Neuron matrix M(ρ, T) for slope-restricted activations in [0, 1].

    z = (x, h_1, ..., h_L); M = [[-ρI, W_0ᵀT_1, 0 ...], [T_1W_0, -2T_1, W_1ᵀT_2, ...], ...,
    [..., T_LW_{L-1}, -2T_L + W_LᵀW_L]]  ⪯ 0  ⇒  ||f||_Lip <= sqrt(ρ).
    With cp given, builds a cvxpy expression (t_blocks are variables); else a numpy array.
    """
    sizes = [weights[0].shape[1]] + [w.shape[0] for w in weights[:-1]]
    L = len(sizes) - 1
    wl = weights[-1]

    def zeros(r, c):
        return np.zeros((r, c))

    rows = []
    for i in range(L + 1):
        row = []
        for j in range(L + 1):
            if i == j == 0:
                blk = -rho * np.eye(sizes[0]) if cp is None else -rho * np.eye(sizes[0])
            elif i == j:
                t = t_blocks[i - 1]
                blk = -2 * (cp.diag(t) if cp is not None else np.diag(t))
                if i == L:
                    blk = blk + wl.T @ wl
            elif j == i + 1:  # W_iᵀ T_{i+1}: scale the columns of W_iᵀ by t
                t = t_blocks[j - 1]
                blk = weights[i].T @ cp.diag(t) if cp is not None else weights[i].T * t[None, :]
            elif i == j + 1:
                t = t_blocks[i - 1]
                blk = cp.diag(t) @ weights[j] if cp is not None else t[:, None] * weights[j]
            else:
                blk = zeros(sizes[i], sizes[j])
            row.append(blk)
        rows.append(row)
    if cp is not None:
        return cp.bmat(rows)
    return np.block(rows)


def lipsdp_neuron(layers: Layers, solver: str = "SCS", eps: float = 1e-4, max_iters: int = 20000) -> LipschitzBound:
    """LipSDP-Neuron made sound by eigenvalue repair (see the module docstring)."""
    import cvxpy as cp

    # ReLU is positively homogeneous: f = (Π s_i)·f̃ with f̃'s layers W_i / s_i, s_i = ||W_i||_2.
    # Solving for the well-conditioned f̃ (constant near 1) is exact and keeps SCS accurate.
    scales = [float(np.linalg.norm(w, 2)) for w, _ in layers]
    weights = [w / s for (w, _), s in zip(layers, scales, strict=True)]
    gain = float(np.prod(scales))
    hidden = [w.shape[0] for w in weights[:-1]]
    t0 = time.perf_counter()
    ts = [cp.Variable(n, nonneg=True) for n in hidden]
    rho = cp.Variable(nonneg=True)
    m = _lmi_blocks(weights, ts, rho, cp)
    prob = cp.Problem(cp.Minimize(rho), [(m + m.T) / 2 << 0])
    kwargs = {"eps": eps, "max_iters": max_iters} if solver == "SCS" else {}
    prob.solve(solver=solver, **kwargs)
    solve_s = time.perf_counter() - t0
    if rho.value is None or any(t.value is None for t in ts):
        raise RuntimeError(f"LipSDP solver {solver} failed: {prob.status}")
    t_fixed = [np.maximum(np.asarray(t.value, dtype=np.float64), 0.0) for t in ts]
    top = max(float(t.max()) for t in t_fixed)
    t_fixed = [np.maximum(t, 1e-9 * max(top, 1e-12)) for t in t_fixed]  # keep -2T definite
    t_fixed, shift = _repair_multipliers(weights, t_fixed)
    rho_sound, checks = _repair_rho(weights, t_fixed, float(rho.value))
    return LipschitzBound(
        gain * float(np.sqrt(rho_sound)), "sound upper bound", f"LipSDP-Neuron ({solver}) + eigenvalue repair",
        {"solver_rho_scaled": float(rho.value), "sound_rho_scaled": rho_sound, "scale": gain,
         "solver_status": prob.status, "solve_s": solve_s, "eig_checks": checks, "multiplier_shift": shift,
         "solver_L": gain * float(np.sqrt(max(rho.value, 0.0))), "eps": eps},
    )  # fmt: skip


def lipsdp_or_fallback(layers: Layers, eps: float = 1e-4) -> LipschitzBound:
    """LipSDP-Neuron, never raising: on a solver or repair failure it retries with a 100x tighter
    tolerance, then falls back to the product of norms with the reason in `method` and `detail`."""
    reasons = []
    for tol in (eps, eps / 100):
        try:
            return lipsdp_neuron(layers, eps=tol)
        except Exception as e:  # cvxpy's SolverError, our RuntimeError, numpy's LinAlgError
            reasons.append(f"eps={tol:g}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
    prod = product_of_norms(layers)
    return LipschitzBound(prod.value, "sound upper bound", "product of spectral norms (LipSDP failed)",
                          {**prod.detail, "lipsdp_failures": reasons})  # fmt: skip


def _hidden_block_max_eig(weights: list[np.ndarray], ts: list[np.ndarray]) -> float:
    m = _lmi_blocks(weights, ts, 0.0)
    d = weights[0].shape[1]
    return float(np.linalg.eigvalsh(m[d:, d:])[-1])


def _repair_multipliers(weights: list[np.ndarray], ts: list[np.ndarray]) -> tuple[list[np.ndarray], float]:
    """Raising ρ only helps when the hidden block of M (everything but the -ρI corner) is negative
    definite; the solver's multipliers can miss that by rounding. Adding s to every multiplier
    adds -2s on that block's diagonal and at most s·max||W_i|| (= s: the layers are normalized)
    off it, so a large enough s makes it definite. LipSDP's certificate holds for ANY
    non-negative T satisfying the LMI, so the shifted T is as sound (if looser)."""
    if _hidden_block_max_eig(weights, ts) < 0:
        return ts, 0.0
    top = max(float(t.max()) for t in ts)
    s = 1e-9 * max(top, 1e-12)
    for _ in range(200):
        shifted = [t + s for t in ts]
        if _hidden_block_max_eig(weights, shifted) < 0:
            return shifted, s
        s *= 2.0
    raise RuntimeError("LipSDP repair failed: no multiplier shift makes the hidden block definite")


def _repair_rho(weights: list[np.ndarray], ts: list[np.ndarray], rho0: float) -> tuple[float, int]:
    """Smallest ρ (up to a relative 1e-9) with λ_max(M(ρ, T)) <= 0 for the fixed multipliers T."""

    def lam(r: float) -> float:
        return float(np.linalg.eigvalsh(_lmi_blocks(weights, ts, r))[-1])

    checks = 0
    hi = max(rho0, 1e-12)
    while lam(hi) > 0:
        checks += 1
        hi *= 2.0
        if hi > 1e30:
            raise RuntimeError("LipSDP repair failed: the multipliers admit no finite ρ")
    lo = 0.0
    while hi - lo > 1e-9 * hi:
        mid = 0.5 * (lo + hi)
        checks += 1
        if lam(mid) <= 0:
            hi = mid
        else:
            lo = mid
    return hi, checks

"""The threat set of a verification scenario, in one place for the verifier, the sampler and the
counterexample search: ||b_t||∞ <= β at every step and, when the scenario has a rate cap ρ,
||b_t - b_{t-1}||∞ <= ρ (ρ = 0: one constant bias for the episode, the fixed spoofing attack;
the dynamic attack's caps are Euclidean, so they imply these per-coordinate ones with
ρ = r_max·dt; ρ >= 2β: no constraint beyond the box, every sequence).

Why the rate cap changes the verifier's state: with a bias that has memory, the perceived
position P̃ = P + b is what drives the loop (the flow field, the actor), and the true position
only enters the clearance. So the state is (P, b) and the start set is split in the perceived
coordinates q = P + b: a sub-box Q of the perceived start box P0 ⊕ [-β, β] comes with the biases
compatible with it, P0(Q) = P0 ∩ (Q ⊕ [-β, β]), and the state starts as P ∈ P0(Q), b = q - P, so
that P̃ = q exactly (the symbols of P cancel). For a constant bias the loop is then the unspoofed
loop started from Q: splitting Q narrows the perceived set, which no split of the true start box
can do (the bias's own 2β-wide box stays in every piece). With every sequence allowed (no memory)
each step's bias is a fresh box and the start set is the true one, as before.
"""

from __future__ import annotations

import numpy as np
import torch

from .interval import Interval, round_down, round_up
from .scenario import Scenario


def split_box(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The box the verifier splits: the perceived start box P0 ⊕ [-β, β] when the bias has
    memory, else the true start box P0."""
    lo, hi = sc.start_box()
    if not sc.bias_memory:
        return lo, hi
    return round_down(lo - sc.beta), round_up(hi + sc.beta)


def compatible_starts(sc: Scenario, lo: np.ndarray, hi: np.ndarray) -> Interval:
    """P0(Q) (B, 3): the true starts P ∈ P0 with P + b ∈ Q for some ||b||∞ <= β, for the perceived
    sub-boxes Q = [lo, hi] (B, 3) (rounded outward): P0 ∩ (Q ⊕ [-β, β])."""
    p_lo, p_hi = sc.start_box()
    s_lo = np.maximum(round_down(lo - sc.beta), p_lo)
    s_hi = np.minimum(round_up(hi + sc.beta), p_hi)
    return Interval(np.minimum(s_lo, s_hi), s_hi)


def next_bias(sc: Scenario, bias):
    """b_{t+1} = b_t + u, ||u||∞ <= ρ, within [-β, β]: an element whose range grows beyond twice
    the box is replaced by its range there, on a fresh symbol (Aff.intersect; sound either way:
    below that, b_t + u over-approximates the clipped walk, and a dependency kept is worth more
    than a slightly narrower range)."""
    if sc.bias_rate == 0:
        return bias
    u = Interval(np.full(bias.c.shape, -sc.bias_rate), np.full(bias.c.shape, sc.bias_rate))
    return (bias + bias.lift(u)).intersect(-sc.beta, sc.beta, wider=2.0)


def sample_biases(sc: Scenario, rng: np.random.Generator, rows: int, corners: float = 0.5) -> np.ndarray:
    """(rows, H, 3) bias sequences in the threat set: a fraction `corners` bang-bang (each
    coordinate of b_0, and of every change, at its bound), the rest uniform; with a rate cap,
    b_t = clip(b_{t-1} + u_t, ±β), u_t in [-ρ, ρ]³ (clip is 1-Lipschitz: the cap holds)."""
    H = sc.horizon
    n_c = int(corners * rows)

    def draw(scale: float, shape: tuple) -> np.ndarray:
        x = rng.uniform(-scale, scale, shape)
        x[:n_c] = scale * rng.choice([-1.0, 1.0], size=(n_c,) + shape[1:])
        return x

    if not sc.bias_memory:
        return draw(sc.beta, (rows, H, 3))
    b = np.empty((rows, H, 3))
    b[:, 0] = draw(sc.beta, (rows, 3))
    u = draw(sc.bias_rate, (rows, H, 3))
    for k in range(1, H):
        b[:, k] = np.clip(b[:, k - 1] + u[:, k], -sc.beta, sc.beta)
    return b


def torch_biases(sc: Scenario, w: torch.Tensor) -> torch.Tensor:
    """The search's parametrisation (R, H, 3) -> bias sequences in the threat set (differentiable):
    b_t = β·tanh(w_t) without memory; b_0 = β·tanh(w_0), b_t = clamp(b_{t-1} + ρ·tanh(w_t), ±β)
    with a rate cap."""
    if not sc.bias_memory:
        return sc.beta * torch.tanh(w)
    b = [sc.beta * torch.tanh(w[:, 0])]
    for k in range(1, w.shape[1]):
        b.append(torch.clamp(b[-1] + sc.bias_rate * torch.tanh(w[:, k]), -sc.beta, sc.beta))
    return torch.stack(b, 1)


def within_threat(sc: Scenario, biases: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """(rows,) whether each bias sequence (rows, H, 3) lies in the threat set (up to tol)."""
    ok = np.all(np.abs(biases) <= sc.beta + tol, axis=(1, 2))
    if sc.bias_rate is not None and biases.shape[1] > 1:
        ok &= np.all(np.abs(np.diff(biases, axis=1)) <= sc.bias_rate + tol, axis=(1, 2))
    return ok

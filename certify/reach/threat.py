"""The threat set of a verification scenario, in one place for the verifier, the sampler and the
counterexample search: b_t = m_t + e_t, where ||m_t||∞ <= β at every step and, when the scenario
has a rate cap ρ, ||m_t - m_{t-1}||∞ <= ρ (ρ = 0: one constant bias for the episode, the fixed
spoofing attack; the dynamic attack's caps are Euclidean, so they imply these per-coordinate ones
with ρ = r_max·dt; ρ >= 2β: no constraint beyond the box, every sequence), and e_t is a wander of
||e_t||∞ <= w, free at every step (w = 0 by default: b = m). The wander is what a rate cap cannot
say: a constant bias plus the receiver's noise (w = kσ), or a bias kept within D of its value at
reset (w = D: the part of a spoofer's drift the monitor's GNSS checks do not see, docs/MONITOR.md).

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


def fresh_offset(sc: Scenario, like, carried: bool) -> Interval:
    """The part of this step's offset that is not in the state, as a box (B, 3) shaped like
    `like`, to be lifted onto fresh symbols: the wander [-w, w] when the memory part is carried,
    else the whole offset's [-(β + w), β + w] (a superset of the threat: every sequence)."""
    r = sc.wander if carried else sc.beta + sc.wander
    return Interval(np.full(like.lo.shape, -r), np.full(like.lo.shape, r))


def next_bias(sc: Scenario, bias):
    """The memory part (the wander is not carried): m_{t+1} = m_t + u, ||u||∞ <= ρ, within
    [-β, β]: an element whose range grows beyond twice
    the box is replaced by its range there, on a fresh symbol (Aff.intersect; sound either way:
    below that, b_t + u over-approximates the clipped walk, and a dependency kept is worth more
    than a slightly narrower range)."""
    if sc.bias_rate == 0:
        return bias
    u = Interval(np.full(bias.c.shape, -sc.bias_rate), np.full(bias.c.shape, sc.bias_rate))
    return (bias + bias.lift(u)).intersect(-sc.beta, sc.beta, wider=2.0)


def sample_biases(sc: Scenario, rng: np.random.Generator, rows: int, corners: float = 0.5) -> np.ndarray:
    """(rows, H, 3) bias sequences in the threat set: a fraction `corners` bang-bang (each
    coordinate of m_0, of every change and of every wander, at its bound), the rest uniform; with
    a rate cap, m_t = clip(m_{t-1} + u_t, ±β), u_t in [-ρ, ρ]³ (clip is 1-Lipschitz: the cap
    holds); b_t = m_t + e_t, e_t in [-w, w]³."""
    H = sc.horizon
    n_c = int(corners * rows)

    def draw(scale: float, shape: tuple) -> np.ndarray:
        x = rng.uniform(-scale, scale, shape)
        x[:n_c] = scale * rng.choice([-1.0, 1.0], size=(n_c,) + shape[1:])
        return x

    if not sc.bias_memory:
        b = draw(sc.beta, (rows, H, 3))
    else:
        b = np.empty((rows, H, 3))
        b[:, 0] = draw(sc.beta, (rows, 3))
        u = draw(sc.bias_rate, (rows, H, 3))
        for k in range(1, H):
            b[:, k] = np.clip(b[:, k - 1] + u[:, k], -sc.beta, sc.beta)
    if sc.wander > 0:
        b = b + draw(sc.wander, (rows, H, 3))
    return b


def bias_channels(sc: Scenario) -> int:
    """The search's parameters per step: 3 (the bias, or its memory part), 6 with a wander."""
    return 6 if sc.wander > 0 else 3


def torch_biases(sc: Scenario, w: torch.Tensor) -> torch.Tensor:
    """The search's parametrisation (R, H, bias_channels(sc)) -> bias sequences (R, H, 3) in the
    threat set (differentiable): m_t = β·tanh(w_t) without memory; m_0 = β·tanh(w_0),
    m_t = clamp(m_{t-1} + ρ·tanh(w_t), ±β) with a rate cap; plus e_t = w·tanh(w_t[3:]) with a
    wander."""
    v = w[..., :3]
    if not sc.bias_memory:
        b = sc.beta * torch.tanh(v)
    else:
        m = [sc.beta * torch.tanh(v[:, 0])]
        for k in range(1, v.shape[1]):
            m.append(torch.clamp(m[-1] + sc.bias_rate * torch.tanh(v[:, k]), -sc.beta, sc.beta))
        b = torch.stack(m, 1)
    return b + sc.wander * torch.tanh(w[..., 3:]) if sc.wander > 0 else b


def within_threat(sc: Scenario, biases: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """(rows,) whether each bias sequence (rows, H, 3) lies in the threat set (up to tol): whether
    some memory part m exists with |b_t - m_t| <= w. Exact, per coordinate by the interval of the
    m_t the constraints up to t allow: F_0 = [b_0 - w, b_0 + w] ∩ [-β, β], F_t = (F_(t-1) ⊕
    [-ρ, ρ]) ∩ [b_t - w, b_t + w] ∩ [-β, β] (one interval each: intervals stay intervals under
    both); the sequence is in the set iff no F_t is empty. O(rows·H)."""
    b = np.asarray(biases, dtype=np.float64)
    w, beta = sc.wander + tol, sc.beta + tol
    if not sc.bias_memory:
        return np.all(np.abs(b) <= beta + sc.wander, axis=(1, 2))
    rate = sc.bias_rate + tol
    lo = np.maximum(b[:, 0] - w, -beta)
    hi = np.minimum(b[:, 0] + w, beta)
    ok = np.all(lo <= hi, axis=1)
    for k in range(1, b.shape[1]):
        lo = np.maximum(np.maximum(lo - rate, b[:, k] - w), -beta)
        hi = np.minimum(np.minimum(hi + rate, b[:, k] + w), beta)
        ok &= np.all(lo <= hi, axis=1)
    return ok

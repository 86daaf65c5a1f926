"""Theorem 1 (eq. 33), checked on exactly solved tabular MDPs.

Stage k is an MDP M_k (the attack level changes its rewards and, optionally, its transitions);
π*_k is optimal for M_k with exact Q*_k. TD^{π}(ε) is the law of δ = R_ε(s,a) + γ V_π(s') - Q_π(s,a)
under π's discounted occupancy in M_ε, with π's own critic. As written:
    E[TD^{π*_{k+1}}(ε_{k+1})] - E[TD^{π*_k}(ε_{k+1})] <= m W1(TD^{π*_{k+1}}(ε_{k+1}), TD^{π*_k}(ε_k)),
    m = L_V L_T (1 + γ), L_T = 1 as in the proof.
With deterministic transitions both TD laws on the right are the point mass at 0 (exact critics
have zero TD error on their own MDP), so the right side is 0, while the left side is the Bellman
residual of Q*_k on M_{k+1}: any reward drop violates it. Repaired, exactly:
    |E[TD^{π*_{k+1}}(ε_{k+1})] - E[TD^{π*_k}(ε_{k+1})]| <= ||R_{k+1} - R_k||_∞ + γ max_{s,a} |(P_{k+1} - P_k) V*_k|(s,a).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import strategies as st

from certify.stats.wasserstein import w1

from .finite_mdp import FiniteMDP, ObservedPolicy, lipschitz_on_positions, td_distribution
from .sides import Sides
from .strategies import finite_mdps

STATEMENT = "E[TD^{π*_{k+1}}(ε_{k+1}) - TD^{π*_k}(ε_{k+1})] <= L_V L_T (1+γ) W1(TD^{π*_{k+1}}(ε_{k+1}), TD^{π*_k}(ε_k))"
REPAIRED = "|E TD^{π*_{k+1}}(ε_{k+1}) - E TD^{π*_k}(ε_{k+1})| <= ||ΔR||_∞ + γ max |ΔP V*_k|"


def optimal(mdp: FiniteMDP) -> tuple[np.ndarray, np.ndarray]:
    """Exact policy iteration: (π*, Q*)."""
    S, A = mdp.R.shape
    pi = np.zeros(S, dtype=np.int64)
    for _ in range(200):
        P_pi = mdp.P[np.arange(S), pi]
        V = np.linalg.solve(np.eye(S) - mdp.gamma * P_pi, mdp.R[np.arange(S), pi])
        Q = mdp.R + mdp.gamma * mdp.P @ V
        new = np.argmax(Q + 1e-12 * (np.arange(A) == pi[:, None]), axis=1)  # keep ties stable
        if np.array_equal(new, pi):
            return pi, Q
        pi = new
    return pi, Q


def _clean(pi: np.ndarray, S: int) -> ObservedPolicy:
    return ObservedPolicy(pi=pi, omega=np.eye(S))


def _td(mdp: FiniteMDP, pi: np.ndarray, Q: np.ndarray):
    return td_distribution(mdp, _clean(pi, mdp.S), Q)


def _mean(v, w) -> float:
    return float(np.sum(v * w) / np.sum(w))


def sides(mk: FiniteMDP, mk1: FiniteMDP) -> tuple[Sides, Sides]:
    pi_k, Q_k = optimal(mk)
    pi_k1, Q_k1 = optimal(mk1)
    a_v, a_w = _td(mk1, pi_k1, Q_k1)  # TD^{π*_{k+1}}(ε_{k+1})
    b_v, b_w = _td(mk1, pi_k, Q_k)  # TD^{π*_k}(ε_{k+1})
    c_v, c_w = _td(mk, pi_k, Q_k)  # TD^{π*_k}(ε_k)
    lhs = _mean(a_v, a_w) - _mean(b_v, b_w)
    V_k1 = Q_k1[np.arange(mk1.S), pi_k1]
    m = lipschitz_on_positions(V_k1, mk1.positions) * 1.0 * (1 + mk1.gamma)
    written = Sides(lhs, m * w1(a_v, c_v, a_w, c_w))
    V_k = Q_k[np.arange(mk.S), pi_k]
    slack = float(np.max(np.abs(mk1.R - mk.R))) + mk1.gamma * float(np.max(np.abs((mk1.P - mk.P) @ V_k)))
    return written, Sides(abs(lhs), slack)


@st.composite
def stage_pairs(draw):
    mk = draw(finite_mdps())
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    drop = np.round(rng.uniform(0, draw(st.sampled_from([0.0, 0.2, 1.0])), mk.R.shape), 2)  # Assumption 1
    P = mk.P
    if draw(st.booleans()):
        mix = draw(st.sampled_from([0.1, 0.5]))
        P = (1 - mix) * P + mix * rng.dirichlet(np.ones(mk.S), size=P.shape[:2])
    return {"mk": mk, "mk1": replace(mk, R=mk.R - drop, P=P)}


def as_written(mk: FiniteMDP, mk1: FiniteMDP) -> Sides:
    return sides(mk, mk1)[0]


def repaired(mk: FiniteMDP, mk1: FiniteMDP) -> Sides:
    return sides(mk, mk1)[1]


written_inputs = stage_pairs
repaired_inputs = stage_pairs


def describe(ex: dict) -> str:
    mk, mk1 = ex["mk"], ex["mk1"]
    det = bool(np.all((mk.P == 0) | (mk.P == 1)))
    return (f"{mk.S} states, {mk.R.shape[1]} actions, γ={mk.gamma}, deterministic={det}; R_k={np.round(mk.R, 2).tolist()}, "
            f"R_k+1={np.round(mk1.R, 2).tolist()}")  # fmt: skip

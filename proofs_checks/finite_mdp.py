"""Small tabular MDPs with observation perturbations, solved exactly.

True state s, observation o ~ Ω(s, ·) on the same finite set (the attack; Ω = I is clean), a
deterministic policy a = π(o), next state s' ~ P(s, a, ·), reward R(s, a) from the TRUE state.
States sit at `positions` on the line (the metric d). Everything is exact linear algebra:
values, expected returns, and the discounted distribution of TD errors δ = R(s,a) +
γ Q(o', π(o')) - Q(o, a) under any critic Q (a table over observations and actions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FiniteMDP:
    P: np.ndarray  # (S, A, S)
    R: np.ndarray  # (S, A)
    gamma: float
    mu0: np.ndarray  # (S,)
    positions: np.ndarray  # (S,)

    @property
    def S(self) -> int:
        return self.R.shape[0]


@dataclass(frozen=True)
class ObservedPolicy:
    pi: np.ndarray  # (S,) action per observation
    omega: np.ndarray  # (S, S) observation kernel Ω(s, o)


def chain(mdp: FiniteMDP, pol: ObservedPolicy) -> tuple[np.ndarray, np.ndarray]:
    """Markov chain on true states: P_π(s, s') and r_π(s)."""
    A = mdp.R.shape[1]
    act = np.eye(A)[pol.pi]  # (O, A)
    sa = pol.omega @ act  # (S, A): probability of each action in true state s
    P_pi = np.einsum("sa,sat->st", sa, mdp.P)
    r_pi = np.sum(sa * mdp.R, axis=1)
    return P_pi, r_pi


def state_values(mdp: FiniteMDP, pol: ObservedPolicy) -> np.ndarray:
    P_pi, r_pi = chain(mdp, pol)
    return np.linalg.solve(np.eye(mdp.S) - mdp.gamma * P_pi, r_pi)


def expected_return(mdp: FiniteMDP, pol: ObservedPolicy) -> float:
    return float(mdp.mu0 @ state_values(mdp, pol))


def q_table(mdp: FiniteMDP, pol: ObservedPolicy) -> np.ndarray:
    """Q^π(s, a) = R(s, a) + γ Σ P(s, a, s') V^π(s') for the (attacked) policy, on true states."""
    V = state_values(mdp, pol)
    return mdp.R + mdp.gamma * mdp.P @ V


def occupancy(mdp: FiniteMDP, pol: ObservedPolicy) -> np.ndarray:
    """Normalised discounted state occupancy (1-γ) μ0ᵀ (I - γ P_π)^{-1}."""
    P_pi, _ = chain(mdp, pol)
    return (1 - mdp.gamma) * np.linalg.solve((np.eye(mdp.S) - mdp.gamma * P_pi).T, mdp.mu0)


def td_distribution(mdp: FiniteMDP, pol: ObservedPolicy, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Atoms and weights of δ = R(s,a) + γ Q(o', π(o')) - Q(o, a) under the occupancy of (s, o)."""
    d = occupancy(mdp, pol)
    V = Q[np.arange(mdp.S), pol.pi]  # V(o) = Q(o, π(o))
    vals, wts = [], []
    for s in range(mdp.S):
        for o in range(mdp.S):
            w_so = d[s] * pol.omega[s, o]
            if w_so == 0:
                continue
            a = pol.pi[o]
            for s2 in range(mdp.S):
                for o2 in range(mdp.S):
                    w = w_so * mdp.P[s, a, s2] * pol.omega[s2, o2]
                    if w > 0:
                        vals.append(mdp.R[s, a] + mdp.gamma * V[o2] - Q[o, a])
                        wts.append(w)
    return np.array(vals), np.array(wts)


def lipschitz_on_positions(values: np.ndarray, positions: np.ndarray) -> float:
    """max |f(i) - f(j)| / |x_i - x_j| over pairs: the exact constant of f on the finite set (per column)."""
    v = np.asarray(values, dtype=np.float64).reshape(len(positions), -1)
    best = 0.0
    for i in range(len(positions)):
        for j in range(i + 1, len(positions)):
            best = max(best, float(np.max(np.abs(v[i] - v[j]))) / abs(positions[i] - positions[j]))
    return best

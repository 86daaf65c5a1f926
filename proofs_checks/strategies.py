"""Hypothesis strategies for the checks: small, composable pieces."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from .finite_mdp import FiniteMDP, ObservedPolicy
from .objects import LipFn

coords = st.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False).map(lambda v: round(v, 2))
slopes = st.floats(-3.0, 3.0, allow_nan=False).map(lambda v: round(v, 2))


def samples(min_size: int = 1, max_size: int = 12):
    return st.lists(coords, min_size=min_size, max_size=max_size).map(np.array)


@st.composite
def lip_fns(draw, max_pieces: int = 3) -> LipFn:
    k = draw(st.integers(0, max_pieces))
    pieces = tuple((draw(st.sampled_from(["abs", "relu", "sin"])), draw(slopes), draw(coords)) for _ in range(k))
    return LipFn(pieces, draw(coords))


@st.composite
def finite_mdps(draw, max_states: int = 4, max_actions: int = 2) -> FiniteMDP:
    S = draw(st.integers(1, max_states))
    A = draw(st.integers(1, max_actions))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S) * draw(st.sampled_from([0.3, 1.0, 5.0])), size=(S, A))
    if draw(st.booleans()):  # deterministic transitions
        P = np.eye(S)[rng.integers(0, S, (S, A))]
    R = np.round(rng.uniform(-1, 1, (S, A)), 2)
    mu0 = rng.dirichlet(np.ones(S))
    gamma = draw(st.sampled_from([0.5, 0.9]))
    pos = np.round(np.cumsum(rng.uniform(0.5, 1.5, S)), 2)  # well separated: moderate Lipschitz constants
    return FiniteMDP(P=P, R=R, gamma=gamma, mu0=mu0, positions=pos)


@st.composite
def observed_policies(draw, mdp: FiniteMDP) -> ObservedPolicy:
    """A deterministic policy on observations = states, and an observation kernel (the attack)."""
    S, A = mdp.R.shape
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    pi = rng.integers(0, A, S)
    strength = draw(st.sampled_from([0.0, 0.3, 1.0]))
    omega = (1 - strength) * np.eye(S) + strength * rng.dirichlet(np.ones(S), size=S)
    return ObservedPolicy(pi=pi, omega=omega)


@st.composite
def decoy_attacks(draw):
    """An MDP with an unreachable, zero-reward absorbing "decoy" state, and an attack that
    reports the decoy instead of the true state with probability p. The clean policy acts well
    on real states and badly on the decoy; the critic's values at the decoy are exact (zero), so
    the TD law barely moves while the return does. Returns (mdp, pi, omega)."""
    S = draw(st.integers(2, 3))
    A = 2
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    decoy = S - 1
    P = np.zeros((S, A, S))
    for s in range(S - 1):
        P[s] = rng.dirichlet(np.ones(S - 1), size=A) @ np.eye(S)[: S - 1] if S > 2 else np.eye(S)[0]
    P[decoy, :, decoy] = 1.0
    R = np.zeros((S, A))
    R[: S - 1, 0] = np.round(rng.uniform(0.2, 1.0, S - 1), 2)  # action 0 is good on real states
    mu0 = np.zeros(S)
    mu0[: S - 1] = rng.dirichlet(np.ones(S - 1))
    gamma = draw(st.sampled_from([0.5, 0.9]))
    pos = np.round(np.cumsum(rng.uniform(0.5, 1.5, S)), 2)
    pi = np.zeros(S, dtype=np.int64)
    pi[decoy] = 1
    p = draw(st.sampled_from([0.5, 1.0]))
    omega = np.eye(S)
    omega[: S - 1] = (1 - p) * np.eye(S)[: S - 1]
    omega[: S - 1, decoy] = p
    return FiniteMDP(P=P, R=R, gamma=gamma, mu0=mu0, positions=pos), pi, omega

"""Theorem 2, checked on exactly solved tabular MDPs with observation perturbations.

eq. 41, distribution-shift part (the step the proof builds on Lemmas 1 and 3):
    |E G(π under A) - E G(π under K)| <= C0 W1(TD(A), TD(K)),  C0 = L_r/(1-γ) + L_Q γ/(1-γ)
(infinite horizon), TD with the policy's critic Q_K = Q^π of the clean condition, on the
observations the policy saw. The Rademacher and concentration terms concern sampling and vanish
for exact laws, so this is the statement's exact content. It fails when the attack leaves the TD
law unchanged but moves the return: the critic is only pinned down on the clean support.
eq. 42: |E G(stage K) - E G(stage 1)| <= C0 Σ_k W1(TD(stage k+1), TD(stage k)), a chain of the same.
Repaired (exact, no Lipschitz constant): the telescoping identity
    E G = E V(o_0) + (1/(1-γ)) E_ρ δ  ⇒  |ΔE G| <= |ΔE V(o_0)| + (1/(1-γ)) |ΔE_ρ δ| <= ... + (1/(1-γ)) W1,
and summed over stages for eq. 42.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from certify.stats.wasserstein import w1

from .finite_mdp import FiniteMDP, ObservedPolicy, expected_return, lipschitz_on_positions, q_table, td_distribution
from .sides import Sides
from .strategies import decoy_attacks, finite_mdps, observed_policies

STATEMENT_41 = "|E G(π under A) - E G(π under K)| <= C0 W1(TD(A), TD(K)), C0 = L_r Σγ^t + L_Q Σ_{t>=1} γ^t"
REPAIRED_41 = "|ΔE G| <= |ΔE V(o_0)| + (1/(1-γ)) W1(ρ_A, ρ_K) (TD telescoping, exact)"
STATEMENT_42 = "|E G(stage K) - E G(stage 1)| <= C0 Σ_k W1(TD(stage k+1), TD(stage k))"
REPAIRED_42 = "|E G(stage K) - E G(stage 1)| <= Σ_k [|ΔE V(o_0)|_k + (1/(1-γ)) W1(ρ_{k+1}, ρ_k)]"


def _pieces(mdp: FiniteMDP, pol: ObservedPolicy, Q: np.ndarray):
    v, w = td_distribution(mdp, pol, Q)
    V = Q[np.arange(mdp.S), pol.pi]
    ev0 = float(mdp.mu0 @ pol.omega @ V)
    return expected_return(mdp, pol), v, w, ev0


def critic(mdp: FiniteMDP, pi: np.ndarray) -> np.ndarray:
    return q_table(mdp, ObservedPolicy(pi=pi, omega=np.eye(mdp.S)))


def c0(mdp: FiniteMDP, Q: np.ndarray) -> float:
    g = mdp.gamma
    return lipschitz_on_positions(mdp.R, mdp.positions) / (1 - g) + lipschitz_on_positions(Q, mdp.positions) * g / (
        1 - g
    )


def sides_41(mdp: FiniteMDP, clean: ObservedPolicy, attacked: ObservedPolicy) -> tuple[Sides, Sides]:
    Q = critic(mdp, clean.pi)
    gk, vk, wk, v0k = _pieces(mdp, clean, Q)
    ga, va, wa, v0a = _pieces(mdp, attacked, Q)
    gap = abs(ga - gk)
    written = Sides(gap, c0(mdp, Q) * w1(va, vk, wa, wk))
    repaired = Sides(gap, abs(v0a - v0k) + w1(va, vk, wa, wk) / (1 - mdp.gamma))
    return written, repaired


def sides_42(mdp: FiniteMDP, stages: list[ObservedPolicy]) -> tuple[Sides, Sides]:
    Q = critic(mdp, stages[0].pi)
    parts = [_pieces(mdp, s, Q) for s in stages]
    gap = abs(parts[-1][0] - parts[0][0])
    betas = [w1(b[1], a[1], b[2], a[2]) for a, b in zip(parts[:-1], parts[1:], strict=True)]
    written = Sides(gap, c0(mdp, Q) * sum(betas))
    rep = sum(
        abs(b[3] - a[3]) + beta / (1 - mdp.gamma) for a, b, beta in zip(parts[:-1], parts[1:], betas, strict=True)
    )
    return written, Sides(gap, rep)


@st.composite
def random_attacks(draw):
    mdp = draw(finite_mdps())
    attacked = draw(observed_policies(mdp))
    return {"mdp": mdp, "clean": ObservedPolicy(pi=attacked.pi, omega=np.eye(mdp.S)), "attacked": attacked}


@st.composite
def decoys(draw):
    mdp, pi, omega = draw(decoy_attacks())
    return {
        "mdp": mdp,
        "clean": ObservedPolicy(pi=pi, omega=np.eye(mdp.S)),
        "attacked": ObservedPolicy(pi=pi, omega=omega),
    }


def attack_inputs():
    """Random tabular MDPs and attacks, and the decoy-observation family (strategies.decoy_attacks)."""
    return st.one_of(random_attacks(), decoys())


@st.composite
def stage_inputs(draw):
    """Stage 1 is the clean condition, stage 2 an attack (so K = 2 is eq. 41 itself), then more."""
    first = draw(attack_inputs())
    mdp = first["mdp"]
    stages = [first["clean"], first["attacked"]]
    for _ in range(draw(st.integers(0, 2))):
        stages.append(ObservedPolicy(pi=first["clean"].pi, omega=draw(observed_policies(mdp)).omega))
    return {"mdp": mdp, "stages": stages}


def as_written_41(mdp, clean, attacked) -> Sides:
    return sides_41(mdp, clean, attacked)[0]


def repaired_41(mdp, clean, attacked) -> Sides:
    return sides_41(mdp, clean, attacked)[1]


def as_written_42(mdp, stages) -> Sides:
    return sides_42(mdp, stages)[0]


def repaired_42(mdp, stages) -> Sides:
    return sides_42(mdp, stages)[1]


def describe_41(ex: dict) -> str:
    m = ex["mdp"]
    return (f"{m.S} states at {m.positions.tolist()}, {m.R.shape[1]} actions, γ={m.gamma}, R={np.round(m.R, 2).tolist()}, "
            f"π={ex['clean'].pi.tolist()}, attack Ω={np.round(ex['attacked'].omega, 2).tolist()}")  # fmt: skip


def describe_42(ex: dict) -> str:
    m = ex["mdp"]
    return f"{m.S} states, γ={m.gamma}, {len(ex['stages'])} stages, π={ex['stages'][0].pi.tolist()}"

"""The report as a typed document: what report.json holds (format certify-rl/report, version 1).

Certificates are `certify.bounds.certificate.Certificate` objects until the report is written; every
other section is the plain JSON of the stage that computed it (named below). Readers of a written
report get the dict `Report.to_dict()` made, and find terms by `TermId` (certificate.term_value).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from certify.bounds.certificate import Certificate

FORMAT, VERSION = "certify-rl/report", 1


@dataclass
class Report:
    created: str  # UTC, ISO 8601
    machine: str
    policy: str
    policy_meta: dict  # algorithm, variant, alpha, seed, command, stage_eps of the certified policy
    attacker: str  # the nominal DDPG of the transfer PGD
    spoof_mode: str
    reference_condition: str  # the threat spec of K
    density: int
    episodes: int  # TD episodes per condition
    gamma: float
    horizon: int
    delta: float
    td_form: str
    telescoping_identity_max_error: float
    lipschitz: dict  # network -> bracket name -> {value, kind, method, detail}
    lipschitz_reward: dict
    lipschitz_transition_L_T: dict
    local_bounds_auto_lirpa: dict
    rademacher: dict
    return_range: dict
    population: dict  # condition -> population summary (certify.report.sections.population_summary)
    smoothing: list  # one row per (threat, budget) with its terms (certify.report.sections.smoothing_terms)
    union_bound: dict
    beta_sum: float | None
    stage_log: list | None
    forgetting: dict  # condition spec -> f^ε
    outcomes: dict  # condition spec -> success, conflict steps, discounted return (± sem), steps
    certificates: list[Certificate]
    attack_suite: dict | None = None  # certify.report.suite.attack_suite (None: no suite run)
    theory_ledger: list | None = None  # proofs_checks.ledger.run_ledger
    wall_s: float | None = None
    figures: dict = field(default_factory=dict)  # figure name -> path relative to the report
    # pgd:ε condition -> the total ℓ2 its perturbations may spend over an episode, in the policy's
    # normalised units (the obs smoothing budget's units): certify.report.sections.pgd_total_l2
    pgd_total_l2: dict = field(default_factory=dict)
    # does the policy use its observation? agents.action_spread.diagnose on the clean env (estimate)
    action_diagnostics: dict | None = None

    def certificate(self, attack: str) -> Certificate:
        """The certificate of the attack with this threat spec (KeyError if the report has none)."""
        for c in self.certificates:
            if c.attack == attack:
                return c
        raise KeyError(f"no certificate for {attack!r}; the report has {[c.attack for c in self.certificates]}")

    def to_dict(self) -> dict:
        """report.json's content: format and version first, then every section in field order."""
        out: dict = {"format": FORMAT, "version": VERSION}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = [c.to_dict() for c in v] if f.name == "certificates" else v
        return out

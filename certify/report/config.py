"""The report's configuration and defaults: what `certify report` runs, with which budgets."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from certify.attacks.threats import Threat, kinds

from .suite import DEFAULT_BUDGETS as SUITE_BUDGETS

POP_SEED_OFFSET = 3_000_017  # the return-only population episodes never share a seed with the TD episodes
DEFAULT_SMOOTHING = {"gnss": [0.25, 0.5, 1.0], "obs": [1.0, 4.0]}

SPOOF_MODES = {True: "faithful (the flow field runs on the spoofed position, as a spoofed receiver gives it)",
               False: "observation-only (the flow field uses the true position; spoofing moves only the observation)"}
DEFAULT_ATTACKS = "fixed:0.25,fixed:0.5,fixed:1,fixed:2,dynamic,pgd:1,pgd:2,pgd:3,pgd:4,pgd:5"


@dataclass
class ReportConfig:
    policy: Path
    attacker: Path
    attacks: list[Threat]
    episodes: int
    out: Path
    seed: int = 0
    delta: float = 0.05
    density: int = 4
    faithful: bool = True  # GNSS spoofing moves the flow field's position too (spoof_planner)
    noise_policies: int = 8
    noise_scale: float = 0.01
    lipsdp: bool = True
    progress: bool = True
    ledger_examples: int = 100
    population_episodes: int = 2000  # return-only episodes per condition for the population bounds
    bootstrap_resamples: int = 1000  # episode-level bootstrap of delta_A
    smoothing_budgets: dict | None = None  # threat -> budgets; None: DEFAULT_SMOOTHING, {}: none
    smoothing_episodes: int = 4000
    threats: tuple[str, ...] = field(default_factory=lambda: kinds(suite_default=True))  # the attack suite (certify.report.suite); () skips it
    threat_budgets: tuple[float, ...] = SUITE_BUDGETS
    adversary_cache: Path | None = None  # where learned threats are cached (needed when one is named)
    suite_population_episodes: int = 500  # population episodes of a suite condition (white-box: costly)
    # of a searched condition (fixed-search flies 54 candidate biases per episode, varying-search 102): its bound is
    # wider for it, and says so through its n
    search_population_episodes: int = 100


def stage_checkpoints(policy: Path) -> list[Path]:
    """Stage checkpoints of a curriculum run: stages/stage_NN.safetensors or stage_NN.safetensors
    beside the policy (its folder)."""
    folder = Path(policy) if Path(policy).is_dir() else Path(policy).parent
    return sorted(folder.glob("stages/stage_*.safetensors")) or sorted(folder.glob("stage_*.safetensors"))

"""CurAd's hyperparameters (agents.curad: Algorithm 3) in one dataclass, its presets, and the
stage schedule ε0, ε0 + Δε, ..., ε_max they define."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DATA_FLOWS = ("online", "offline")


@dataclass
class CurAdConfig:
    data_flow: str = "online"  # Algorithm 3 as written; "offline": collect-then-update per stage
    explore_episodes: int = 16  # N_explore: the run's first episodes take uniform random actions (online)
    update_every: int = 800  # env steps (summed over the envs) between update rounds (online)
    learning_starts: int = 2_000  # D_adv size before the first update round (online)
    buffer_size: int = 200_000  # D_adv capacity, kept across stages (online)
    eval_episodes: int = 20  # per stage: the deterministic agent's clean return and action spread
    # the critic the agent and adversary step on: "adapted" (Algorithm 3: the W1-adapted critic) or
    # "source" (the stabilised variant: the expert's critic, frozen; the W1 loss still adapts the
    # critic, whose TD errors give β_k and the certificate)
    player_critic: str = "adapted"
    eps0: float = 2.0
    deps: float = 0.25
    eps_max: float = 4.0
    stop_threshold: float = 0.0  # stop early when β_k < threshold (0: run every stage)
    steps_per_stage: int = 8_000  # env steps collected per stage (summed over the envs)
    updates_per_stage: int = 1_000
    num_envs: int = 16
    batch_size: int = 256
    exploration_noise: float = 0.1
    pgd_steps: int = 10
    critic_lr: float = 1e-4
    actor_lr: float = 1e-4
    sgld_psi: float = 1e-2
    average_beta: float = 0.5
    bellman_weight: float = 0.0  # optional MSE-to-target term beside the W1 loss (paper: 0)
    critic_grad_clip: float = 10.0  # gradient-norm clip of the critic's W1 step (the AR learner's grad_clip)
    # of the agent's and the adversary's steps; 0 = none: the shipped CurAd policy was trained so
    # (the action-robust source policy clips both at 10), and the default keeps it reproducible
    player_grad_clip: float = 0.0
    # Algorithm 3 where the shipped CurAd reads it otherwise (docs/TRAINING.md, "Algorithm 3, line by
    # line"); the defaults are the shipped policy's, the alternatives the paper's text:
    td_form: str = "signed"  # "squared": Algorithm 2's (δ²/σ², σ² the batch's variance) and the loss's 1/N
    expert_td: str = "snapshot"  # "trained-eps1": TD_exp = the trained critic's TD errors at PGD ε = 1.0 (ll. 1404-1406)
    player_action: str = "policy"  # "sampled": B.8's ∇_a Q(Φ, a) at the minibatch's action a
    stage_rule: str = "through"  # "below": `while ε < ε_max` (ε_max itself is not a stage)
    seed: int = 0


# each reading of Algorithm 3 the config can take: the shipped one first, the paper's text second
ALGORITHM3_CHOICES = {"td_form": ("signed", "squared"), "expert_td": ("snapshot", "trained-eps1"),
                      "player_action": ("policy", "sampled"), "stage_rule": ("through", "below")}  # fmt: skip
AS_WRITTEN = {k: v[1] for k, v in ALGORITHM3_CHOICES.items()}  # `certify train curad --as-written`

CURAD_PRESETS = {
    "smoke": dict(eps0=2.0, deps=1.0, eps_max=3.0, steps_per_stage=1_024, updates_per_stage=40, num_envs=8,
                  batch_size=128, update_every=256, learning_starts=256, explore_episodes=4, buffer_size=20_000,
                  eval_episodes=4),  # fmt: skip
    "quick": dict(steps_per_stage=16_000, updates_per_stage=1_500, num_envs=16),
    "paper": dict(steps_per_stage=40_000, updates_per_stage=5_000, num_envs=16),
}


def rounds_per_stage(cfg: CurAdConfig) -> tuple[int, int]:
    """(update rounds per stage, minibatches per round K_t) of the online data flow."""
    rounds = max(1, cfg.steps_per_stage // cfg.update_every)
    return rounds, max(1, int(np.ceil(cfg.updates_per_stage / rounds)))


def stage_schedule(cfg: CurAdConfig) -> list[float]:
    if cfg.data_flow not in DATA_FLOWS:
        raise ValueError(f"data_flow must be one of {', '.join(DATA_FLOWS)}, got {cfg.data_flow!r}")
    if cfg.player_critic not in ("adapted", "source"):
        raise ValueError(f"player_critic must be adapted or source, got {cfg.player_critic!r}")
    for key, allowed in ALGORITHM3_CHOICES.items():
        if getattr(cfg, key) not in allowed:
            raise ValueError(f"{key} must be one of {', '.join(allowed)}, got {getattr(cfg, key)!r}")
    if cfg.data_flow == "online" and (cfg.update_every < cfg.num_envs or cfg.explore_episodes < 0):
        raise ValueError("online CurAd needs update_every >= num_envs and explore_episodes >= 0")
    if cfg.deps <= 0 or cfg.eps0 < 0 or cfg.eps_max < cfg.eps0:
        raise ValueError("CurAd needs deps > 0 and 0 <= eps0 <= eps_max")
    n = int(np.floor((cfg.eps_max - cfg.eps0) / cfg.deps + 1e-9)) + 1
    eps = [round(cfg.eps0 + k * cfg.deps, 10) for k in range(n)]
    if cfg.stage_rule == "below":  # `while ε < ε_max`: a stage at ε_max itself is not run
        eps = [e for e in eps if e < cfg.eps_max - 1e-9] or eps[:1]
    return eps


def resumed_config(saved, want: dict) -> tuple:
    """(the saved run's config as the resumed run compares it, the ε_max it is extended from or
    None). A field added to CurAdConfig after the run was saved reads as its default (the run had
    its default's behaviour); a config equal but for a larger ε_max continues the saved run's
    curriculum: its schedule is a prefix of the new one and nothing else reads ε_max, so going on
    through the new stages equals an uninterrupted run to the larger ε_max."""
    import json
    from dataclasses import asdict

    if not isinstance(saved, dict):
        return saved, None
    defaults = json.loads(json.dumps(asdict(CurAdConfig())))
    saved = {**{k: defaults[k] for k in want.keys() - saved.keys() if k in defaults}, **saved}
    if saved.keys() != want.keys() or any(saved[k] != want[k] for k in want if k != "eps_max"):
        return saved, None
    old = saved["eps_max"]
    if isinstance(old, (int, float)) and want["eps_max"] > old:
        return want, float(old)
    return saved, None

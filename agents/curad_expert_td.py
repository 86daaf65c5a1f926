"""Where CurAd's expert TD errors come from (Algorithm 3, ll. 1386 and 1404-1406), in either reading.

- `snapshot` (the shipped CurAd): the stage-start networks' TD errors on an independent minibatch
  of D_adv seen clean, drawn afresh for every minibatch;
- `trained-eps1` (the text): TD_exp ← TD_AR of "the trained critic" at PGD ε = 1.0: at each stage's
  start a pool of the current critic's TD errors (the critic that ended the stage before) on
  steps_per_stage / 4 fresh transitions at ε = 1.0, from which each minibatch draws n.

Both in the run's td_form (signed, or Algorithm 2's squared δ²/σ²).
"""

from __future__ import annotations

import torch

from .td import Expert


def expert_sample(runner, expert: Expert, buf, n: int) -> torch.Tensor:
    """n expert TD errors for one minibatch of `runner` (an agents.curad.CurAd)."""
    if runner.cfg.expert_td == "trained-eps1":
        return runner.expert_pool[torch.as_tensor(runner.rng.integers(0, len(runner.expert_pool), n))]
    exp_t = runner._tensors(buf.transitions(buf.sample_indices(runner.rng, n), clean=True))
    return expert.td(exp_t, squared=runner.cfg.td_form == "squared")


def refresh_expert_pool(runner) -> None:
    """expert_td="trained-eps1": the pool of the stage about to run (module docstring); else nothing."""
    cfg = runner.cfg
    if cfg.expert_td != "trained-eps1":
        return
    L = runner.learner
    adv, _ = runner._collect(1.0, max(cfg.num_envs, cfg.steps_per_stage // 4))
    with torch.no_grad():
        runner.expert_pool = runner._td(L.critic, L.critic_target, L.actor_target, L.adversary_target,
                                        runner._tensors(adv), squared=cfg.td_form == "squared")  # fmt: skip

"""CurAd: curriculum-guided adversarial distributional adaptation (paper Section IV, Algorithm 3).

Start from the α = 0.1 action-robust policy (agent μ, adversary μ̄, shared critic Q). For
ε = ε0, ε0 + Δε, ..., ε_max:
  1. roll out the executed mixture (1-α) μ + α μ̄ (plus exploration noise) on PGD-ε observations
     (the nominal DDPG actor-critic attacks, as in the paper), storing (Φ_adv, a, r, Φ', d);
  2. the stage's expert TD sample TD_exp: the expert critic's TD errors (Algorithm 2) on the
     same transitions seen clean (stage 1: the action-robust critic; later: the previous stage's
     adapted critic, frozen);
  3. K updates: critic loss W1(TD_exp batch, TD of the current critic on adversarial transitions)
     (exact 1-D W1, differentiable); agent and adversary by the NR losses of eq. B.8-B.10 on the
     adversarial observations with preconditioned SGLD and the averaging of eq. B.11-B.12;
     target networks by Polyak averaging;
  4. β_k = W1(TD of the adapted critic at ε_k, TD of the expert at its own stage), the stage-wise
     TD misalignment of Theorem 2; the adapted critic becomes the next stage's expert.
Stop at ε_max, or when β_k falls below `stop_threshold`. Every stage's policy is checkpointed
with its ε and the stage log (ε_k, final W1 loss, β_k, wall time).
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from common.atomic_io import atomic_write_json
from common.progress import progress as progress_bar
from envs import UAVDeconflictionVectorEnv
from envs.rollout import steps

from .action_robust import ActionRobust, ARConfig
from .checkpoint import PolicyBundle, save_policy
from .pgd import PGDObservations
from .replay import ReplayBuffer
from .td import mixture_actor, td_errors
from .w1_loss import w1_torch


@dataclass
class CurAdConfig:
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
    seed: int = 0


CURAD_PRESETS = {
    "smoke": dict(
        eps0=2.0, deps=1.0, eps_max=3.0, steps_per_stage=1_024, updates_per_stage=40, num_envs=8, batch_size=128
    ),
    "quick": dict(steps_per_stage=16_000, updates_per_stage=1_500, num_envs=16),
    "paper": dict(steps_per_stage=40_000, updates_per_stage=5_000, num_envs=16),
}


def stage_schedule(cfg: CurAdConfig) -> list[float]:
    if cfg.deps <= 0 or cfg.eps0 < 0 or cfg.eps_max < cfg.eps0:
        raise ValueError("CurAd needs deps > 0 and 0 <= eps0 <= eps_max")
    n = int(np.floor((cfg.eps_max - cfg.eps0) / cfg.deps + 1e-9)) + 1
    return [round(cfg.eps0 + k * cfg.deps, 10) for k in range(n)]


class CurAd:
    def __init__(
        self, source: PolicyBundle, attacker: PolicyBundle, cfg: CurAdConfig, out_dir: str | Path, command: str = ""
    ):
        if "adversary" not in source.modules:
            raise ValueError("CurAd starts from an action-robust policy (with an adversary); got one without")
        self.cfg, self.out, self.command = cfg, Path(out_dir), command
        self.source, self.attacker = source, attacker
        self.alpha = float(source.meta.get("alpha") or 0.1)
        algo = dict(source.meta.get("algo_config", {}))
        self.gamma = float(algo.get("gamma", 0.99))
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        ar_cfg = ARConfig(alpha=self.alpha, variant="mne", gamma=self.gamma, actor_lr=cfg.actor_lr, critic_lr=cfg.critic_lr,
                          sgld_psi=cfg.sgld_psi, average_beta=cfg.average_beta, hidden=tuple(source.meta["hidden"]),
                          exploration_noise=cfg.exploration_noise, batch_size=cfg.batch_size)  # fmt: skip
        with torch.random.fork_rng():  # initialisation draws from a private, seeded copy of torch's global stream
            torch.manual_seed(cfg.seed)
            self.learner = ActionRobust(source.actor.obs_dim, 3, ar_cfg, self.gen)
            self.torch_global = torch.get_rng_state()
        self.learner.normalizer.load_state_dict(source.normalizer.state_dict())
        self.learner.normalizer.frozen = True  # the expert's statistics define the standardized units
        for name in ("actor", "critic", "adversary"):
            getattr(self.learner, name).load_state_dict(source.modules[name].state_dict())
            getattr(self.learner, f"{name}_target").load_state_dict(source.modules[name].state_dict())
        self.learner.actor_avg.load_state_dict(self.learner.actor.body.state_dict())
        self.learner.adversary_avg.load_state_dict(self.learner.adversary.body.state_dict())
        self.sigma = source.normalizer.std.numpy()
        self.stage_log: list[dict] = []

    def _collect(self, eps: float) -> tuple[dict, dict]:
        """Adversarial transitions at PGD-ε and the same transitions seen clean."""
        cfg = self.cfg
        env = PGDObservations(UAVDeconflictionVectorEnv(cfg.num_envs, config=self.source.env_config),
                              self.attacker.actor, self.attacker.critic, eps, self.sigma, cfg.pgd_steps,
                              seed=int(self.rng.integers(2**31)))  # fmt: skip
        obs, info = env.reset(seed=int(self.rng.integers(2**31)))
        clean = info["clean_obs"]
        adv_buf = ReplayBuffer(cfg.steps_per_stage, obs.shape[1], 3)
        clean_buf = ReplayBuffer(cfg.steps_per_stage, obs.shape[1], 3)
        stream = steps(env, lambda o: self.learner.act(o, explore=True), obs)
        for _, s in zip(range(cfg.steps_per_stage // cfg.num_envs), stream, strict=False):
            keep, nxt_clean = s.stored, s.info["clean_obs"]
            d = s.terminated[keep].astype(np.float32)
            # Algorithm 3 stores (Φ_adv, a, r, Φ', d) with Φ' the next observation, clean
            adv_buf.add(s.obs[keep], s.action[keep], s.reward[keep], nxt_clean[keep], d)
            clean_buf.add(clean[keep], s.action[keep], s.reward[keep], nxt_clean[keep], d)
            clean = nxt_clean
        return adv_buf.arrays(), clean_buf.arrays()

    @staticmethod
    def _tensors(arrs: dict) -> dict[str, torch.Tensor]:
        return {k: torch.as_tensor(v, dtype=torch.float32) for k, v in arrs.items()}

    def _td(self, critic, critic_t, actor_t, adversary_t, batch) -> torch.Tensor:
        return td_errors(critic, critic_t, mixture_actor(actor_t, adversary_t, self.alpha), batch, self.gamma)

    def _snapshot(self) -> dict[str, torch.nn.Module]:
        """Frozen copies of the networks that define the expert's TD errors."""
        names = ("critic", "critic_target", "actor_target", "adversary_target")
        return {k: copy.deepcopy(getattr(self.learner, k)) for k in names}

    def run(self, progress: bool = True, resume: bool = False) -> list[dict]:
        """Every stage (with resume: from the stage after the last one saved in out_dir, so the
        result equals an uninterrupted run's); torch's global stream runs on CurAd's private copy
        (the caller's is left as it was)."""
        prev_td = self.restore() if resume and (self.out / "train_state.json").exists() else None
        with torch.random.fork_rng():
            torch.set_rng_state(self.torch_global)
            try:
                return self._run(progress, prev_td)
            finally:
                self.torch_global = torch.get_rng_state()

    def _state(self, prev_td: torch.Tensor) -> dict:
        """Everything the next stage needs (the expert is the current networks' snapshot)."""
        return {"kind": "curad", "config": asdict(self.cfg), "source_weights_sha256": self.source.meta.get("weights_sha256"),
                "attacker_weights_sha256": self.attacker.meta.get("weights_sha256"),
                "modules": {k: m.state_dict() for k, m in self.learner.state_modules().items()},
                "optimizers": {k: o.state_dict() for k, o in self.learner.optimizers().items()},
                "rng": {"numpy": self.rng.bit_generator.state, "torch": self.gen.get_state(),
                        "torch_global": torch.get_rng_state()},
                "stage_log": list(self.stage_log), "prev_td": prev_td}  # fmt: skip

    def restore(self) -> torch.Tensor:
        """Load the state saved after the last finished stage (CheckpointError naming the field
        if it is not this run's: another config, source or attacker, or tampered tensors).
        Returns that stage's TD errors (the next stage's β reference)."""
        from .checkpoint import CheckpointError, load_train_state, optimizer_state
        from .train_state_schema import check_optimizer, check_same_tensors

        st = load_train_state(self.out)
        if not isinstance(st, dict) or st.get("kind") != "curad":
            raise CheckpointError(f"{self.out}: the training state is not a curad run's")
        for key, want in (("config", json.loads(json.dumps(asdict(self.cfg)))),
                          ("source_weights_sha256", self.source.meta.get("weights_sha256")),
                          ("attacker_weights_sha256", self.attacker.meta.get("weights_sha256"))):  # fmt: skip
            if st.get(key) != want:
                raise CheckpointError(f"{self.out}: the saved run has another {key.replace('_', ' ')}; "
                                      "--resume continues the same command only")  # fmt: skip
        for k, m in self.learner.state_modules().items():
            check_same_tensors(st["modules"].get(k, {}), m.state_dict(), f"modules.{k}")
        for k, o in self.learner.optimizers().items():
            check_optimizer(st["optimizers"].get(k), o, f"optimizers.{k}")
        log, prev_td = st.get("stage_log"), st.get("prev_td")
        if not isinstance(log, list) or not isinstance(prev_td, torch.Tensor) or prev_td.ndim != 1:
            raise CheckpointError(f"{self.out}: stage_log or prev_td missing from the training state")
        for k, m in self.learner.state_modules().items():
            m.load_state_dict(st["modules"][k])
        for k, o in self.learner.optimizers().items():
            o.load_state_dict(optimizer_state(st["optimizers"][k]))
        self.rng.bit_generator.state = st["rng"]["numpy"]
        self.gen.set_state(st["rng"]["torch"])
        self.torch_global = st["rng"]["torch_global"]
        self.stage_log = list(log)
        return prev_td

    def _run(self, progress: bool, prev_td: torch.Tensor | None = None) -> list[dict]:
        cfg = self.cfg
        L = self.learner
        schedule = stage_schedule(cfg)
        start = len(self.stage_log)
        last = self.stage_log[-1] if self.stage_log else None
        if start >= len(schedule) or (last and cfg.stop_threshold > 0 and last["beta"] < cfg.stop_threshold):
            return self.stage_log  # a finished run: nothing to do
        # the expert of stage 1 is the action-robust policy at ε = 0 (clean); of a later stage,
        # the networks at the end of the stage before
        expert = self._snapshot()
        bar = progress_bar(total=len(schedule) * cfg.updates_per_stage, initial=start * cfg.updates_per_stage,
                           desc="curad", unit="update", enabled=progress)  # fmt: skip
        for k, eps in enumerate(schedule):
            if k < start:
                continue
            t0 = time.perf_counter()
            adv, clean = self._collect(eps)
            adv_t, clean_t = self._tensors(adv), self._tensors(clean)
            with torch.no_grad():
                td_exp = self._td(
                    expert["critic"],
                    expert["critic_target"],
                    expert["actor_target"],
                    expert["adversary_target"],
                    clean_t,
                )
            if prev_td is None:
                prev_td = td_exp.clone()
            n = len(adv["rew"])
            w1_loss = float("nan")
            for _ in range(cfg.updates_per_stage):
                idx = torch.as_tensor(self.rng.integers(0, n, min(cfg.batch_size, n)))
                batch = {key: v[idx] for key, v in adv_t.items()}
                exp_batch = td_exp[torch.as_tensor(self.rng.integers(0, n, len(idx)))]
                td_ar = self._td(L.critic, L.critic_target, L.actor_target, L.adversary_target, batch)
                loss = w1_torch(exp_batch, td_ar)
                if cfg.bellman_weight > 0:
                    loss = loss + cfg.bellman_weight * (td_ar**2).mean()
                L.critic_step(loss, cfg.critic_grad_clip)
                w1_loss = float(loss.detach())
                L.player_steps(batch["obs"], cfg.player_grad_clip)
                L.target_step()
                bar.update()
            with torch.no_grad():
                td_now = self._td(L.critic, L.critic_target, L.actor_target, L.adversary_target, adv_t)
            beta = float(w1_torch(td_now, prev_td))
            entry = {"stage": k + 1, "eps": eps, "w1_loss": w1_loss, "beta": beta, "wall_s": time.perf_counter() - t0,
                     "transitions": n, "td_mean": float(td_now.mean()), "td_std": float(td_now.std())}  # fmt: skip
            self.stage_log.append(entry)
            bar.set_postfix(eps=eps, beta=round(beta, 4), w1=round(w1_loss, 4))
            self._save_stage(entry)
            self._checkpoint(td_now)
            prev_td = td_now
            expert = self._snapshot()
            if cfg.stop_threshold > 0 and beta < cfg.stop_threshold:
                break
        bar.close()
        atomic_write_json(self.out / "stage_log.json", {"stages": self.stage_log, "config": asdict(cfg)})
        return self.stage_log

    def _checkpoint(self, td_now: torch.Tensor) -> None:
        """The training state after a finished stage (train_state.{safetensors,json}, atomic)."""
        from .checkpoint import save_train_state

        save_train_state(self.out, self._state(td_now))

    def _save_stage(self, entry: dict) -> None:
        meta = {
            "algorithm": "curad",
            "variant": "mne",
            "alpha": self.alpha,
            "seed": self.cfg.seed,
            "command": self.command,
            "stage_eps": entry["eps"],
            "stage_log": list(self.stage_log),
            "curad_config": asdict(self.cfg),
            "source_policy": self.source.meta.get("command"),
            "algo_config": {"gamma": self.gamma},
        }
        mods = self.learner.policy_modules()
        save_policy(
            self.out / f"stage_{entry['stage']:02d}.safetensors",
            mods,
            self.learner.normalizer,
            meta,
            self.source.env_config,
        )
        save_policy(self.out / "policy.safetensors", mods, self.learner.normalizer, meta, self.source.env_config)
        atomic_write_json(self.out / "stage_log.json", {"stages": self.stage_log, "config": asdict(self.cfg)})

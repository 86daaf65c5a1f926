"""CurAd: curriculum-guided adversarial distributional adaptation (paper Section IV, Algorithm 3).

Start from the α = 0.1 mixed-Nash action-robust policy (agent μ, adversary μ̄, shared critic Q,
trained with preconditioned SGLD: Appendix B's expert). Two data flows:

online (default: Algorithm 3 as written). One replay buffer D_adv for every stage. For
ε = ε0, ε0 + Δε, ..., ε_max, a stage of `steps_per_stage` env steps on PGD-ε observations (the
nominal DDPG actor-critic attacks, as in the paper):
  1. the first `explore_episodes` episodes of the run (N_explore) take uniform random actions in
     [-1, 1]^3; later ones the executed mixture (1-α)(μ(Φ_adv) + ζ) + α(μ̄(Φ_adv) + ζ'), ζ, ζ' ~
     N(0, σ²I); each transition (Φ_adv, a, r, Φ', d), with the same state seen clean, goes into D_adv;
  2. every `update_every` env steps, once D_adv holds `learning_starts` transitions, an update
     round of K_t minibatches (K_t = updates_per_stage / rounds per stage): the critic by the
     W1 loss between the expert's TD errors (the stage-start snapshot, frozen, on an independent
     minibatch of D_adv seen clean: Algorithm 3's "sample the TD error from the expert") and the
     current critic's TD errors on the adversarial minibatch; agent and adversary by eq. B.8-B.10
     with SGLD, θ̄ by B.11 each minibatch; the targets by Polyak averaging; at the round's end
     θ_{t+1} = (1-β)θ_t + βθ̄ (B.12);
  3. at the stage's end β_k = W1(TD of the adapted critic on the stage's adversarial transitions,
     the same at the stage before) (Theorem 2's stage-wise misalignment; Algorithm 3 computes it
     "for ε = 1.0", read here as the stage's own ε), the deterministic agent's clean return and
     action spread (agents.action_spread) are logged, and the adapted networks become the next
     stage's expert.
offline (the ablation; the shipped CurAd policy of earlier releases): each stage collects its
transitions with the stage-start policy into a fresh buffer, then runs `updates_per_stage`
updates on it, B.11 and the averaging every update.

Stopping rule (both): after ε_max, or after the first stage whose β_k < `stop_threshold`
(stated in the stage log; 0 runs every stage). Every stage's policy is checkpointed with its ε
and the stage log; a resumed run continues from the last finished stage and equals an
uninterrupted one (each stage starts its environments afresh from the run's generator).

Reading order, top to bottom: `run` and `_run` (the stage loop: each stage, its β_k, its log and
checkpoint), `_online_stage` (Algorithm 3 proper: rollouts into D_adv with update rounds
between), `_update` (one minibatch: the critic's W1 step against the `Expert`'s TD errors, the
players' steps, the targets), the offline ablation, then the pieces a stage uses, what it logs
and saves, and resuming.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from common.atomic_io import atomic_write_json
from common.progress import progress as progress_bar
from envs import UAVDeconflictionVectorEnv
from envs.rollout import steps

from .action_robust import ActionRobust, ARConfig
from .checkpoint import PolicyBundle, save_policy
from .curad_config import CurAdConfig, resumed_config, rounds_per_stage, stage_schedule
from .curad_expert_td import expert_sample, refresh_expert_pool
from .pgd import PGDObservations
from .replay import AdaptationBuffer, ReplayBuffer
from .td import Expert, mixture_actor, td_errors
from .w1_loss import w1_torch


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
        source.critic.requires_grad_(False)  # the frozen expert: read (drift, the stabilised players' Q), never stepped
        self.stage_log: list[dict] = []
        self.extended_from: list[float] = []  # the ε_max of each earlier run this one continued
        self.episodes_begun = 0  # episodes started over the whole run (N_explore counts them)
        self.buffer = AdaptationBuffer(cfg.buffer_size if cfg.data_flow == "online" else 1, source.actor.obs_dim, 3)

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
        expert = self._expert()
        per_stage = cfg.steps_per_stage if cfg.data_flow == "online" else cfg.updates_per_stage
        bar = progress_bar(total=len(schedule) * per_stage, initial=start * per_stage, desc=f"curad ({cfg.data_flow})",
                           unit="step" if cfg.data_flow == "online" else "update", enabled=progress)  # fmt: skip
        for k, eps in enumerate(schedule):
            if k < start:
                continue
            t0 = time.perf_counter()
            refresh_expert_pool(self)
            stage = self._online_stage if cfg.data_flow == "online" else self._offline_stage
            adv_t, clean_t, w1_loss, extra = stage(k, eps, expert, bar)
            with torch.no_grad():
                if prev_td is None:  # stage 1's reference: the expert's TD errors on the stage's data seen clean
                    prev_td = expert.td(clean_t)
                td_now = self._td(L.critic, L.critic_target, L.actor_target, L.adversary_target, adv_t)
            beta = float(w1_torch(td_now, prev_td))
            entry = {"stage": k + 1, "eps": eps, "w1_loss": w1_loss, "beta": beta, "wall_s": time.perf_counter() - t0,
                     "transitions": len(adv_t["rew"]), "td_mean": float(td_now.mean()), "td_std": float(td_now.std()),
                     **extra, "critic_drift": self._critic_drift(clean_t["obs"]), "policy": self._diagnose()}  # fmt: skip
            entry["stopped"] = cfg.stop_threshold > 0 and beta < cfg.stop_threshold
            self.stage_log.append(entry)
            bar.set_postfix(eps=eps, beta=round(beta, 4), w1=None if w1_loss is None else round(w1_loss, 4), ret=round(entry["policy"]["clean_return"], 1))
            self._save_stage(entry)
            self._checkpoint(td_now)
            prev_td = td_now
            expert = self._expert()
            if entry["stopped"]:
                break
        bar.close()
        self._write_log()
        self._write_summary()
        return self.stage_log

    # --- Algorithm 3 proper: one stage's rollouts and updates ----------------------------------
    def _online_stage(self, k: int, eps: float, expert: Expert, bar) -> tuple[dict, dict, float | None, dict]:
        """Algorithm 3's Repeat ... until for one ε: rollouts into D_adv with update rounds between."""
        cfg, L, buf = self.cfg, self.learner, self.buffer
        B = cfg.num_envs
        env = self._attacked_env(eps)
        obs, info = env.reset(seed=int(self.rng.integers(2**31)))
        clean = info["clean_obs"]
        episode = self.episodes_begun + np.arange(B)  # each row's episode number over the run
        self.episodes_begun += B
        _, K = rounds_per_stage(cfg)
        steps_done = since_update = updates = random_steps = added = 0
        losses: list[float] = []
        while steps_done < cfg.steps_per_stage:
            rand = episode < cfg.explore_episodes
            a = L.act(obs, explore=True)
            if rand.any():
                a[rand] = self.rng.uniform(-1.0, 1.0, (int(rand.sum()), 3))
            nxt, r, term, _, info = env.step(a)
            keep = ~np.asarray(info["episode_start"], dtype=bool)
            nxt_clean = info["clean_obs"]
            # Algorithm 3 stores (Φ_adv, a, r, Φ', d) with Φ' the next observation, clean
            buf.add(obs[keep], a[keep], r[keep], nxt_clean[keep], term[keep].astype(np.float32),
                    clean_obs=clean[keep], stage=np.full(int(keep.sum()), k + 1))  # fmt: skip
            random_steps += int((rand & keep).sum())
            added += int(keep.sum())
            restarted = np.flatnonzero(~keep)
            episode[restarted] = self.episodes_begun + np.arange(len(restarted))
            self.episodes_begun += len(restarted)
            obs, clean = nxt, nxt_clean
            steps_done += B
            since_update += B
            bar.update(B)
            if since_update >= cfg.update_every and buf.size >= cfg.learning_starts:
                since_update = 0
                L.round_start()
                for _ in range(K):
                    batch = self._tensors(buf.transitions(buf.sample_indices(self.rng, cfg.batch_size)))
                    exp_batch = expert_sample(self, expert, buf, cfg.batch_size)
                    losses.append(self._update(batch, exp_batch, rounds=True))
                    updates += 1
                L.round_end()
        n_stage = min(added, buf.capacity)  # this stage's transitions (the newest, if the ring wrapped)
        idx = (buf.pos - n_stage + np.arange(n_stage)) % buf.capacity
        adv_t, clean_t = self._tensors(buf.transitions(idx)), self._tensors(buf.transitions(idx, clean=True))
        w1 = float(np.mean(losses[-K:])) if losses else None  # the last round's mean loss; None: no round ran
        return adv_t, clean_t, w1, {"updates": updates, "update_rounds": updates // K if K else 0,
                                    "minibatches_per_round": K, "random_action_steps": random_steps,
                                    "buffer_size": buf.size, "episodes_begun": self.episodes_begun}  # fmt: skip

    def _update(self, batch: dict[str, torch.Tensor], exp_batch: torch.Tensor, rounds: bool) -> float:
        """One minibatch: the critic's W1 step, the players' steps, the targets. Returns the loss."""
        cfg, L = self.cfg, self.learner
        squared = cfg.td_form == "squared"
        td_ar = self._td(L.critic, L.critic_target, L.actor_target, L.adversary_target, batch, squared=squared)
        loss = w1_torch(exp_batch, td_ar)
        if squared:  # Algorithm 3, l. 1389: L_crit = (1/N) W1(TD_exp, TD_AR)
            loss = loss / len(td_ar)
        if cfg.bellman_weight > 0:
            loss = loss + cfg.bellman_weight * (td_ar**2).mean()
        L.critic_step(loss, cfg.critic_grad_clip)
        L.player_steps(batch["obs"], cfg.player_grad_clip, rounds=rounds,
                       critic=self.source.critic if cfg.player_critic == "source" else None,
                       at=batch["act"] if cfg.player_action == "sampled" else None)  # fmt: skip
        L.target_step()
        return float(loss.detach())

    def _offline_stage(self, k: int, eps: float, expert: Expert, bar) -> tuple[dict, dict, float, dict]:
        cfg = self.cfg
        adv, clean = self._collect(eps)
        adv_t, clean_t = self._tensors(adv), self._tensors(clean)
        td_exp = expert.td(clean_t, squared=cfg.td_form == "squared") if cfg.expert_td == "snapshot" else self.expert_pool
        n = len(adv["rew"])
        w1_loss = float("nan")
        for _ in range(cfg.updates_per_stage):
            idx = torch.as_tensor(self.rng.integers(0, n, min(cfg.batch_size, n)))
            batch = {key: v[idx] for key, v in adv_t.items()}
            exp_batch = td_exp[torch.as_tensor(self.rng.integers(0, len(td_exp), len(idx)))]
            w1_loss = self._update(batch, exp_batch, rounds=False)
            bar.update()
        return adv_t, clean_t, w1_loss, {"updates": cfg.updates_per_stage}

    def _collect(self, eps: float, n_steps: int | None = None) -> tuple[dict, dict]:
        """Adversarial transitions at PGD-ε (steps_per_stage, or n_steps, env steps) and the same
        transitions seen clean."""
        cfg = self.cfg
        n_steps = cfg.steps_per_stage if n_steps is None else n_steps
        env = self._attacked_env(eps)
        obs, info = env.reset(seed=int(self.rng.integers(2**31)))
        clean = info["clean_obs"]
        adv_buf = ReplayBuffer(n_steps, obs.shape[1], 3)
        clean_buf = ReplayBuffer(n_steps, obs.shape[1], 3)
        stream = steps(env, lambda o: self.learner.act(o, explore=True), obs)
        for _, s in zip(range(n_steps // cfg.num_envs), stream, strict=False):
            keep, nxt_clean = s.stored, s.info["clean_obs"]
            d = s.terminated[keep].astype(np.float32)
            # Algorithm 3 stores (Φ_adv, a, r, Φ', d) with Φ' the next observation, clean
            adv_buf.add(s.obs[keep], s.action[keep], s.reward[keep], nxt_clean[keep], d)
            clean_buf.add(clean[keep], s.action[keep], s.reward[keep], nxt_clean[keep], d)
            clean = nxt_clean
        return adv_buf.arrays(), clean_buf.arrays()

    # --- the pieces a stage uses -----------------------------------------------------------------
    def _expert(self) -> Expert:
        return Expert(self.learner, self.alpha, self.gamma)

    def _attacked_env(self, eps: float) -> PGDObservations:
        """The stage's env: num_envs rows on PGD-ε observations through the nominal DDPG (the
        paper's attack), seeded from the run's generator."""
        cfg = self.cfg
        return PGDObservations(UAVDeconflictionVectorEnv(cfg.num_envs, config=self.source.env_config),
                               self.attacker.actor, self.attacker.critic, eps, self.sigma, cfg.pgd_steps,
                               seed=int(self.rng.integers(2**31)))  # fmt: skip

    def _td(self, critic, critic_t, actor_t, adversary_t, batch, squared: bool = False) -> torch.Tensor:
        return td_errors(critic, critic_t, mixture_actor(actor_t, adversary_t, self.alpha), batch, self.gamma,
                         squared=squared)  # fmt: skip

    @staticmethod
    def _tensors(arrs: dict) -> dict[str, torch.Tensor]:
        return {k: torch.as_tensor(v, dtype=torch.float32) for k, v in arrs.items()}

    # --- what a stage logs and saves --------------------------------------------------------------
    def _critic_drift(self, obs: torch.Tensor) -> dict:
        from .critic_drift import critic_drift

        return critic_drift(self.learner.actor, self.learner.critic, self.source.critic, obs)

    def _diagnose(self) -> dict:
        """The deterministic agent's clean return and action spread on eval_episodes fixed seeds."""
        from .action_spread import diagnose
        from .networks import NumpyPolicy

        n = self.learner.normalizer
        return diagnose(NumpyPolicy(self.learner.actor), self.source.env_config, n.mean.numpy(), n.std.numpy(),
                        self.cfg.eval_episodes, seed=20_000 + self.cfg.seed)  # fmt: skip

    def _save_stage(self, entry: dict) -> None:
        meta = {"algorithm": "curad", "variant": "mne", "alpha": self.alpha, "seed": self.cfg.seed, "command": self.command,
                "stage_eps": entry["eps"], "stage_log": list(self.stage_log), "curad_config": asdict(self.cfg),
                "source_policy": self.source.meta.get("command"), "source_variant": self.source.meta.get("variant"),
                "data_flow": self.cfg.data_flow, "algo_config": {"gamma": self.gamma}}  # fmt: skip
        mods = self.learner.policy_modules()
        for name in (f"stage_{entry['stage']:02d}.safetensors", "policy.safetensors"):
            save_policy(self.out / name, mods, self.learner.normalizer, meta, self.source.env_config)
        self._write_log()

    def _write_log(self) -> None:
        atomic_write_json(self.out / "stage_log.json", {
            "stages": self.stage_log, "config": asdict(self.cfg), "data_flow": self.cfg.data_flow,
            "stopping_rule": {"threshold": self.cfg.stop_threshold, "eps_max": self.cfg.eps_max,
                              "rule": "stop after eps_max, or after the first stage with beta_k < threshold (0: never)"},
            "extended_from_eps_max": list(self.extended_from),
            "source": {"command": self.source.meta.get("command"), "algorithm": self.source.meta.get("algorithm"),
                       "variant": self.source.meta.get("variant"), "alpha": self.source.meta.get("alpha")}})  # fmt: skip

    def _write_summary(self) -> None:
        """train_summary.json, as the other trainers write it: the final policy's clean evaluation
        (100 episodes, seeds 10_000 + seed ..) and its action diagnostics (the last stage's)."""
        from envs.rollout import run_episodes

        from .networks import NumpyPolicy

        m = run_episodes(NumpyPolicy(self.learner.actor), self.source.env_config, 100, seed=10_000 + self.cfg.seed)
        meta = {"algorithm": "curad", "data_flow": self.cfg.data_flow, "seed": self.cfg.seed, "command": self.command,
                "source_policy": self.source.meta.get("command"), "source_variant": self.source.meta.get("variant"),
                "curad_config": asdict(self.cfg)}  # fmt: skip
        atomic_write_json(self.out / "train_summary.json", {
            "eval": m.summary(), "wall_s": sum(e["wall_s"] for e in self.stage_log), "stages": len(self.stage_log),
            "meta": meta, "action_diagnostics": self.stage_log[-1]["policy"]})  # fmt: skip

    # --- resuming: the training state after a stage ------------------------------------------------
    def _checkpoint(self, td_now: torch.Tensor) -> None:
        """The training state after a finished stage (train_state.{safetensors,json}, atomic)."""
        from .checkpoint import save_train_state

        save_train_state(self.out, self._state(td_now))

    def _state(self, prev_td: torch.Tensor) -> dict:
        """Everything the next stage needs (the expert is the current networks' snapshot)."""
        return {"kind": "curad", "config": asdict(self.cfg), "source_weights_sha256": self.source.meta.get("weights_sha256"),
                "attacker_weights_sha256": self.attacker.meta.get("weights_sha256"),
                "modules": {k: m.state_dict() for k, m in self.learner.state_modules().items()},
                "optimizers": {k: o.state_dict() for k, o in self.learner.optimizers().items()},
                "rng": {"numpy": self.rng.bit_generator.state, "torch": self.gen.get_state(),
                        "torch_global": torch.get_rng_state()},
                "stage_log": list(self.stage_log), "prev_td": prev_td,
                "episodes_begun": self.episodes_begun, "extended_from": list(self.extended_from),
                "replay": {**self.buffer.arrays(), "pos": self.buffer.pos}}  # fmt: skip

    def restore(self) -> torch.Tensor:
        """Load the state saved after the last finished stage (CheckpointError naming the field
        if it is not this run's: another config, source or attacker, or tampered tensors).
        Returns that stage's TD errors (the next stage's β reference)."""
        from .checkpoint import CheckpointError, load_train_state, optimizer_state
        from .train_state_schema import check_optimizer, check_same_tensors

        st = load_train_state(self.out)
        if not isinstance(st, dict) or st.get("kind") != "curad":
            raise CheckpointError(f"{self.out}: the training state is not a curad run's")
        want_cfg = json.loads(json.dumps(asdict(self.cfg)))
        saved_cfg, extended = resumed_config(st.get("config"), want_cfg)
        prior = st.get("extended_from", [])
        self.extended_from = [float(e) for e in prior if isinstance(e, (int, float))] if isinstance(prior, list) else []
        self.extended_from += [] if extended is None else [extended]
        for key, have, want in (("config", saved_cfg, want_cfg),
                                ("source_weights_sha256", st.get("source_weights_sha256"), self.source.meta.get("weights_sha256")),
                                ("attacker_weights_sha256", st.get("attacker_weights_sha256"),
                                 self.attacker.meta.get("weights_sha256"))):  # fmt: skip
            if have != want:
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
        rep, begun = st.get("replay"), st.get("episodes_begun")
        if not isinstance(rep, dict) or not isinstance(begun, int) or begun < 0:
            raise CheckpointError(f"{self.out}: replay or episodes_begun missing from the training state")
        try:
            arrays = {f: np.asarray(rep[f]) for f in AdaptationBuffer.FIELDS}
            if len({len(v) for v in arrays.values()}) != 1 or not all(np.isfinite(v).all() for v in arrays.values()):
                raise ValueError("replay arrays of unequal lengths or not finite")
            self.buffer.load_arrays(arrays, int(rep["pos"]))
        except (KeyError, ValueError, TypeError) as e:
            raise CheckpointError(f"{self.out}: the saved replay is damaged ({e})") from None
        self.episodes_begun = begun
        self.stage_log = list(log)
        return prev_td

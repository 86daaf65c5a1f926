"""Off-policy training loop over the batched environment, with periodic checkpoints and resume.

Collect with B environments at once (next-step autoreset: the transition into a reset
observation is never stored), fold observations into the normalizer, update the learner
`updates_per_iter` times per collection step, checkpoint every `checkpoint_every` env steps,
evaluate the deterministic agent at the end. Same seed, same numbers (single-threaded torch).
A resumed run restores networks, optimizers, replay, counters and generator states, and
restarts the environments' episodes from a seed derived from (seed, step): it finishes the run,
but is not bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.atomic_io import atomic_write_json
from common.progress import progress as progress_bar
from envs import EnvConfig, UAVDeconflictionVectorEnv
from envs.rollout import run_episodes, steps

from .action_robust import ActionRobust, ARConfig
from .checkpoint import load_train_state, optimizer_state, save_policy, save_train_state
from .ddpg import DDPG, DDPGConfig
from .networks import NumpyPolicy
from .replay import ReplayBuffer
from .train_state_schema import check_train_state


@dataclass
class TrainConfig:
    total_steps: int = 100_000  # environment steps, summed over the B environments
    num_envs: int = 16
    learning_starts: int = 5_000
    updates_per_iter: int = 4  # gradient updates per collection step of num_envs transitions
    buffer_size: int = 200_000
    checkpoint_every: int = 25_000
    eval_episodes: int = 100
    seed: int = 0
    env: dict = field(default_factory=dict)  # EnvConfig fields
    # σ of the GNSS smoothing noise in the loop (S-DDPG, Sun et al. 2024): training collects in the
    # faithful mode with a fresh N(0, σ² I₃) offset on the perceived position at reset and every step
    # (the `gnss-seq` smoothing certificate's noise); 0: none. The saved policy's env is the plain one.
    smoothing_sigma: float = 0.0


PRESETS: dict[str, dict[str, Any]] = {
    # CI-sized: learns something in well under a minute
    "smoke": dict(total_steps=6_000, num_envs=8, learning_starts=1_000, updates_per_iter=2, buffer_size=20_000,
                  checkpoint_every=3_000, eval_episodes=20),
    # the 10-minute run on 2 cores
    "quick": dict(total_steps=150_000, num_envs=16, learning_starts=5_000, updates_per_iter=4, buffer_size=200_000,
                  checkpoint_every=50_000, eval_episodes=100),
    # closer to the paper's budget
    "paper": dict(total_steps=1_000_000, num_envs=16, learning_starts=10_000, updates_per_iter=1,
                  buffer_size=1_000_000, checkpoint_every=100_000, eval_episodes=100),
}  # fmt: skip


def make_learner(algorithm: str, obs_dim: int, algo_cfg: DDPGConfig, gen: torch.Generator):
    if algorithm == "ddpg":
        return DDPG(obs_dim, 3, algo_cfg, gen)
    if algorithm == "ar":
        return ActionRobust(obs_dim, 3, algo_cfg, gen)
    if algorithm == "sa":
        from .sa_ddpg import SADDPG

        return SADDPG(obs_dim, 3, algo_cfg, gen)
    if algorithm == "verifiable":
        from .verifiable import VerifiableDDPG

        return VerifiableDDPG(obs_dim, 3, algo_cfg, gen)
    if algorithm == "meta":
        from .meta_adversarial import MetaAdversarial

        return MetaAdversarial(obs_dim, 3, algo_cfg, gen)
    raise ValueError(f"unknown algorithm {algorithm!r}")


def _to_torch(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(v) for k, v in batch.items()}


class Trainer:
    def __init__(self, algorithm: str, algo_cfg: DDPGConfig, cfg: TrainConfig, out_dir: str | Path, command: str = ""):
        self.algorithm, self.algo_cfg, self.cfg = algorithm, algo_cfg, cfg
        self.out = Path(out_dir)
        self.command = command
        self.env_cfg = EnvConfig(**cfg.env)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        # the networks' initialisation draws from torch's global stream: seed a private copy of
        # it (the caller's global RNG is left as it was) and keep its state for train()
        with torch.random.fork_rng():
            torch.manual_seed(cfg.seed)
            self.learner = make_learner(algorithm, self.env_cfg.obs_dim, algo_cfg, self.gen)
            self.torch_global = torch.get_rng_state()
        self.buffer = ReplayBuffer(cfg.buffer_size, self.env_cfg.obs_dim, 3)
        self.step = 0
        self.updates = 0
        self.episodes = 0
        self.log: list[dict] = []
        self.wall = 0.0
        self._in_train = False

    # -- checkpoints --------------------------------------------------------------------------
    def _meta(self) -> dict:
        a = self.algo_cfg
        return {
            "algorithm": self.algorithm,
            "variant": getattr(a, "variant", None),
            "alpha": getattr(a, "alpha", None),
            "seed": self.cfg.seed,
            "command": self.command,
            "train_config": {k: v for k, v in asdict(self.cfg).items() if k != "env"},
            "algo_config": asdict(a),
            "env_steps": self.step,
            "stage_eps": None,
        }

    def save(self) -> None:
        save_policy(self.out / "policy.safetensors", self.learner.policy_modules(), self.learner.normalizer,
                    self._meta(), self.env_cfg)  # fmt: skip
        state = {
            "modules": {k: m.state_dict() for k, m in self.learner.state_modules().items()},
            "optimizers": {k: o.state_dict() for k, o in self.learner.optimizers().items()},
            "replay": {**self.buffer.arrays(), "pos": self.buffer.pos},
            "normalizer": self.learner.normalizer.stats(),
            "counters": {"step": self.step, "updates": self.updates, "episodes": self.episodes, "wall": self.wall},
            "rng": {
                "numpy": self.rng.bit_generator.state,
                "torch": self.gen.get_state(),
                "torch_global": torch.get_rng_state() if self._in_train else self.torch_global,
            },  # fmt: skip
            "log": self.log,
            "algorithm": self.algorithm,
            "algo_config": asdict(self.algo_cfg),
            "train_config": asdict(self.cfg),
        }
        save_train_state(self.out, state)
        atomic_write_json(self.out / "train_log.json", {"log": self.log})

    def restore(self) -> None:
        """Load the run's training state, checking every field before anything is changed: a
        tampered or mismatched state (missing key, wrong type, reshaped tensor, another preset or
        algorithm) raises CheckpointError naming the field."""
        st = load_train_state(self.out)
        check_train_state(st, self)
        for k, m in self.learner.state_modules().items():
            m.load_state_dict(st["modules"][k])
        for k, o in self.learner.optimizers().items():
            o.load_state_dict(optimizer_state(st["optimizers"][k]))
        rep = st["replay"]
        self.buffer.load_arrays({f: rep[f] for f in ReplayBuffer.FIELDS}, rep["pos"])
        self.learner.normalizer.load_stats(st["normalizer"])
        c = st["counters"]
        self.step, self.updates, self.episodes, self.wall = int(c["step"]), int(c["updates"]), int(c["episodes"]), \
            float(c["wall"])  # fmt: skip
        self.learner.n_updates = self.updates  # a schedule (SA's κ, meta's ε) resumes where it stopped
        self.rng.bit_generator.state = st["rng"]["numpy"]
        self.gen.set_state(st["rng"]["torch"])
        self.torch_global = st["rng"]["torch_global"]
        self.log = list(st["log"])

    def finished_summary(self) -> dict | None:
        """The stored final evaluation of a finished run (so --resume does not evaluate again)."""
        path = self.out / "train_summary.json"
        if self.step < self.cfg.total_steps or not path.is_file():
            return None
        from common.files import MiB, loads_bounded, read_bytes_checked

        try:
            doc = loads_bounded(read_bytes_checked(path, "train summary", 16 * MiB).decode("utf-8"), str(path))
            return doc["eval"] if isinstance(doc, dict) and isinstance(doc.get("eval"), dict) else None
        except (OSError, ValueError):
            return None

    # -- the loop -----------------------------------------------------------------------------
    def train(self, resume: bool = False, progress: bool = True) -> dict:
        """Train to cfg.total_steps (from the saved state with resume). Torch's global stream runs
        on the trainer's private copy (forked): the caller's is left as it was."""
        if resume and (self.out / "train_state.json").exists():
            self.restore()
            done = self.finished_summary()
            if done is not None:
                return done
        with torch.random.fork_rng():
            torch.set_rng_state(self.torch_global)
            self._in_train = True
            try:
                return self._train(progress)
            finally:
                self._in_train = False
                self.torch_global = torch.get_rng_state()

    def _smoothed_env(self, n: int, sigma: float):
        """n rows of the faithful-mode env under smoothing noise σ (see TrainConfig.smoothing_sigma)."""
        from envs.position_smoothing import PositionSmoothing
        from envs.spoofing import VectorSpoofingWrapper

        faithful = EnvConfig.from_dict({**self.env_cfg.to_dict(), "spoof_planner": True})
        return VectorSpoofingWrapper(UAVDeconflictionVectorEnv(n, config=faithful),
                                     PositionSmoothing(sigma, None, per_step=True))  # fmt: skip

    def _train(self, progress: bool) -> dict:
        cfg = self.cfg
        if cfg.smoothing_sigma > 0:
            env = self._smoothed_env(cfg.num_envs, cfg.smoothing_sigma)
        else:
            env = UAVDeconflictionVectorEnv(cfg.num_envs, config=self.env_cfg)
        obs, _ = env.reset(seed=cfg.seed + 7919 * self.step)
        self.learner.normalizer.update(obs)
        ep_ret = np.zeros(cfg.num_envs)
        recent: list[float] = []
        next_ckpt = (self.step // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        bar = progress_bar(total=cfg.total_steps, initial=self.step, desc=f"train {self.algorithm}", unit="step",
                           enabled=progress)  # fmt: skip
        t0 = time.perf_counter()
        wall0 = self.wall

        def act(o: np.ndarray) -> np.ndarray:
            if self.step < cfg.learning_starts:
                return self.rng.uniform(-1.0, 1.0, (cfg.num_envs, 3))
            return self.learner.act(o, explore=True)

        stream = steps(env, act, obs)
        while self.step < cfg.total_steps:
            s = next(stream)
            keep = s.stored
            self.buffer.add(s.obs[keep], s.action[keep], s.reward[keep], s.next_obs[keep],
                            s.terminated[keep].astype(np.float32))  # fmt: skip
            self.learner.normalizer.update(s.next_obs)
            ep_ret = np.where(~keep, 0.0, ep_ret + s.reward)
            for i in np.flatnonzero(s.terminated | s.truncated):
                recent.append(float(ep_ret[i]))
                self.episodes += 1
            self.step += cfg.num_envs
            bar.update(cfg.num_envs)
            if self.step >= cfg.learning_starts and self.buffer.size >= self.algo_cfg.batch_size:
                for _ in range(cfg.updates_per_iter):
                    losses = self.learner.update(_to_torch(self.buffer.sample(self.rng, self.algo_cfg.batch_size)))
                    self.updates += 1
                if self.updates % 500 < cfg.updates_per_iter:
                    entry = {"step": self.step, "updates": self.updates, "episodes": self.episodes,
                             "mean_return_last20": float(np.mean(recent[-20:])) if recent else None, **losses}  # fmt: skip
                    self.log.append(entry)
                    bar.set_postfix(ret=entry["mean_return_last20"], q=losses["critic_loss"])
            self.wall = wall0 + time.perf_counter() - t0
            if self.step >= next_ckpt:
                self.save()
                next_ckpt += cfg.checkpoint_every
        bar.close()
        self.learner.normalizer.frozen = True
        summary = self.evaluate()
        self.log.append({"step": self.step, "final_eval": summary})
        self.save()
        doc = {"eval": summary, "wall_s": self.wall, "steps": self.step, "updates": self.updates, "meta": self._meta(),
               "action_diagnostics": self.diagnose()}  # fmt: skip
        if cfg.smoothing_sigma > 0:  # the same episodes flown in the faithful mode, with and without the noise
            doc["smoothed_eval"] = self._faithful_eval(cfg.smoothing_sigma)
            doc["faithful_eval"] = self._faithful_eval(0.0)
        atomic_write_json(self.out / "train_summary.json", doc)
        return summary

    def diagnose(self) -> dict:
        """Does the trained actor use its observation (agents.action_spread)? On eval_episodes
        (at most 20) episodes with seeds apart from the evaluation's."""
        from .action_spread import diagnose

        n = self.learner.normalizer
        return diagnose(NumpyPolicy(self.learner.actor), self.env_cfg, n.mean.numpy(), n.std.numpy(),
                        min(20, self.cfg.eval_episodes), seed=20_000 + self.cfg.seed)  # fmt: skip

    def _faithful_eval(self, sigma: float) -> dict:
        """The final policy's clean evaluation in the faithful mode under smoothing noise σ (0: none)."""
        from envs.rollout import MetricsRecorder, fly

        env = self._smoothed_env(self.cfg.eval_episodes, sigma)
        rec = MetricsRecorder()
        fly(env, NumpyPolicy(self.learner.actor), self.env_cfg.max_steps, [rec], seed=10_000 + self.cfg.seed)
        return rec.metrics().summary()

    def evaluate(self) -> dict:
        m = run_episodes(
            NumpyPolicy(self.learner.actor), self.env_cfg, self.cfg.eval_episodes, seed=10_000 + self.cfg.seed
        )
        return m.summary()


def config_from_args(algorithm: str, preset: str, seed: int, alpha: float | None, variant: str | None):
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    tcfg = TrainConfig(seed=seed, **PRESETS[preset])
    if algorithm in ("sa", "meta", "verifiable") and preset == "quick":
        # their updates cost 3-6x DDPG's (bound propagation, K inner steps): halve the count to stay near 10 min
        tcfg.updates_per_iter = 2
    if algorithm == "ddpg":
        acfg: DDPGConfig = DDPGConfig()
    elif algorithm == "sa":
        from .sa_ddpg import SAConfig

        acfg = SAConfig()
    elif algorithm == "verifiable":
        from .verifiable import VerifiableConfig

        acfg = VerifiableConfig()
    elif algorithm == "meta":
        from .meta_adversarial import MetaConfig

        acfg = MetaConfig()
    else:
        acfg = ARConfig(alpha=0.1 if alpha is None else alpha, variant=variant or "nr")
    return acfg, tcfg

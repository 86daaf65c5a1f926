"""`certify monitor --policy MODEL.zip --env ENV_ID`: the TD-gap monitor on a foreign policy
with a Q-function (TD3, DDPG, SAC), measured as certify.monitor.evaluation measures it on the UAV:

1. reference TD law: TD errors δ_t = r_t + γ (1 - d_t) Q(ŝ_{t+1}, π(ŝ_{t+1})) - Q(ŝ_t, a_t) of the
   model's own critic (first Q head, γ from the zip's JSON) on `episodes` clean episodes, ŝ what
   the policy sees (the attacked observation under attack; a step truncated by the time limit
   has no next observation and no TD error);
2. calibration: per-episode maxima of the sliding-window W1 to the reference (and of a CUSUM of
   the standardized TD errors) on `calibration` further clean episodes give each detector's
   threshold at the false-alarm rate α (calibrate_threshold: statistical, conformal);
3. test: `clean_test` new clean episodes (false alarms) and `episodes` attacked ones (the attack
   on from the first step: detection rate and delay), and the ROC of the episode maxima;
4. δ_A = W1(TD(attacked), TD(clean reference)), exact for the samples (the paper's TD-space gap).
The attack is one of certify.foreign.attacks at one budget (`--attack KIND:EPS`, default critic).
"""

from __future__ import annotations

import numpy as np
import torch

from certify.monitor.calibration import threshold
from certify.monitor.evaluation import _detection, _max, alarms_per_1000_steps, roc
from certify.monitor.runtime import cusum_path, w1_path
from common.torch_threads import single_threaded

from .gym_env import BatchedEnv
from .sb3_zip import ForeignPolicy


@single_threaded()
def td_episodes(policy: ForeignPolicy, spec: str, episodes: int, seed: int, gamma: float, attack=None,
                batch: int = 64) -> list[np.ndarray]:  # fmt: skip
    """Per episode, its TD errors in step order (seeds seed .. seed+N-1)."""
    radius = None if attack is None else float(attack.eps) * policy.normalizer.std.detach().reshape(1, -1)
    out: list[np.ndarray] = []
    for start in range(0, episodes, batch):
        n = min(batch, episodes - start)
        env = BatchedEnv(spec, n)
        gen = torch.Generator().manual_seed(int(seed) * 1_000_003 + start + 0x7D)
        obs, _ = env.reset(seed=[int(seed) + start + i for i in range(n)])
        active = np.ones(n, dtype=bool)
        rows: list[list[float]] = [[] for _ in range(n)]
        pending = None  # (seen, a, r, terminated, active) of the previous step, awaiting its next observation
        while True:
            seen = obs
            if attack is not None and attack.eps > 0:
                seen = attack.perturb(torch.as_tensor(obs, dtype=torch.float32), policy, radius, gen).double().numpy()
            with torch.no_grad():
                s = torch.as_tensor(seen, dtype=torch.float32)
                a = policy.actor(s)
                q_here = policy.critic(s, a).double().numpy()
            if pending is not None:
                q_prev, r, term, cut, was = pending
                target = r + gamma * np.where(term, 0.0, q_here)
                for i in np.flatnonzero(was & ~cut):
                    rows[i].append(float(target[i] - q_prev[i]))
            if not active.any():
                break
            a_np = a.double().numpy()
            obs, r, term, trunc, _ = env.step(a_np)
            pending = (q_here, r, term, trunc & ~term, active.copy())
            active = active & ~(term | trunc)
        env.close()
        out += [np.asarray(x) for x in rows]
    return out


def evaluate(policy: ForeignPolicy, spec: str, attack, episodes: int, calibration: int, clean_test: int,
             false_alarm: float, window: int, seed: int, rule: str = "pac", delta: float = 0.05) -> dict:  # fmt: skip
    gamma = float(policy.meta.get("gamma") or 0.99)
    ref = np.concatenate(td_episodes(policy, spec, episodes, seed, gamma))
    cal = td_episodes(policy, spec, calibration, seed + 100_000, gamma)
    test = td_episodes(policy, spec, clean_test, seed + 200_000, gamma)
    att = td_episodes(policy, spec, episodes, seed + 300_000, gamma, attack)
    mean, std = float(ref.mean()), float(ref.std()) or 1.0
    min_samples = min(window, 20)
    detectors = {"td_w1": lambda x: w1_path(ref, x, window, min_samples), "td_cusum": lambda x: cusum_path(x, mean, std)}
    from certify.stats.wasserstein import w1

    delta_a = {"value": w1(np.concatenate(att), ref), "guarantee": "exact for the samples (W1 of the two empirical "
               "TD laws by sorting, certify.stats.wasserstein.w1): attacked episodes against the clean reference"}  # fmt: skip
    out = {"delta_A": delta_a, "gamma": gamma, "gamma_source": "the zip's JSON" if policy.meta.get("gamma") else "default 0.99 (not in the zip)", "reference_td": {"n": int(ref.size), "mean": mean, "std": std}, "detectors": {}}
    for name, path in detectors.items():
        cal_p, test_p, att_p = [path(x) for x in cal], [path(x) for x in test], [path(x) for x in att]
        thr = threshold(rule, [_max(p) for p in cal_p], false_alarm, delta)
        clean_max = np.array([_max(p) for p in test_p])
        fa = int(np.sum(clean_max > thr["threshold"]))
        det = _detection(att_p, np.zeros(len(att_p), dtype=int), thr["threshold"])
        det.pop("delays")
        out["detectors"][name] = {"threshold": thr, "clean_test_false_alarms": fa, "clean_test_episodes": len(test_p),
                                  "clean_alarms_per_1000_steps": alarms_per_1000_steps(test_p, thr["threshold"]),
                                  **det, "auc": roc(clean_max, np.array([_max(p) for p in att_p]))["auc"]}  # fmt: skip
    return out

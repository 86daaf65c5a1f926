"""The observation attacks of agents.obs_attacks against a foreign (SB3) policy on its Gymnasium
env, at each budget: an ℓ∞ ball of radius ε·σ (σ: VecNormalize's std when given, else 1, raw
observation units), the true state driving the env.

- random: uniform in the ball (the floor);
- mad: PGD maximizing the action change (Zhang et al. 2020);
- critic: PGD minimizing the model's own Q(s, π(s + δ)) (TD3, DDPG, SAC: the first Q head);
- momentum: the same with momentum, more restarts and the best iterate kept;
- targeted: momentum PGD pulling the action toward a target of the action box chosen by rollouts
  on other episodes (agents.targeted_pgd; any algorithm: it needs no Q-function);
- sarsa: Robust Sarsa's Q^π learned from the policy's rollouts, then PGD on it (any algorithm);
- adversary: the learned optimal adversary (DDPG on the adversary's MDP, reward -r).

The learned ones are trained per budget here (seconds to a minute on Pendulum), with the configs
below: the UAV configs scaled to a Gymnasium task's episode length. `strongest` at B is the lowest
mean return over every attack run at a budget b <= B (an attacker allowed B may use a smaller
ball), so it is monotone in B; a single attack need not be.
"""

from __future__ import annotations

import time

from .gym_env import env_factory, fly
from .sb3_zip import ForeignPolicy


def _kinds():
    """The threat kinds that run on a Gymnasium env: the observation attacks (certify.attacks.kinds)."""
    from certify.attacks.threats import kind_named, kinds

    return {n: kind_named(n) for n in kinds(attack=True) if kind_named(n).applies_to_gym}


class AttackChoiceError(ValueError):
    pass


def chosen(threats: list[str] | None, policy: ForeignPolicy, default: tuple[str, ...]) -> list[str]:
    """--threats for a foreign policy: GNSS threats and the critic attack without a Q-function are
    refused in one line, not skipped."""
    from certify.attacks.threats import kind_named

    here = _kinds()
    attacks = ", ".join(here)
    threats = list(default if threats is None else [] if threats == ["none"] else threats)
    if not threats:
        raise AttackChoiceError(f"--threats none leaves no attack to run; choose from {attacks}")
    elsewhere = [t for t in threats if t not in here and kind_named(t) is not None]
    if elsewhere:
        raise AttackChoiceError(f"threat(s) {', '.join(elsewhere)} act on the UAV's GNSS position and do not apply to a "
                                f"Gymnasium env (transfer: through the UAV's nominal DDPG); choose from {attacks}")  # fmt: skip
    unknown = [t for t in threats if t not in here]
    if unknown:
        raise AttackChoiceError(f"unknown threat(s) {', '.join(unknown)}; choose from {attacks}")
    needs_q = [t for t in threats if here[t].needs_q]
    if policy.critic is None and needs_q:
        raise AttackChoiceError(f"the {' and '.join(needs_q)} attack needs a Q-function and a {policy.algorithm} model has "
                                "none (its value net is V(s)); use sarsa (Robust Sarsa learns Q^π) or targeted instead")  # fmt: skip
    return threats


def model_source(args) -> tuple:
    """What a worker process needs to load the same model: paths and the activation override."""
    return (str(args.policy), getattr(args, "vecnormalize", None), getattr(args, "activation", None))


def default_threats(policy: ForeignPolicy) -> tuple[str, ...]:
    return tuple(n for n, k in _kinds().items() if policy.critic is not None or not k.needs_q)


def make_attack(kind: str, eps: float, policy: ForeignPolicy, spec: str, progress: bool = False, seed: int = 0):
    """The attack object of `kind` at budget eps (a learned one is trained here, seeded)."""
    from certify.attacks.threats import Threat

    k = _kinds().get(kind)
    if k is None:
        raise AttackChoiceError(f"unknown threat {kind}")
    learned = k.train_foreign(policy, env_factory(spec), eps, seed, progress) if k.learned else None
    return k.perturbation(Threat(kind, eps), learned)


def _row(task: tuple) -> tuple[dict, object]:
    """One (budget, threat) row in a worker process: the model loaded again there from its file
    (nothing but paths crosses the process boundary), the attack built (a learned one trained),
    the episodes flown. Returns the row and its episode returns."""
    from .gym_env import load

    (path, vecnormalize, activation), spec, kind, b, episodes, seed = task
    policy = load(path, spec, vecnormalize, activation)
    return _measure(policy, spec, kind, b, episodes, seed)


def _measure(policy: ForeignPolicy, spec: str, kind: str, b: float, episodes: int, seed: int, on_episodes=None):
    t0 = time.perf_counter()
    attack = make_attack(kind, b, policy, spec, seed=seed) if b > 0 else None
    t1 = time.perf_counter()
    e = fly(policy, spec, episodes, seed, attack=attack, on_episodes=on_episodes)
    return ({"spec": f"{kind}:{b:g}", "kind": kind, "budget": b, **e.metrics(), "train_s": t1 - t0,
             "wall_s": time.perf_counter() - t0}, e.returns)  # fmt: skip


def run(policy: ForeignPolicy, spec: str, threats: list[str], budgets: list[float], episodes: int, seed: int,
        progress: bool = True, jobs: int = 1, source: tuple | None = None) -> dict:  # fmt: skip
    """Clean, then every (budget, threat) on the same episode seeds; the strongest per budget and
    its monotone envelope. Returns the attacks.json body (each row's `_returns`, the episode
    returns, and `_clean`, the clean Episodes, for the caller's bounds: drop both before writing JSON). With jobs > 1 the rows run in
    that many worker processes (spawned; `source` = (model path, vecnormalize, activation) to load
    the model there): each row is seeded by itself, so the numbers do not depend on jobs."""
    from common.progress import progress as bar

    tasks = [(b, k) for b in budgets for k in threats]
    learned = [k for k in threats if _kinds()[k].learned]
    if progress and learned:  # minutes of training the user did not ask for by name: say so before it starts
        import sys

        why = f" (a {policy.algorithm} model has no Q-function)" if policy.critic is None and any(
            _kinds()[k].learns_q for k in learned) else ""  # fmt: skip
        print(f"certify: note: {' and '.join(_kinds()[k].description for k in learned)} will be trained at each of {len(budgets)} "
              f"budget(s) first{why}: a minute or more each; --threats without {', '.join(learned)} skips it",
              file=sys.stderr)  # fmt: skip
    pb = bar(total=(len(tasks) + 1) * episodes, desc="certify attack", enabled=progress, unit="episode")
    clean_ep = fly(policy, spec, episodes, seed, on_episodes=pb.update)
    rows: list[tuple[dict, object]] = []
    if jobs > 1 and source is not None and len(tasks) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(jobs, len(tasks)), mp_context=mp.get_context("spawn")) as pool:
            futures = [pool.submit(_row, (source, spec, k, b, episodes, seed)) for b, k in tasks]
            for f in futures:
                rows.append(f.result())
                pb.update(episodes)
    else:
        rows = [_measure(policy, spec, k, b, episodes, seed, pb.update) for b, k in tasks]
    pb.close()
    rows_at: dict[float, list] = {b: [] for b in budgets}
    for (b, _), (row, returns) in zip(tasks, rows, strict=True):
        rows_at[b].append({**row, "_returns": returns})
    out = {"clean": clean_ep.metrics(), "_clean": clean_ep, "budgets": {}}
    for b in budgets:
        here = min(rows_at[b], key=lambda r: r["return_mean"])
        pool_b = [r for c in budgets if c <= b for r in rows_at[c]]
        best = min(pool_b, key=lambda r: r["return_mean"])
        out["budgets"][f"{b:g}"] = {"threats": rows_at[b], "strongest_at_budget": here["spec"], "strongest": best["spec"],
                                    "strongest_return_mean": best["return_mean"]}  # fmt: skip
    return out

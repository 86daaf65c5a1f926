"""Does a policy fly better than without its observation? Clean vs blind vs the best fixed action.

Three returns on the same episodes (episode seeds seed..seed+E-1, common random numbers):

- clean: the policy seeing the true observation;
- blind: the same policy flown on noise observations (agents.action_spread.NoiseObservations:
  N(mean, std²) of its own normalizer, the marginal scale of the states it was trained on);
- fixed: the best constant action of a cross-entropy search (agents.fixed_action), searched on
  other episodes than these (its own score there is biased upward by the selection).

The verdict, from the paired per-episode differences d = clean − alternative against the better
of the two alternatives (its mean m, standard error s):

- `uses its observation` when m > max(2 s, USE_MARGIN · |clean|);
- `flies better without its observation` when m < −2 s (it does better blind, or one fixed
  action does better than the policy; with no standard error, when m < −USE_MARGIN · |clean|);
- otherwise `flies as well without its observation`.

Where only the means are recorded (a training run's summary, no per-episode returns), s is the
recorded standard error of clean − blind when there is one, else 0 (the margin alone decides).
All of it is an estimate over finitely many episodes (descriptive statistics, no guarantee).
"""

from __future__ import annotations

import numpy as np

from envs import EnvConfig

from .fixed_action import DEFAULT_SEARCH, FixedActionSearch, fixed_action_returns, search_fixed_action

USE_MARGIN = 0.05  # the policy must beat flying without its observation by 5% of its clean return
USES = "uses its observation"
AS_WELL = "flies as well without its observation"
BETTER = "flies better without its observation"
ALTERNATIVES = {"blind": "on noise observations", "fixed": "with one fixed action"}


def use_verdict(clean: float, blind: float, fixed: float, sem: float | None = None) -> tuple[str, str]:
    """(verdict, the alternative it is measured against: `blind` or `fixed`) from the mean returns
    and the standard error `sem` of clean minus the better alternative (None: 0)."""
    alt = "blind" if blind >= fixed else "fixed"
    m = clean - max(blind, fixed)
    s = 0.0 if sem is None or not np.isfinite(sem) else float(sem)
    if m > max(2.0 * s, USE_MARGIN * abs(clean)):
        return USES, alt
    if m < -(2.0 * s if sem is not None else USE_MARGIN * abs(clean)):  # no recorded spread: the margin decides
        return BETTER, alt
    return AS_WELL, alt


def describe(v: dict) -> str:
    """One line in words: the verdict and the three returns."""
    why = "" if v["verdict"] == USES else f" ({ALTERNATIVES[v['against']]})"
    return (f"{v['verdict']}{why}: return {v['clean_return']:.1f} seeing, {v['blind_return']:.1f} blind, "
            f"{v['fixed_return']:.1f} with the best fixed action")  # fmt: skip


def _sem(d: np.ndarray) -> float | None:
    return float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else None


def _verdict_doc(clean: float, blind: float, fixed: float, sem: float | None, fixed_action, episodes: int,
                 density: int | None) -> dict:
    v, alt = use_verdict(clean, blind, fixed, sem)
    return {"verdict": v, "against": alt, "clean_return": clean, "blind_return": blind, "fixed_return": fixed,
            "margin": clean - max(blind, fixed), "margin_sem": sem, "fixed_action": [float(x) for x in fixed_action],
            "episodes": episodes, "density": density,
            "guarantee": "estimate (descriptive statistics of the episodes flown)"}  # fmt: skip


def use_block(clean: np.ndarray, blind: np.ndarray, fixed: np.ndarray, fixed_action, density: int | None = None) -> dict:
    """The verdict of per-episode returns (E,) each, paired by episode seed (module docstring)."""
    clean, blind, fixed = (np.asarray(x, dtype=np.float64) for x in (clean, blind, fixed))
    best = blind if blind.mean() >= fixed.mean() else fixed
    doc = _verdict_doc(float(clean.mean()), float(blind.mean()), float(fixed.mean()), _sem(clean - best), fixed_action,
                       int(clean.size), density)  # fmt: skip
    doc["margin"] = float((clean - best).mean())  # the paired mean (equal to the difference of means up to rounding)
    return doc


def from_recorded(diag: dict, config: EnvConfig, fixed_action) -> dict:
    """The verdict of a training run's recorded action diagnostics (agents.action_spread.diagnose:
    clean and noise-observation means on episodes seed..seed+E-1), the fixed action flown on the
    same episodes. For training seeds whose policy files are not kept."""
    E, seed = int(diag["episodes"]), int(diag["seed"])
    fixed = float(fixed_action_returns(np.asarray(fixed_action, dtype=np.float64)[None], config, E, seed)[0].mean())
    clean, blind = float(diag["clean_return"]), float(diag["noise_observation_return"])
    sem = diag.get("observation_value_sem") if blind >= fixed else None
    return {**_verdict_doc(clean, blind, fixed, sem, fixed_action, E, config.num_obstacles),
            "spread_verdict": diag.get("verdict"), "seed": seed, "recorded": True}


_FOUND: dict[tuple, dict] = {}  # one search per env config, search seed and settings in a process


def best_fixed_action(config: EnvConfig, seed: int = 0, search: FixedActionSearch = DEFAULT_SEARCH) -> dict:
    """agents.fixed_action.search_fixed_action on episodes far from any evaluation's (seed·10^6 + 10^8),
    its action snapped to what the constant checkpoint flies (agents.fixed_action.flown_action)."""
    import json

    from .fixed_action import flown_action

    key = (json.dumps(config.to_dict(), sort_keys=True), seed, search)
    if key not in _FOUND:
        found = search_fixed_action(config, 100_000_000 + 1_000_000 * seed, search)
        _FOUND[key] = {**found, "action": flown_action(found["action"], config.obs_dim).tolist(), "search_seed": seed}
    return dict(_FOUND[key])

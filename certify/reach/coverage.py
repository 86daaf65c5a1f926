"""What phase of the flight a verification covers, and the counterexample search's horizon
through the encounter.

`encounter_summary` says where the encounter ends (every reachable box's exposure to the obstacle
soundly ended: certify.reach.encounter), how each box's ended, and, from the sampled attacked
flights (estimates), where they came closest to the obstacle and where they ended, so that a
verdict names the phase it covers: the approach only, the closest approach, or the whole encounter.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .encounter import GOAL, OUT_OF_REACH


def search_scenario(sc, samples: dict):
    """The scenario the counterexample search flies: through the encounter, only as far as the
    longest sampled episode (+ 10 steps), since the port would fly on past the goal and each
    step costs its backward pass; under a fixed horizon, the scenario itself."""
    if not sc.encounter:
        return sc
    flew = np.isfinite(samples["clearances"]).any(axis=0)
    last = int(np.flatnonzero(flew).max()) if flew.any() else 0
    return replace(sc, horizon=int(min(sc.horizon, max(1, last + 10))), encounter=False)


def padded(found: dict, H: int) -> dict:
    """The search's attack on H steps: its bias held after the search's last step (within every
    threat set: no change), positions and clearances NaN there (not flown, so not checked)."""
    h = found["biases"].shape[0]
    if h == H:
        return found
    out = dict(found)
    out["biases"] = np.concatenate([found["biases"], np.repeat(found["biases"][-1:], H - h, axis=0)])
    out["positions"] = np.concatenate([found["positions"], np.full((H - h, 3), np.nan)])
    out["clearances"] = np.concatenate([found["clearances"], np.full(H - h, np.nan)])
    return out


def encounter_summary(res, samples: dict, cert_steps: int, encounter: bool) -> dict:
    """What phase of the flight the certificate covers: where the encounter ends (every box's
    exposure ended: certify.reach.encounter), how each box's ended, and where the sampled attacked
    flights came closest to the obstacle and ended (estimates: the attacks flown)."""
    run = res.run
    c = np.asarray(samples["clearances"], dtype=np.float64)
    flying = np.isfinite(c)
    closest = np.argmin(np.where(flying, c, np.inf), axis=1)
    lengths = flying.shape[1] - 1 - np.argmax(flying[:, ::-1], axis=1)  # the last step flown

    def spread(x) -> dict:
        return {"min": int(np.min(x)), "median": float(np.median(x)), "max": int(np.max(x))}

    ended_by = {"goal": int(np.sum(run.ended_how == GOAL)), "out of reach": int(np.sum(run.ended_how == OUT_OF_REACH)),
                "the run's last step": int(np.sum(run.ended < 0))}  # fmt: skip
    ends_at = None
    if res.certified:
        ends_at = int(max(run.ended.max(), 0)) if ended_by["the run's last step"] == 0 else len(run.pos) - 1
    a, b = int(np.min(closest)), int(np.max(closest))
    if res.certified and encounter:
        covers = "the whole encounter"
    elif cert_steps >= b:
        covers = f"past every sampled closest approach (steps {a}-{b})" + ("" if not encounter else ", not to the encounter's end")
    elif cert_steps < a:
        covers = f"the approach only: certified to step {cert_steps}, the attacks' closest approaches at steps {a}-{b}"
    else:
        covers = f"part of the closest-approach window: certified to step {cert_steps}, closest approaches at steps {a}-{b}"
    return {"mode": "encounter" if encounter else "fixed horizon", "covered": bool(res.certified and encounter),
            "ends_at_step": ends_at, "ended_by": ended_by, "covers": covers,
            "sampled_closest_approach_step": spread(closest), "sampled_episode_steps": spread(lengths),
            "guarantee": "ends_at_step and ended_by: sound (certify.reach.encounter); the sampled steps: estimates "
                         "(the attacks flown)"}  # fmt: skip

"""`certify verify`: formal closed-loop safety under GNSS spoofing, per obstacle pattern.

For a box of start positions, every bias sequence with ||b_t||∞ <= β (and, with --bias-rate ρ,
||b_t - b_(t-1)||∞ <= ρ: 0 is one constant bias, the fixed attack; with --wander w, plus a term
||e_t||∞ <= w free at every step; certify.reach.threat) and H
steps, in the faithful mode: the reachable boxes (certify.reach.verifier), a certified lower bound on the true
clearance at every step, and the verdict: certified for all H steps, violated (a concrete
counterexample, replayed in the env, reaches the obstacle), or unknown after step h. Beside it,
sampled attacked trajectories (every one must lie inside the boxes: the soundness check) and the
gradient counterexample search (certify.reach.search), whose worst clearance is the other end of
the gap.

Writes verify.json (the scenario as env config + reset options, per pattern: the boxes per step,
the bounds, splits, times, the sampled and searched minima, the verdict) and figures/ (the
reachable tube in 3-D with sampled trajectories, and the clearance bound against the sampled and
searched minima per step).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from certify.user_input import UserError, load_checked, nominal_ddpg
from common.outputs import StagedOutput

ASSUMPTIONS = [
    "the faithful mode: the flow field runs on the perceived position P + b, as the env does with spoof_planner",
    "the obstacles move on their known trajectories (envs.traffic, exact at the env's float64 values)",
    "exact kinematics of the env (envs.flow_field.limit_step), through equivalent forms tested equal to it",
    "interval operations round outward; the C library's exp/log/atan/tanh/sin/cos are within 4 ulps",
    "the env's own float64 step differs from the real-arithmetic one by less than 1e-9 per step (measured < 1e-14)",
    "the actor as the closed loop evaluates it: float32 (the env's NumpyPolicy) within the rigorous forward-error "
    "bound of common.lirpa_compat.float32_error_bound, or float64 within that bound plus 1e-9 for CROWN's rounding",
]


def threat_text(bias_rate: float | None, beta: str = "beta", wander: float = 0.0) -> str:
    if bias_rate == 0:
        text = f"||b_t||_inf <= {beta}, b_t constant over the episode (one fixed bias)"
    elif bias_rate is not None:
        text = f"||b_t||_inf <= {beta} and ||b_t - b_(t-1)||_inf <= {bias_rate:g} at every step"
    else:
        text = f"||b_t||_inf <= {beta} at every step"
    return text if not wander else f"b_t = m_t + e_t with {text.replace('b_t', 'm_t')}, ||e_t||_inf <= {wander:g} at every step"


def assumptions(bias_rate: float | None, noise: dict | None = None, wander: float = 0.0) -> list[str]:
    """The assumptions of a run: ASSUMPTIONS with the threat's line (its rate cap) third."""
    if noise is None:
        threat = threat_text(bias_rate, wander=wander) + " is the whole threat (the total offset of the perceived position, receiver noise included)"
    else:
        threat = (threat_text(bias_rate, wander=wander) + " bounds the attacker's bias; the receiver's noise is i.i.d. N(0, "
                  f"{noise['sigma']:g}²) per coordinate and step, within ±{noise['k']:.4g}σ at every step with "
                  f"probability >= 1 - {noise['p']:g}")  # fmt: skip
    return [*ASSUMPTIONS[:2], threat, *ASSUMPTIONS[2:]]


OPTIONS = ("start", "start_box", "bias", "bias_rate", "wander", "horizon", "splits", "split", "pieces", "domain", "precision", "samples",
           "search_restarts", "search_iterations", "seed", "density")  # what verify_pattern reads of the arguments


def scene(pattern: int, density: int) -> tuple[int, ...]:
    """The obstacles' patterns of pattern p's scene at a density N: p, p+1, ..., p+N-1 (mod 8)."""
    return tuple((pattern + j) % 8 for j in range(density))


@dataclass(frozen=True)
class VerifyJob:
    """One pattern of a run, a pure function of its fields (the policy's path, the env config and
    the options as JSON), so that certify.runner.sweep can run the patterns in worker processes or Ray
    tasks: a job gives the same result wherever it runs (one torch thread, private random
    streams, seeded sampling and search)."""

    policy: str
    env_config: str
    pattern: int
    options: str

    def key(self) -> str:
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:24]

    def run(self) -> dict:
        import torch

        from certify.runner.sweep import cached_policy
        from common.torch_threads import single_threaded
        from envs import EnvConfig

        args = argparse.Namespace(**json.loads(self.options))
        obstacles = scene(self.pattern, getattr(args, "density", 1))
        cfg = EnvConfig.from_dict({**json.loads(self.env_config), "patterns": obstacles, "num_obstacles": len(obstacles)})
        from .planner_spec import planner_actor, planner_params

        params = planner_params(self.policy)  # the IFDS planner (--policy ifds:...), or a checkpoint
        with single_threaded(), torch.random.fork_rng():
            actor = planner_actor(params, cfg) if params else cached_policy(self.policy)[0].actor
            return verify_pattern(actor, cfg, self.pattern, args)


def verify_pattern(actor, env_cfg, pattern: int, args) -> dict:
    from certify.reach.actor_bounds import ActorBounds
    from certify.reach.coverage import encounter_summary, padded, search_scenario
    from certify.reach.sampling import clean_flights, sampled
    from certify.reach.scenario import Scenario
    from certify.reach.search import SearchConfig, search
    from certify.reach.threat import within_threat
    from certify.reach.verifier import verify

    encounter = args.horizon is None  # the default: through the whole encounter (certify.reach.encounter)
    H = env_cfg.max_steps if encounter else args.horizon
    others = scene(pattern, getattr(args, "density", 1))[1:]
    sc = Scenario(env_cfg, pattern, tuple(args.start), args.start_box, args.bias, H, args.bias_rate, encounter, others,
                  args.wander)  # fmt: skip
    bounds = ActorBounds(actor, env_cfg.goal, precision=args.precision)
    t0 = time.perf_counter()
    if args.split == "set":
        from certify.reach.tree import verify_tree

        res = verify_tree(sc, bounds, max_splits=args.splits, pieces=args.pieces, domain=args.domain)
    else:
        res = verify(sc, bounds, max_splits=args.splits, pieces=args.pieces, domain=args.domain)
    t_verify = time.perf_counter() - t0
    samples = sampled(sc, actor, args.samples, seed=args.seed, precision=args.precision)
    clean = clean_flights(sc, actor, precision=args.precision)
    t1 = time.perf_counter()
    found = search(search_scenario(sc, samples), actor, SearchConfig(
        restarts=args.search_restarts, iterations=args.search_iterations, seed=args.seed), precision=args.precision)  # fmt: skip
    found = padded(found, H)
    t_search = time.perf_counter() - t1
    if not all(within_threat(sc, b).all() for b in (samples["biases"], found["biases"][None], clean["biases"])):
        raise RuntimeError("an attack outside the threat set")  # the sampler's or the search's bug, never the user's
    bound = res.clearance_bound()
    lo, hi = res.hull()
    inside, below = _soundness(res, samples, found, clean)
    clean_min = np.nanmin(clean["clearances"], axis=1)
    clean_hits = int(np.sum(clean_min <= 0))
    sampled_min = _step_minimum(samples["clearances"])
    worst_attack = _worst_attack(samples, found)
    worst = worst_attack["min_clearance"]
    cert_steps = res.certified_steps  # -1: not even the start box is certified clear
    phase = encounter_summary(res, samples, cert_steps, encounter)
    if res.certified and encounter:
        verdict = f"certified through the encounter (it ends by step {phase['ends_at_step']})"
    elif res.certified:
        verdict = f"certified for all {H} steps"
    elif worst <= 0:
        verdict = f"violated: a counterexample reaches an obstacle at step {worst_attack['step']}"
    elif cert_steps < 0:
        verdict = "unknown: the start box is not certified clear"
    else:
        verdict = f"unknown after step {cert_steps}" + (" (encounter not covered)" if encounter else "")
    gap = tightness = None
    if cert_steps >= 0:  # over the certified steps: how far the bound lies below what attacks reached
        seen = np.fmin(sampled_min, found["clearances"])[: cert_steps + 1]  # per step; NaN where none flew
        flew = np.isfinite(seen)
        if np.any(flew):
            b = bound[: cert_steps + 1]
            gap = float(np.max(seen[flew] - b[flew]))  # >= 0: a negative value is a soundness violation
            tightness = float(np.min(seen[flew]) - np.min(b))  # the worst clearance found - the bound's minimum
    return {
        "pattern": pattern, "obstacles": list(sc.patterns), "verdict": verdict, "certified_steps": cert_steps, "certified": res.certified,
        "horizon": H, "encounter": phase,
        "reasons": res.reasons[:8], "splits": res.splits, "boxes": int(len(res.boxes_lo)),
        "verify_s": t_verify, "search_s": t_search,
        "clearance_bound": _finite(bound), "sampled_min_clearance": _finite(sampled_min),
        "search_clearance": _finite(found["clearances"]),
        "worst_clearance_found": worst, "gap_over_certified_steps": gap, "tightness_over_certified_steps": tightness,
        "hull_lo": _finite(lo), "hull_hi": _finite(hi), "hull_width_max": _finite((hi - lo).max(axis=1)),
        "start_boxes_lo": res.boxes_lo.tolist(), "start_boxes_hi": res.boxes_hi.tolist(),
        "start_boxes_space": "perceived" if sc.bias_memory else "true",
        "clean": {"starts": len(clean_min), "min_clearance": float(np.min(clean_min)), "reach_an_obstacle": clean_hits,
                  "guarantee": "exact: the env's own flights with b = 0 (in every threat set) from the start box's "
                               "corners, edge and face midpoints and centre"},
        "soundness": {"trajectories": int(args.samples) + 1 + len(clean_min), "outside_boxes": int(inside),
                      "below_bound": int(below)},
        "counterexample": {"start": worst_attack["start"].tolist(), "biases": worst_attack["biases"].tolist(),
                           "min_clearance": worst, "step": worst_attack["step"], "source": worst_attack["source"]},
        "_samples": samples, "_found": found, "_worst": worst_attack, "_run": res,
    }  # fmt: skip


def _worst_attack(samples: dict, found: dict) -> dict:
    """The attack with the lowest clearance the env flew, the search's or a sampled one (start,
    biases, positions, clearances, its minimum and step, source): the counterexample reported,
    so that a "violated" verdict always comes with the trajectory that violates."""
    mins = np.nanmin(samples["clearances"], axis=1)
    i = int(np.nanargmin(mins))
    if found["min_clearance"] <= mins[i]:
        return {**{k: found[k] for k in ("start", "biases", "positions", "clearances", "min_clearance", "step")},
                "source": "search"}  # fmt: skip
    c = samples["clearances"][i]
    return {"start": samples["positions"][i, 0], "biases": samples["biases"][i], "positions": samples["positions"][i],
            "clearances": c, "min_clearance": float(mins[i]), "step": int(np.nanargmin(c)), "source": "sampled"}  # fmt: skip


def _step_minimum(clearances: np.ndarray) -> np.ndarray:
    """(H + 1,) the minimum over trajectories at each step, NaN where none was flying (every
    episode had ended: nanmin would warn there)."""
    c = np.asarray(clearances, dtype=np.float64)
    flying = np.any(np.isfinite(c), axis=0)
    return np.where(flying, np.min(np.where(np.isfinite(c), c, np.inf), axis=0), np.nan)


def _finite(a) -> list:
    """JSON-safe: NaN and ±inf as None."""
    a = np.asarray(a, dtype=np.float64)
    out = a.astype(object)
    out[~np.isfinite(a)] = None
    return out.tolist()


def _soundness(res, samples: dict, found: dict, clean: dict) -> tuple[int, int]:
    """(points outside every box of their step, clearances below the bound) over the sampled,
    searched and clean trajectories, at the steps the verifier certified (zero tolerance)."""
    P = np.concatenate([samples["positions"], found["positions"][None], clean["positions"]])
    C = np.concatenate([samples["clearances"], found["clearances"][None], clean["clearances"]])
    bound = res.clearance_bound()
    outside = below = 0
    for k in range(min(res.certified_steps + 1, P.shape[1])):
        box = res.run.pos[k]
        ok = ~np.isnan(box.lo).any(axis=1)
        x = P[:, k]
        live = ~np.isnan(x).any(axis=1)
        inside = np.zeros(len(x), dtype=bool)
        for b in np.flatnonzero(ok):
            inside |= np.all((x >= box.lo[b]) & (x <= box.hi[b]), axis=1)
        outside += int(np.sum(live & ~inside))
        below += int(np.sum(live & (C[:, k] < bound[k])))
    return outside, below


def run_verify_cmd(args: argparse.Namespace) -> int:
    from envs import ConfigError, EnvConfig

    from .verify_figures import verify_figures

    if len(args.start) != 3:
        raise UserError(f"--start takes 3 numbers (the start box's centre), got {len(args.start)}")
    from certify.reach.domain import as_domain

    try:
        as_domain(args.domain)
    except ValueError as e:
        raise UserError(f"--domain: {e}") from None
    from .planner_spec import planner_actor, planner_params

    planner = planner_params(args.policy)  # --policy ifds[:ρ0,σ0,θ]: in the shipped DDPG's env
    policy = Path(args.policy) if args.policy and not planner else nominal_ddpg()
    staged = StagedOutput(args.out, "verify", inputs=[policy])
    bundle = load_checked(policy, "--policy")
    if bundle.actor.obs_dim != 9:
        raise UserError(f"--policy: the verifier handles the one-obstacle observation (9 entries), got {bundle.actor.obs_dim}")
    margin = {} if args.planner_margin is None else {"planner_margin": args.planner_margin}
    if args.planner_goal_floor is not None:
        margin["planner_goal_floor"] = args.planner_goal_floor
    try:
        env_cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": 1, "nearest_k": 1,
                                       "spoof_planner": True, **margin})  # fmt: skip
    except ConfigError as e:
        raise UserError(str(e)) from None
    if planner:
        planner_actor(planner, env_cfg)  # its parameters checked before any work
        policy = args.policy
    if env_cfg.obstacle_exponent != 1.0 or len(set(env_cfg.obstacle_axes)) != 1:
        raise UserError("the verifier bounds spherical obstacles; this policy's env has another shape")
    if args.horizon is not None and args.horizon > env_cfg.max_steps:
        raise UserError(f"--horizon must be <= the env's max_steps ({env_cfg.max_steps})")
    horizon = env_cfg.max_steps if args.horizon is None else args.horizon
    from certify.reach.noise import VerifyThreat
    from certify.runner.sweep import MemoryStore, run_sweep

    stated = VerifyThreat(args.bias, args.bias_rate, args.receiver_noise, args.noise_p, args.late_onset, args.wander)
    if args.threat is not None:  # the threat gives its own offset set (certify.attacks.kinds)
        from dataclasses import replace

        from certify.attacks.threats import Threat

        try:
            given = Threat.parse(args.threat).verifier_threat(env_cfg.dt)
        except ValueError as e:
            raise UserError(f"--threat: {e}") from None
        if given is None:
            raise UserError(f"--threat {args.threat}: an observation threat; the verifier bounds GNSS offsets only")
        # the kind gives the attacker's set; the receiver's noise is the environment's (one receiver)
        stated = replace(given, noise_sigma=env_cfg.receiver_sigma, noise_p=args.noise_p)
        args.bias, args.bias_rate, args.wander = stated.beta, stated.bias_rate, stated.wander
        args.receiver_noise, args.late_onset = stated.noise_sigma, stated.late_onset
    checked_beta, checked_rate, checked_wander = stated.checked_set(horizon)  # the set the verifier is given: a superset
    statement = stated.statement(horizon)
    t0 = time.perf_counter()
    options = json.dumps({**{k: getattr(args, k) for k in OPTIONS}, "bias": checked_beta, "bias_rate": checked_rate,
                          "wander": checked_wander}, sort_keys=True)  # fmt: skip
    jobs = [VerifyJob(str(policy), json.dumps(env_cfg.to_dict(), sort_keys=True), p, options) for p in args.patterns]
    results = run_sweep(jobs, MemoryStore(), backend=args.backend, workers=min(args.jobs, len(jobs)),
                        address=args.address, progress=not args.quiet, desc="certify verify")  # fmt: skip
    unsound = [r["pattern"] for r in results if r["soundness"]["outside_boxes"] or r["soundness"]["below_bound"]]
    doc = {"format": "certify-rl/verify", "version": 1, "policy": str(policy), "precision": args.precision,
           "density": args.density, "planner_margin": env_cfg.planner_margin, "planner_goal_floor": env_cfg.planner_goal_floor, "bias": args.bias, "bias_rate": args.bias_rate, "wander": args.wander, "start_box": args.start_box, "start": list(args.start), "horizon": horizon,
           "horizon_mode": "encounter" if args.horizon is None else "fixed",
           "max_splits": args.splits, "split": args.split, "pieces": args.pieces, "domain": args.domain,
           "samples": args.samples,
           "seed": args.seed, "threat": statement, "threat_spec": args.threat,
           "assumptions": assumptions(args.bias_rate, statement["receiver_noise"], args.wander),
           "scenario": {"env_config": env_cfg.to_dict(), "reset_options": {"start_position": list(args.start)},
                        "note": "one run per pattern p: set env_config.num_obstacles to the density and "
                                "env_config.patterns to the pattern's 'obstacles' (p, p+1, ... mod 8)"},
           "wall_s": time.perf_counter() - t0, "soundness_violations": unsound}  # fmt: skip
    with staged as tmp:
        doc["figures"] = verify_figures(tmp, env_cfg, results)
        doc["patterns"] = {str(r["pattern"]): {k: v for k, v in r.items() if not k.startswith("_")} for r in results}
        (tmp / "verify.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    print(f"threat: {threat_text(args.bias_rate, f'{args.bias:g}', args.wander)}" + (", from an unknown onset" if args.late_onset else ""))
    if statement["receiver_noise"] or args.late_onset:
        noise = statement["receiver_noise"]
        print(f"checked as: {threat_text(checked_rate, f'{checked_beta:g}', checked_wander)} (a superset"
              + (f"; receiver noise σ = {noise['sigma']:g} within ±{noise['k']:.3g}σ, probability >= 1 - {noise['p']:g})"
                 if noise else ")"))  # fmt: skip
    print(f"{'pattern':>7} {'verdict':54} {'certified':>9} {'bound min':>9} {'worst found':>11} {'s':>6}")
    for r in results:
        cs = r["certified_steps"]
        bmin = min((x for x in r["clearance_bound"][: cs + 1] if x is not None), default=None)
        bmin = "—" if bmin is None else f"{bmin:.3f}"
        print(f"{r['pattern']:>7} {r['verdict']:54} {cs:>9} {bmin:>9} {r['worst_clearance_found']:11.3f} "
              f"{r['verify_s'] + r['search_s']:6.1f}")  # fmt: skip
        print(f"{'':>7} covers {r['encounter']['covers']}")
        if r["clean"]["reach_an_obstacle"]:
            print(f"{'':>7} without an attack too: {r['clean']['reach_an_obstacle']} of {r['clean']['starts']} clean "
                  f"flights from the start box reach an obstacle (clearance {r['clean']['min_clearance']:.3f})")  # fmt: skip
    print(f"wrote {Path(args.out) / 'verify.json'} and figures/ in {doc['wall_s']:.0f} s")
    if unsound:
        print(f"certify: SOUNDNESS VIOLATION on pattern(s) {unsound}: a trajectory left the certified boxes", flush=True)
        return 3
    return 0

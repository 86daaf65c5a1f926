"""Where `certify verify` loses the tube: per step, one unsplit start box (±0.05 around
(0.5, 2.5, 5.5)), β = 0.05, faithful mode, one obstacle, the width of the certified position box
and of the certified displacement (the limited step) beside the spread (max - min per coordinate)
of the same quantities over sampled attacked trajectories (the baseline, measured in the same
run: 4,000 trajectories, half bang-bang biases). The ratio is certified displacement width over
sampled displacement spread (the largest coordinate); the run stops where a bound fails.
--pieces sets the pieced step (certify.reach.pieces; 0: the unsplit step only). With
--adversarial K1,K2,... it also prints, at those steps, the spread an attack reaches (per
coordinate, max - min of the true position and displacement over attacks that each maximise or
minimise one coordinate by gradient through the torch port: 24 restarts x 60 Adam steps), a
lower bound on the true reachable spread that random sampling underestimates. With --components
it also prints, per step, where the step's enclosure is lost: the certified action and the
certified unlimited step (the field before the kinematic limits, as the verifier bounds it: CROWN,
affine field, pieces) beside their true ranges over the same perceived box (20,000 uniform points
and its corners, flown through the actor as the env runs it and the torch port of the field),
and the limited step beside the sampled reachable spread.

With --angles (use it with --pieces 0: one row per step) it prints, for each step where the
limits' directed form runs (certify.reach.step_interval._directed), the width of the previous
step's heading as re-derived from its box (φ_p) beside the width of the heading this step
certifies, and the ratio of the next step's φ_p to it: what the next step loses by re-deriving
the angle from the box instead of carrying it.

    python bench/verify_overestimation.py [--policy policies/ddpg] [--patterns 0,5] [--steps 50]
                                          [--pieces 4] [--adversarial 1,10] [--components] [--angles]
"""

from __future__ import annotations

import argparse
import platform

import numpy as np
import torch

from certify.reach.actor_bounds import for_policy
from certify.reach.affine import Aff, Symbols
from certify.reach.domains.affine_forms import KEEP_SYMBOLS
from certify.reach.interval import Interval, Unbounded
from certify.reach.observed import observed_action
from certify.reach.order_reduction import reduce_order
from certify.reach.sampling import policy_for, sampled
from certify.reach.scenario import Scenario
from certify.reach.search import attacked_port
from certify.reach.step_torch import flow_velocity as port_velocity
from certify.reach.verifier import ACTOR_SPLITS, PIECES, clearance_lower, step_sets


def _components(sc, bundle, bounds, pos, prev, k: int, pieces: int, step_width: np.ndarray, sampled_step: np.ndarray):
    """One line: the certified action and unlimited step over step k's perceived set beside their
    ranges over its box (dense sampling), and the limited step beside the sampled spread."""
    cfg = sc.env
    beta = Interval(np.full(pos.lo.shape, -sc.beta), np.full(pos.lo.shape, sc.beta))
    perceived = pos + Aff.from_interval(beta, pos.sym)
    centres, vels = sc.obstacles(k)
    act = observed_action(bounds, perceived, centres, vels, ACTOR_SPLITS)
    _, unlimited = step_sets(sc, bounds, pos, prev, k, pieces, limit=lambda step, prev, cfg: step)
    box = perceived.interval()
    rng = np.random.default_rng([k, 0xB0C5])
    q = box.lo[0] + rng.random((20000, 3)) * (box.hi[0] - box.lo[0])
    q[:8] = [[(box.lo[0], box.hi[0])[(j >> i) & 1][i] for i in range(3)] for j in range(8)]
    obs = np.concatenate([np.asarray(cfg.goal) - q, centres[0] - q, np.broadcast_to(vels[0], q.shape)], 1)
    a = policy_for(bundle.actor, "float32")(obs).astype(np.float64)
    params = cfg.action_low + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (cfg.action_high - cfg.action_low)
    t = [torch.as_tensor(x, dtype=torch.float64) for x in (q, np.asarray(cfg.goal, float), centres[0], vels[0])]
    with torch.no_grad():
        v = port_velocity(*t, *torch.as_tensor(params).T, sc.radius, cfg).numpy() * cfg.dt
    def w(x):
        return np.round(x, 4).tolist()
    print(f"       action: certified {w(act.width[0])}, over the box {w(np.ptp(a, axis=0))} | unlimited step: certified "
          f"{w(unlimited.width[0])}, over the box {w(np.ptp(v, axis=0))} | limited step: certified {w(step_width)}, "
          f"sampled {w(sampled_step)}")  # fmt: skip


def _pattern(bundle, env_cfg, bounds, pattern: int, steps: int, rows: int, pieces: int, components: bool = False) -> None:
    sc = Scenario(env_cfg, pattern, (0.5, 2.5, 5.5), 0.05, 0.05, steps)
    traj = sampled(sc, bundle.actor, rows, seed=0)
    P = traj["positions"]
    tube = np.nanmax(np.nanmax(P, axis=0) - np.nanmin(P, axis=0), axis=1)  # (H + 1,) widest coordinate
    print(f"\npattern {pattern}: the sampled tube over steps 0..{steps} is {tube.min():.3f}-{tube.max():.3f} wide; "
          f"sampled minimum clearance {np.nanmin(traj['clearances']):.3f}")  # fmt: skip
    lo, hi = sc.start_box()
    pos, prev = Aff.from_interval(Interval(lo[None].astype(float), hi[None].astype(float)), Symbols()), None
    print("  step | box width (max coord) | sampled spread | certified step width | "
          "sampled step spread | ratio | clearance bound | sampled min clearance")  # fmt: skip
    for k in range(steps):
        try:
            _STEP[0] = k + 1
            nxt, st = step_sets(sc, bounds, pos, prev, k, pieces)
        except Unbounded as e:
            print(f"  step {k + 1}: the bound fails ({e})")
            return
        before = (pos, prev)
        pos, prev = reduce_order([nxt, st], KEEP_SYMBOLS)
        box, sbox = pos.interval(), st.interval()
        d = P[:, k + 1] - P[:, k]
        spread = np.nanmax(P[:, k + 1], 0) - np.nanmin(P[:, k + 1], 0)
        sspread = np.nanmax(d, 0) - np.nanmin(d, 0)
        sw = (sbox.hi - sbox.lo)[0]
        clear = clearance_lower(sc, box, k + 1)[0]
        print(f"  {k + 1:3d} | {np.max(box.hi - box.lo):.4f} | {np.max(spread):.4f} | {np.max(sw):.4f} | "
              f"{np.max(sspread):.4f} | {np.max(sw) / max(np.max(sspread), 1e-12):6.1f} | {clear:.3f} | "
              f"{np.nanmin(traj['clearances'][:, k + 1]):.3f}")  # fmt: skip
        if components:
            try:
                _components(sc, bundle, bounds, *before, k, pieces, sw, sspread)
            except Unbounded as e:
                print(f"       (the unlimited step cannot be bounded: {e})")
        if not clear > 0:
            print(f"  step {k + 1}: the clearance bound reaches 0")
            return


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="policies/ddpg")
    ap.add_argument("--patterns", default="0,5")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--samples", type=int, default=4000)
    ap.add_argument("--pieces", type=int, default=PIECES)
    ap.add_argument("--adversarial", default="", help="steps at which to print the spread attacks reach")
    ap.add_argument("--components", action="store_true", help="per step, where the step's enclosure is lost")
    ap.add_argument("--angles", action="store_true", help="the previous heading re-derived against the one certified")
    a = ap.parse_args()
    if a.angles:
        _log_angles()
    torch.set_num_threads(1)
    bundle, env_cfg, bounds = for_policy(a.policy)
    print(f"{a.policy}, {platform.machine()}, Python {platform.python_version()}, torch {torch.__version__}; "
          f"pieces {a.pieces}")  # fmt: skip
    for p in (int(x) for x in a.patterns.split(",")):
        _pattern(bundle, env_cfg, bounds, p, a.steps, a.samples, a.pieces, a.components)
        if a.angles:
            _print_angles()
        for k in (int(x) for x in a.adversarial.split(",") if x):
            pos, step = _adversarial_spread(bundle.actor, Scenario(env_cfg, p, (0.5, 2.5, 5.5), 0.05, 0.05, k))
            print(f"  step {k}: attacks reach a position spread {np.round(pos, 4).tolist()} and a displacement "
                  f"spread {np.round(step, 4).tolist()}")  # fmt: skip


_ANGLES: list[tuple[str, int, float]] = []
_STEP = [0]  # the step _pattern is bounding


def _log_angles() -> None:
    """Wrap the directed limit's two angle steps to log their widths (the bounds are unchanged)."""
    from certify.reach import step_interval as si

    def width(v) -> float:
        iv = v.interval() if hasattr(v, "interval") else v
        return float(np.max(iv.hi - iv.lo))

    turn, rounding = si._turn, si._with_angle_rounding

    def logged_turn(prev, step):
        out = turn(prev, step)
        _ANGLES.append(("phi_p", _STEP[0], width(out[0])))
        return out

    def logged_rounding(head, ref):
        out = rounding(head, ref)
        _ANGLES.append(("head", _STEP[0], width(out)))
        return out

    si._turn, si._with_angle_rounding = logged_turn, logged_rounding


def _print_angles() -> None:
    pairs = [(a[1], a[2], b[2]) for a, b in zip(_ANGLES, _ANGLES[1:], strict=False) if a[0] == "phi_p" and b[0] == "head"]
    print("  step | previous heading re-derived from its box (φ_p) | heading certified | the next step's φ_p / it")
    for i, (k, phi, head) in enumerate(pairs):
        nxt = pairs[i + 1][1] / head if i + 1 < len(pairs) and pairs[i + 1][0] == k + 1 and head > 0 else float("nan")
        print(f"  {k:4d} | {phi:.4f} | {head:.4f} | {nxt:.2f}")
    _ANGLES.clear()


def _adversarial_spread(actor, sc: Scenario, restarts: int = 24, iterations: int = 60):
    """Per coordinate, max - min over attacks (start in the box, ||b_t||∞ <= β) of the true
    position and displacement at step sc.horizon, each extreme found by gradient through the
    torch port (certify.reach.step_torch; equal to the env to 1e-9)."""
    K = sc.horizon
    spread = {}
    for which in (0, 1):
        for j in range(3):
            ends = []
            for sign in (1.0, -1.0):
                with torch.random.fork_rng():
                    torch.manual_seed(j)
                    u = torch.randn(restarts, 3, dtype=torch.float64).requires_grad_(True)
                    w = torch.randn(restarts, K, 3, dtype=torch.float64).requires_grad_(True)
                opt = torch.optim.Adam([u, w], lr=0.3)
                for _ in range(iterations):
                    *_, (_, pos, prev) = attacked_port(sc, actor, u, w, K)
                    val = sign * (pos, prev)[which][:, j]
                    opt.zero_grad()
                    (-val.sum()).backward()
                    opt.step()
                ends.append(sign * float(val.detach().max()))
            spread[which, j] = ends[0] - ends[1]
    return [spread[0, j] for j in range(3)], [spread[1, j] for j in range(3)]


if __name__ == "__main__":
    main()

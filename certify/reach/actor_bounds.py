"""Sound bounds of the actor's action over a box of perceived positions, as the env runs it.

The env feeds the float64 observation [goal - P̃, c - P̃, v] to the actor in float32 (cast,
normalise, Linear/ReLU layers, tanh). The exact real map P̃ -> pre-tanh output is bounded by
CROWN (auto_LiRPA through common.lirpa_compat, in float64) on a network whose first layer is the
observation and the normaliser folded together (so the correlation between goal - P̃ and c - P̃
is kept: a box on the observation would lose it); then widened by a bound on the float32
evaluation's own error (the cast and the normaliser's two roundings as an input error, the layers
by common.lirpa_compat.float32_error_bound), doubled to cover CROWN's float64 rounding too (as
common.lirpa_compat.sound_output_bounds argues); then tanh, widened by four float32 ulps.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from common.lirpa_compat import U32, float32_error_bound, lirpa, plain_layers

from .interval import Interval

TANH32_MARGIN = 4 * 2.0**-24  # |tanh| < 1: four float32 ulps of it
PRECISIONS = {"float32": (2.0**-24, TANH32_MARGIN), "float64": (2.0**-53, 4 * 2.0**-53)}


class ActorBounds:
    """bounds(P̃ box, centre, velocity) -> Interval (B, 3) of the action in [-1, 1]^3."""

    def __init__(self, actor: torch.nn.Module, goal, method: str = "CROWN", precision: str = "float32") -> None:
        """precision: how the closed loop evaluates the actor. float32 is the env's NumpyPolicy;
        its rigorous forward-error bound (any summation order) is about 2e-2 on this project's
        2x128 actors' pre-tanh outputs, a floor under every step's action bound. float64 is a
        controller that runs the same weights in float64 (the bound falls to about 1e-11)."""
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
        self.precision = precision
        self.u, self.tanh_margin = PRECISIONS[precision]
        # in float32 the evaluation margin is >= 2^29 times CROWN's own float64 rounding (see
        # common.lirpa_compat.sound_output_bounds); in float64 it is not, and this absolute
        # margin covers CROWN's rounding instead (an assumption: measured errors are < 1e-12)
        self.crown_margin = 0.0 if precision == "float32" else 1e-9
        body = list(actor.body.children())
        if not isinstance(body[-1], torch.nn.Tanh):
            raise ValueError("the verifier expects an actor whose body ends in Tanh")
        pre = torch.nn.Sequential(*[copy.deepcopy(m) for m in body[:-1]])
        self.layers = plain_layers(pre)
        self.mean = actor.normalizer.mean.detach().double().numpy()
        self.std = actor.normalizer.std.detach().double().numpy()
        d = self.mean.shape[0]
        if d != 9:
            raise ValueError(f"the verifier expects the one-obstacle observation (9 entries), got {d}")
        self.goal = np.asarray(goal, dtype=np.float64)
        # z = (P̃, c, v) -> (obs - mean) / std with obs = (goal - P̃, c - P̃, v)
        m = np.zeros((9, 9))
        m[0:3, 0:3] = -np.eye(3)
        m[3:6, 0:3], m[3:6, 3:6] = -np.eye(3), np.eye(3)
        m[6:9, 6:9] = np.eye(3)
        first = torch.nn.Linear(9, 9).double()
        with torch.no_grad():
            first.weight.copy_(torch.as_tensor(m / self.std[:, None]))
            first.bias.copy_(torch.as_tensor((np.concatenate([self.goal, np.zeros(6)]) - self.mean) / self.std))
        self.model = torch.nn.Sequential(first, *[m.double() for m in pre.children()]).eval()
        if method not in ("IBP", "CROWN"):
            raise ValueError(f"method must be IBP or CROWN, got {method!r}")
        self.method = method
        self._al = lirpa()
        with torch.random.fork_rng():
            self._bounded = self._al.BoundedModule(self.model, torch.zeros(1, 9, dtype=torch.float64), verbose=False)

    def observation_box(self, pos: Interval, centre: np.ndarray, vel: np.ndarray) -> Interval:
        c, v = np.broadcast_to(centre, pos.lo.shape), np.broadcast_to(vel, pos.lo.shape)
        goal = self.goal - pos
        rel = Interval.point(c) - pos
        return Interval(np.concatenate([goal.lo, rel.lo, v], 1), np.concatenate([goal.hi, rel.hi, v], 1))

    def _crown(self, pos: Interval, centre: np.ndarray, vel: np.ndarray, linear: bool):
        B = pos.lo.shape[0]
        z_lo = np.concatenate([pos.lo, np.broadcast_to(centre, (B, 3)), np.broadcast_to(vel, (B, 3))], 1)
        z_hi = np.concatenate([pos.hi, np.broadcast_to(centre, (B, 3)), np.broadcast_to(vel, (B, 3))], 1)
        mid, half = 0.5 * (z_lo + z_hi), 0.5 * (z_hi - z_lo)
        half = half + 4.0 * np.spacing(np.abs(mid) + half)  # x ± eps, rounded, still covers the box
        x, e = torch.as_tensor(mid), torch.as_tensor(half)
        ptb = self._al.PerturbationLpNorm(norm=np.inf, x_L=x - e, x_U=x + e)
        kw = {}
        if linear:
            out, inp = self._bounded.output_name[0], self._bounded.input_name[0]
            kw = {"return_A": True, "needed_A_dict": {out: [inp]}}
        res = self._bounded.compute_bounds(x=(self._al.BoundedTensor(x, ptb),), method=self.method, **kw)
        if not linear:
            return res[0].detach(), res[1].detach(), None
        lb, ub, A = res
        return lb.detach(), ub.detach(), A[out][inp]

    def float32_margin(self, pos: Interval, centre: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """(B, 3): a bound on |pre-tanh output as the chosen precision computes it - its exact
        value| over the box."""
        obs = self.observation_box(pos, centre, vel)
        mag = np.maximum(np.abs(obs.lo), np.abs(obs.hi))
        dev = np.maximum(np.abs(obs.lo - self.mean), np.abs(obs.hi - self.mean))
        u = self.u
        cast = mag * U32 * 1.01 if self.precision == "float32" else 0.0  # the float64 observation, cast
        err0 = (cast + (dev + mag * u) * 2.01 * u) / self.std  # then subtract the mean, divide by std
        z = Interval((obs.lo - self.mean) / self.std, (obs.hi - self.mean) / self.std)
        return 2.0 * float32_error_bound(self.layers, z.lo - err0, z.hi + err0, err0, u)

    def affine(self, pos, centre: np.ndarray, vel: np.ndarray, splits: int = 3):
        """The action as an affine value in the perceived position's own symbols (pos: an Aff
        (B, 3)), so it keeps its dependency on the position.

        The box is cut into splits³ sub-boxes; CROWN gives linear bounds L_j <= pre <= U_j on
        each. With one slope S for the whole box (the mean of the sub-boxes' ½(L_j + U_j)
        slopes), pre(x) - S·x lies on sub-box j within [(L_j - S)(x), (U_j - S)(x)], bounded by
        interval arithmetic there; the union over j is an offset interval [o_lo, o_hi], and
        pre(x) = S·x + mid(o) ± rad(o) on the whole box. The offset's radius, the evaluation
        margin and tanh's become fresh symbols. Cost: one CROWN call on B·splits³ sub-boxes."""
        from .affine import stack as aff_stack

        box = pos.interval()
        B = box.lo.shape[0]
        t = np.arange(splits + 1) / splits
        edges = box.lo[:, :, None] + (box.hi - box.lo)[:, :, None] * t  # (B, 3, splits + 1)
        edges[:, :, 0], edges[:, :, -1] = box.lo, box.hi  # adjacent cells share their float edges
        idx = np.stack(np.meshgrid(*[np.arange(splits)] * 3, indexing="ij"), -1).reshape(-1, 3)  # (m, 3)
        m = idx.shape[0]
        ax = np.arange(3)[None, :]
        c_lo = edges[:, ax, idx]  # (B, m, 3)
        c_hi = edges[:, ax, idx + 1]
        sub = Interval(c_lo.reshape(B * m, 3), c_hi.reshape(B * m, 3))
        _, _, A = self._crown(sub, centre, vel, linear=True)
        lA, uA = A["lA"].detach().numpy(), A["uA"].detach().numpy()  # (B·m, 3, 9)
        const = np.concatenate([np.broadcast_to(centre, sub.lo.shape), np.broadcast_to(vel, sub.lo.shape)], 1)
        lb = A["lbias"].detach().numpy() + np.einsum("boi,bi->bo", lA[:, :, 3:], const)
        ub = A["ubias"].detach().numpy() + np.einsum("boi,bi->bo", uA[:, :, 3:], const)
        lx, ux = lA[:, :, :3], uA[:, :, :3]
        slope = (0.5 * (lx + ux)).reshape(B, m, 3, 3).mean(axis=1)  # (B, out, in)
        s_rep = np.repeat(slope, m, axis=0)
        lo_off = _affine_box(lx - s_rep, lb, sub, lower=True).reshape(B, m, 3).min(axis=1)
        hi_off = _affine_box(ux - s_rep, ub, sub, lower=False).reshape(B, m, 3).max(axis=1)
        parts = []
        for j in range(3):
            v = pos[:, 0].scale(slope[:, j, 0]) + pos[:, 1].scale(slope[:, j, 1]) + pos[:, 2].scale(slope[:, j, 2])
            parts.append(v + 0.5 * (lo_off[:, j] + hi_off[:, j]))
        pre = aff_stack(parts)
        err = self.float32_margin(box, centre, vel)
        rad = 0.5 * (hi_off - lo_off) * (1 + 1e-12) + 1e-300
        pre = pre._with_fresh(rad + err + self.crown_margin + 1e-12)
        a = pre.tanh()
        a = a.widened(self.tanh_margin)
        # the action also lies in the union of the sub-boxes' interval bounds (and float32
        # tanh in [-1, 1], so the env's clip is the identity on it): elementwise, the interval
        # where it is far tighter
        lo_iv = _affine_box(lx, lb, sub, lower=True).reshape(B, m, 3).min(axis=1)
        hi_iv = _affine_box(ux, ub, sub, lower=False).reshape(B, m, 3).max(axis=1)
        iv = Interval(np.maximum(np.tanh(lo_iv - err - self.crown_margin) - 4e-16 - self.tanh_margin, -1.0),
                      np.minimum(np.tanh(hi_iv + err + self.crown_margin) + 4e-16 + self.tanh_margin, 1.0))  # fmt: skip
        return a.intersect(iv.lo, iv.hi, wider=2.0)

    def bounds(self, pos: Interval, centre: np.ndarray, vel: np.ndarray) -> Interval:
        """The action's bounds (B, 3) over a box of perceived positions (B, 3)."""
        lb, ub, _ = self._crown(pos, centre, vel, linear=False)
        err = self.float32_margin(pos, centre, vel)
        m = err + self.crown_margin
        a = Interval(lb.numpy() - m, ub.numpy() + m).tanh()
        return Interval(np.maximum(a.lo - self.tanh_margin, -1.0), np.minimum(a.hi + self.tanh_margin, 1.0))


def _affine_box(A: np.ndarray, b: np.ndarray, box: Interval, lower: bool) -> np.ndarray:
    """min (lower) or max over each box (R, 3) of A x + b, A (R, out, 3), b (R, out), with
    outward rounding. Returns (R, out)."""
    pick_lo = (A >= 0) if lower else (A < 0)
    x = np.where(pick_lo, box.lo[:, None, :], box.hi[:, None, :])
    v = np.einsum("roi,roi->ro", A, x) + b
    slack = 8 * 2.0**-53 * (np.einsum("roi,roi->ro", np.abs(A), np.abs(x)) + np.abs(b)) + 1e-300
    return v - slack if lower else v + slack


def for_policy(path, precision: str = "float32"):
    """(bundle, the env config the verifier flies it in, its ActorBounds) for a checkpoint path."""
    from agents.checkpoint import load_policy

    from .scenario import faithful_env

    bundle = load_policy(path)
    env_cfg = faithful_env(bundle.env_config)
    return bundle, env_cfg, ActorBounds(bundle.actor, env_cfg.goal, precision=precision)

"""The two other forms of the kinematic limits (certify.reach.regimes) hold the env's limit_step:
the turned-back form contains every sampled limited step, and every sampled limited step lies in
one of the regime branches of its row; the same check on a form built for a limit of another size
(a planted wrong formula) turns red."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from certify.reach import regimes as R
from certify.reach.affine import Aff, Symbols
from certify.reach.interval import Interval, Unbounded
from envs import EnvConfig
from envs.flow_field import limit_step


def _pair(rng, kind: str, steep: bool):
    """(step set, previous-step set, sampled steps (n, 3), sampled previous steps): a previous
    displacement near (0.06, 0.1, 0.02) (steep: pointing down at about 70 degrees) and a step
    turned and tilted from it by up to 0.5 rad, boxes 0.001-0.011 wide."""
    prev_c = rng.normal(size=3) * 0.03 + np.array([0.06, 0.1, -0.3 if steep else 0.02])
    t = rng.uniform(-0.5, 0.5)
    c, s = np.cos(t), np.sin(t)
    step_c = np.array([c * prev_c[0] - s * prev_c[1], s * prev_c[0] + c * prev_c[1],
                       prev_c[2] + rng.normal() * (0.15 if steep else 0.05)])  # fmt: skip
    w = 0.001 + 0.01 * rng.random()
    lo_s, hi_s = step_c - w * rng.random(3), step_c + w * rng.random(3)
    lo_p, hi_p = prev_c - 0.5 * w * rng.random(3), prev_c + 0.5 * w * rng.random(3)
    ss = lo_s + rng.random((300, 3)) * (hi_s - lo_s)
    pp = lo_p + rng.random((300, 3)) * (hi_p - lo_p)
    step, prev = Interval(lo_s[None], hi_s[None]), Interval(lo_p[None], hi_p[None])
    if kind == "affine":
        sym = Symbols()
        step, prev = Aff.from_interval(step, sym), Aff.from_interval(prev, sym)
    return step, prev, ss, pp


def _env(ss, pp, cfg):
    return limit_step(ss, pp, np.ones(len(ss), bool), cfg.climb_angle_min, cfg.climb_angle_max, True,
                      cfg.max_turn_per_step, cfg.max_climb_change_per_step)  # fmt: skip


def _violations(form, kind: str, formula_cfg) -> tuple[int, int, int]:
    """(sampled limited steps outside the form, cases bounded, cases where a limit binds) over
    80 cases; the env always runs the default config."""
    rng = np.random.default_rng(7)
    cfg = EnvConfig()
    outside = bounded = binding = 0
    for trial in range(80):
        step, prev, ss, pp = _pair(rng, kind, steep=trial % 3 == 0)
        try:
            held = form(step, prev, formula_cfg)
        except Unbounded:
            continue
        exact = _env(ss, pp, cfg)
        bounded += 1
        binding += int(np.any(np.abs(exact - ss) > 1e-9))
        outside += int(np.sum(~held(exact)))
    return outside, bounded, binding


def _turned_back(step, prev, cfg):
    b = R.turned_back(step, prev, cfg)
    return lambda x: np.all((b.lo[0] <= x) & (x <= b.hi[0]), axis=1)


def _branches(step, prev, cfg):
    parts = [out for rows, out in R.regime_branches(step, prev, cfg) if rows[0]]
    return lambda x: np.any([np.all((o.lo[0] <= x) & (x <= o.hi[0]), axis=1) for o in parts], axis=0)


@pytest.mark.parametrize("kind", ["interval", "affine"])
@pytest.mark.parametrize("form", [_turned_back, _branches], ids=["turned_back", "regime_branches"])
def test_every_sampled_limited_step_lies_in_the_form(form, kind):
    outside, bounded, binding = _violations(form, kind, EnvConfig())
    assert outside == 0
    assert bounded >= 60 and binding >= 20  # the binding regimes were exercised, not only the identity


@pytest.mark.parametrize("form", [_turned_back, _branches], ids=["turned_back", "regime_branches"])
def test_a_form_built_for_another_limit_is_caught(form):
    cfg = EnvConfig()
    wrong = dataclasses.replace(cfg, max_turn_per_step=0.5 * cfg.max_turn_per_step,
                                max_climb_change_per_step=0.5 * cfg.max_climb_change_per_step)  # fmt: skip
    outside, _, _ = _violations(form, "affine", wrong)
    assert outside > 0


def test_a_step_inside_every_limit_is_one_branch_the_step_itself():
    cfg = EnvConfig()
    sym = Symbols()
    prev = Aff.from_interval(Interval(np.array([[0.06, 0.1, 0.02]]), np.array([[0.0601, 0.1001, 0.0201]])), sym)
    step = Aff.from_interval(Interval(np.array([[0.06, 0.1, 0.02]]), np.array([[0.0602, 0.1002, 0.0202]])), sym)
    parts = R.regime_branches(step, prev, cfg)
    assert len(parts) == 1 and parts[0][1] is step

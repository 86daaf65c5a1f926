"""Numbers with a confident label must earn it: sound bounds contain what the float32 network
computes (zero tolerance), lower bounds never exceed the true constant, LipSDP never aborts, and W1
refuses what it cannot compute and never overflows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from certify.bounds import lipschitz as lip
from certify.stats.episode_bootstrap import w1_upper_bound_episodes
from certify.stats.wasserstein import w1

ROOT = Path(__file__).resolve().parents[1]


_seq = lip.as_module


def _curad_actor_layers():
    from agents.checkpoint import load_policy

    return lip.actor_layers(load_policy(ROOT / "policies" / "curad").actor)


def _big_layers():
    rng = np.random.default_rng(0)
    sizes = [9, 64, 64, 3]
    layers = [(rng.standard_normal((sizes[i + 1], sizes[i])) * 3, rng.standard_normal(sizes[i + 1]) * 50)
              for i in range(3)]  # fmt: skip
    return layers  # outputs of order 1e4


@pytest.mark.parametrize("make", [_curad_actor_layers, _big_layers], ids=["curad-actor", "outputs-1e4"])
@pytest.mark.parametrize("method", ["IBP", "CROWN"])
@pytest.mark.parametrize("radius", [0.5, 1e-4, 0.0])  # small boxes: CROWN is exact there, rounding decides
def test_sound_bounds_contain_every_sampled_float32_output_with_zero_tolerance(make, method, radius):
    from common.lirpa_compat import sound_output_bounds

    net = _seq(make())
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(16, 9, generator=gen) * 5
    r = torch.full((9,), radius)
    lb, ub = sound_output_bounds(net, x, r, method=method)
    with torch.no_grad():
        pts = x[:, None, :] + (2 * torch.rand(16, 2000, 9, generator=gen) - 1) * r
        corners = x[:, None, :] + torch.sign(torch.randn(16, 500, 9, generator=gen)) * r
        for p in (pts, corners, x[:, None, :]):
            y = net(p).double()
            assert (y >= lb[:, None, :]).all() and (y <= ub[:, None, :]).all()
    with torch.no_grad():
        y = net(x).double()
    assert float((ub - lb).max()) <= 2 * float(y.abs().max()) + 100 * radius * 1e3  # and not absurdly wide


def test_the_float32_error_bound_covers_the_real_rounding_and_is_not_zero():
    from common.lirpa_compat import float32_error_bound

    layers = _big_layers()
    net = _seq(layers)
    x = torch.randn(64, 9, dtype=torch.float32) * 5
    exact = lip.forward([(w.astype(np.float32).astype(np.float64), b.astype(np.float32).astype(np.float64))
                         for w, b in layers], x.double())  # fmt: skip
    with torch.no_grad():
        err = (net(x).double() - exact).abs().numpy()
    bound = float32_error_bound([(w.astype(np.float32).astype(np.float64), b.astype(np.float32).astype(np.float64))
                                 for w, b in layers], x.double().numpy(), x.double().numpy())  # fmt: skip
    assert np.all(err <= bound) and err.max() > 0


def test_the_empirical_lower_bound_never_exceeds_the_constant_at_a_relu_kink():
    # f(x) = 3 relu(x + 10) - 2 relu(x) + 2 relu(-x): slope 1 on (-10, inf), -2 below; Lipschitz 2.
    # Autograd at x = 0 (relu'(0) = 0) reads 3, the slope of no linear piece.
    layers = [(np.array([[1.0], [1.0], [-1.0]]), np.array([10.0, 0.0, 0.0])), (np.array([[3.0, -2.0, 2.0]]), np.zeros(1))]
    near = lip.empirical_lower_bound(layers, np.zeros((4, 1)), np.array([-1.0]), np.array([1.0]), starts=8, steps=5)
    assert near.value <= 2.0 and near.value == pytest.approx(1.0)
    wide = lip.empirical_lower_bound(layers, np.zeros((4, 1)), np.array([-20.0]), np.array([20.0]), starts=64, steps=20)
    assert wide.value == pytest.approx(2.0)


# Random networks (the generator of /tmp exploration, fixed here) whose solver multipliers leave
# the hidden block of the LMI indefinite: raising rho alone cannot repair them.
def _random_net(seed):
    rng = np.random.default_rng(seed)
    sizes = [int(rng.integers(2, 6))] + [int(rng.integers(2, 12)) for _ in range(int(rng.integers(1, 3)))] + [1]
    return [(rng.standard_normal((sizes[i + 1], sizes[i])) * rng.uniform(0.1, 3), rng.standard_normal(sizes[i + 1]))
            for i in range(len(sizes) - 1)]  # fmt: skip


@pytest.mark.parametrize("seed", [187, 277])  # seeds 0..299 that need the repair with SCS 3.3.2 (251 did with older SCS)
def test_lipsdp_repairs_the_multipliers_where_raising_rho_cannot(seed):
    layers = _random_net(seed)
    b = lip.lipsdp_neuron(layers)
    assert b.detail["multiplier_shift"] > 0  # the case the repair exists for
    low = lip.empirical_lower_bound(layers, np.zeros((0, layers[0][0].shape[1])), -5 * np.ones(layers[0][0].shape[1]),
                                    5 * np.ones(layers[0][0].shape[1]), starts=128, steps=30)  # fmt: skip
    assert low.value <= b.value <= lip.product_of_norms(layers).value * (1 + 1e-9)


def test_lipsdp_falls_back_to_the_product_of_norms_with_the_reason(monkeypatch):
    import cvxpy as cp

    def broken(self, *a, **k):
        raise cp.error.SolverError("solver exploded")

    monkeypatch.setattr(cp.Problem, "solve", broken)
    layers = _random_net(3)
    b = lip.lipsdp_or_fallback(layers)
    assert b.kind == "sound upper bound" and "LipSDP failed" in b.method
    assert b.value == pytest.approx(lip.product_of_norms(layers).value)
    assert len(b.detail["lipsdp_failures"]) == 2 and "solver exploded" in b.detail["lipsdp_failures"][0]


def test_w1_does_not_overflow_and_refuses_what_it_cannot_compute():
    assert w1([0.0, 1.0], [1.0], [1e308, 1e308]) == pytest.approx(0.5)
    assert w1([1e308, -1e308], [0.0, 0.0]) == pytest.approx(1e308)
    assert w1([3e300], [-3e300]) == pytest.approx(6e300)
    with pytest.raises(OverflowError):
        w1([1.7e308], [-1.7e308])
    for bad in (np.zeros((3, 2)), np.array([1 + 1j, 2]), ["a", "b"], [np.nan, 1.0], []):
        with pytest.raises(ValueError):
            w1(bad, [0.0, 1.0])
    with pytest.raises(ValueError):
        w1_upper_bound_episodes(np.zeros((4, 2)), [2, 2], np.zeros(4), [2, 2])

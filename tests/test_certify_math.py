"""The certificate's math: W1, Lipschitz brackets, LipSDP, auto_LiRPA, Rademacher, telescoping."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio
import scipy.stats as ss
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.checkpoint import load_policy
from agents.w1_loss import w1_torch
from certify.attacks.threats import Threat, ThreatContext
from certify.bounds import lipschitz as lip
from certify.bounds.certificate import EXACT, Term, TermId, c0, certificate_for_attack, term_value, verdict
from certify.bounds.telescoping import occupancy, telescoping_bound, telescoping_td
from certify.runner.collect import collect
from certify.stats.rademacher import concentration_term, empirical_rademacher, massart_bound
from certify.stats.wasserstein import w1

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "lipsdp_random_weights.mat"

samples = st.lists(st.floats(-100, 100, allow_nan=False, width=32), min_size=1, max_size=40)


@settings(max_examples=300, deadline=None)
@given(x=samples, y=samples, data=st.data())
def test_w1_equals_scipy_with_ties_weights_and_unequal_sizes(x, y, data):
    x = np.round(np.array(x), 1)  # rounding makes ties common
    y = np.round(np.array(y), 1)
    assert w1(x, y) == pytest.approx(ss.wasserstein_distance(x, y), rel=1e-9, abs=1e-9)
    wx = np.array(data.draw(st.lists(st.floats(0.01, 10), min_size=len(x), max_size=len(x))))
    wy = np.array(data.draw(st.lists(st.floats(0.01, 10), min_size=len(y), max_size=len(y))))
    assert w1(x, y, wx, wy) == pytest.approx(ss.wasserstein_distance(x, y, wx, wy), rel=1e-9, abs=1e-9)


def test_w1_rejects_bad_input():
    with pytest.raises(ValueError):
        w1([], [1.0])
    with pytest.raises(ValueError):
        w1([np.nan], [1.0])
    with pytest.raises(ValueError):
        w1([1.0, 2.0], [1.0], x_weights=[1.0, -1.0])


@pytest.mark.parametrize("n,m", [(50, 50), (37, 91)])
def test_torch_w1_equals_the_exact_w1_and_its_gradient_matches_finite_differences(n, m):
    g = torch.Generator().manual_seed(n)
    x = torch.randn(n, generator=g, dtype=torch.float64, requires_grad=True)
    y = torch.randn(m, generator=g, dtype=torch.float64) + 0.3
    val = w1_torch(x, y)
    assert float(val.detach()) == pytest.approx(w1(x.detach().numpy(), y.numpy()), rel=1e-12)
    (grad,) = torch.autograd.grad(val, x)
    h = 1e-6
    for j in range(0, n, 7):
        e = torch.zeros(n, dtype=torch.float64)
        e[j] = h
        fd = (w1_torch(x.detach() + e, y) - w1_torch(x.detach() - e, y)) / (2 * h)
        assert float(grad[j]) == pytest.approx(float(fd), abs=1e-6)


def _random_layers(sizes, seed):
    rng = np.random.default_rng(seed)
    return [
        (rng.normal(0, 1 / math.sqrt(a), (b, a)), rng.normal(0, 0.1, b))
        for a, b in zip(sizes[:-1], sizes[1:], strict=True)
    ]


def test_lipsdp_reproduces_the_published_example():
    weights = [np.asarray(w, dtype=np.float64) for w in sio.loadmat(DATA)["weights"].ravel()]
    layers = [(w, np.zeros(w.shape[0])) for w in weights]
    sdp = lip.lipsdp_neuron(layers, eps=1e-6)
    assert sdp.value == pytest.approx(36.482, abs=0.01)  # LipSDP-Neuron, published
    assert lip.product_of_norms(layers).value == pytest.approx(43.31, abs=0.01)
    lower = lip.empirical_lower_bound(layers, np.zeros((0, 2)), -5 * np.ones(2), 5 * np.ones(2))
    assert lower.value <= sdp.value


def test_lipsdp_is_exact_on_a_separable_network():
    # f(x) = Σ_i c_i relu(a_i x_i): ∇f = (c_i a_i 1[a_i x_i > 0])_i, so L = ||(c_i a_i)||_2 exactly
    a = np.array([1.5, -0.7, 2.0])
    c = np.array([0.4, 1.1, -0.9])
    layers = [(np.diag(a), np.zeros(3)), (c[None, :], np.zeros(1))]
    exact = float(np.linalg.norm(a * c))
    assert lip.lipsdp_neuron(layers, eps=1e-7).value == pytest.approx(exact, rel=1e-4)
    assert lip.lipsdp_neuron(layers, eps=1e-7).value >= exact * (1 - 1e-9)
    lower = lip.empirical_lower_bound(layers, np.zeros((0, 3)), -np.ones(3), np.ones(3))
    assert lower.value == pytest.approx(exact, rel=1e-9)


def test_lipschitz_lower_bound_never_exceeds_the_upper_bounds_on_random_and_trained_networks():
    nets = [_random_layers([9, 32, 32, 1], s) for s in range(3)]
    bundle = load_policy(ROOT / "policies" / "ddpg")
    nets.append(lip.critic_state_layers(bundle.critic))
    for layers in nets:
        d = layers[0][0].shape[1]
        lower = lip.empirical_lower_bound(
            layers, np.zeros((0, d)), -10 * np.ones(d), 10 * np.ones(d), starts=64, steps=20
        )
        prod = lip.product_of_norms(layers)
        assert lower.value <= prod.value
        if layers[0][0].shape[0] <= 32:
            assert lower.value <= lip.lipsdp_neuron(layers).value <= prod.value * (1 + 1e-6)


def test_folded_layers_compute_the_same_functions_as_the_modules():
    bundle = load_policy(ROOT / "policies" / "ar_alpha0.1")
    x = torch.randn(50, 9, dtype=torch.float64) * 4
    a = torch.zeros(50, 3)
    with torch.no_grad():
        q = bundle.critic(x.float(), a).double()
        pre = bundle.actor.body[:-1](bundle.actor.normalizer(x.float())).double()
    torch.testing.assert_close(lip.forward(lip.critic_state_layers(bundle.critic), x)[:, 0], q, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(lip.forward(lip.actor_layers(bundle.actor), x), pre, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("method", ["IBP", "CROWN", "CROWN-IBP"])
def test_auto_lirpa_bounds_contain_sampled_outputs(method):
    from common.lirpa_compat import output_bounds

    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(9, 64), torch.nn.ReLU(), torch.nn.Linear(64, 64), torch.nn.ReLU(), torch.nn.Linear(64, 3)
    )
    x = torch.randn(8, 9)
    eps = torch.full((9,), 0.2)
    lb, ub = output_bounds(net, x, eps, method=method)
    pts = x[:, None, :] + (2 * torch.rand(8, 4000, 9) - 1) * eps
    corners = x[:, None, :] + torch.sign(torch.randn(8, 500, 9)) * eps  # extreme points of the box
    with torch.no_grad():
        for p in (pts, corners):
            y = net(p)
            assert (y >= lb[:, None, :] - 1e-5).all() and (y <= ub[:, None, :] + 1e-5).all()
    assert (ub - lb).min() > 0
    with pytest.raises(ValueError):
        output_bounds(net, x, eps, method="alpha-CROWN")


def test_auto_lirpa_converts_a_graph_with_an_integer_list_attribute():
    # a Linear without a bias traces to a Transpose whose `perm` is an int-list attribute ("is"):
    # the shim's Node getter must call the getter kindOf names, not the setter of the same name
    from common.lirpa_compat import lirpa

    al = lirpa()
    torch.manual_seed(1)
    net = torch.nn.Sequential(torch.nn.Linear(5, 4, bias=False), torch.nn.ReLU(), torch.nn.Linear(4, 2))
    bounded = al.BoundedModule(net, torch.zeros(1, 5), verbose=False)
    x = torch.randn(3, 5)
    ptb = al.PerturbationLpNorm(norm=float("inf"), eps=0.1)
    lb, ub = bounded.compute_bounds(x=(al.BoundedTensor(x, ptb),), method="CROWN")
    with torch.no_grad():
        y = net(x[:, None, :] + (2 * torch.rand(3, 2000, 5) - 1) * 0.1)
    assert (y >= lb[:, None, :] - 1e-6).all() and (y <= ub[:, None, :] + 1e-6).all()


def test_importing_auto_lirpa_leaves_the_warning_filters_as_they_were_and_prints_no_deprecation():
    """auto_LiRPA's import calls warnings.simplefilter("once") for the whole process, and its
    @torch.jit.script decorators warn on torch 2.x: the shim undoes the first and drops the
    second (a fresh process: the import runs once per process)."""
    import subprocess
    import sys

    code = ("import warnings, torch, numpy; import common.lirpa_compat as lc; before = list(warnings.filters); "
            "lc.lirpa(); assert warnings.filters == before, 'filters changed'; print('ok')")  # fmt: skip
    r = subprocess.run([sys.executable, "-W", "default", "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)  # fmt: skip
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
    assert "torch.jit.script" not in r.stderr, r.stderr


def test_rademacher_terms():
    rng = np.random.default_rng(0)
    same = np.tile(rng.normal(size=200), (5, 1))  # identical policies: Rad = E σ·f / n, mean zero
    r = empirical_rademacher(same, draws=4000)
    assert abs(r["estimate"]) < 3 * np.abs(same).max() / math.sqrt(4000 * 200) * math.sqrt(200)
    spread = rng.normal(size=(20, 200))
    assert empirical_rademacher(spread)["estimate"] > empirical_rademacher(spread[:1])["estimate"]
    assert empirical_rademacher(spread)["estimate"] <= massart_bound(spread) + empirical_rademacher(spread)["mc_slack"]
    assert concentration_term(10.0, 100, 0.05) == pytest.approx(10 * math.sqrt(math.log(40) / 200))


def test_c0_and_verdicts_on_hand_made_inputs():
    assert c0(1.0, 2.0, 0.5, 3) == pytest.approx((1 + 0.5 + 0.25) + 2 * (0.5 + 0.25 + 0.125))
    assert verdict(2.0, 1.0) == {"verdict": "held", "tightness": 2.0}
    assert verdict(0.5, 1.0)["verdict"] == "VIOLATED"
    assert verdict(math.inf, 1.0)["verdict"].startswith("held (vacuous")


def test_certificate_arithmetic_on_hand_made_inputs():
    from certify.bounds.certificate import PopulationBounds
    from certify.stats.episode_bootstrap import W1Upper

    ra = np.array([1.0, 2.0, 3.0, 4.0])
    rk = np.array([2.0, 3.0, 4.0, 5.0])
    rad = {"upper_bound": 0.25, "draws": 10, "delta": 0.05, "k": 2}
    tb = {"bound": 5.0, "bound_mean_form": 1.5}
    pop = PopulationBounds(lower_a=1.0, upper_a=4.0, lower_k=2.5, upper_k=4.5, n_a=10, n_k=10, delta=0.05,
                           normal_half_width_a=0.5, mean_a=2.5, mean_k=3.5, bernstein_lower_a=0.0)  # fmt: skip
    tde = PopulationBounds(lower_a=1.5, upper_a=3.0, lower_k=3.0, upper_k=4.0, n_a=4, n_k=4, delta=0.05,
                           normal_half_width_a=0.5, mean_a=2.5, mean_k=3.5, bernstein_lower_a=0.0)  # fmt: skip
    cert = certificate_for_attack(attack="a", reference="k", returns_a=ra, returns_k=rk, delta_a=0.1,
                                 delta_a_upper=W1Upper(0.1, 0.3, 0.05, 1000, (4, 4)), lip_q_lower=2.0, lip_q_upper=3.0,
                                 lip_r_piecewise=1.0, rad=rad, support=(-6.0, 4.0), c_empirical=4.0, gamma=0.5,
                                 horizon=3, delta=0.05, telescoping=tb, population=pop, td_episodes=tde, beta_sum=0.2)  # fmt: skip
    out = json.loads(json.dumps(cert.to_dict()))  # as report.json holds it
    t = {x["id"]: x["value"] for x in out["terms"]}
    assert cert.value(TermId.EQ42) == term_value(out, TermId.EQ42) == t["eq42"]
    with pytest.raises(ValueError):
        Term("eq41_lower_constant", "a misspelt id", 1.0, EXACT)  # refused where it is made, not where it is read
    assert out["observed_gap"] == pytest.approx(1.0)
    conc = 4.0 * math.sqrt(math.log(40) / 8)
    c_low = c0(1.0, 2.0, 0.5, 3)
    assert t["eq41_lower_constants"] == pytest.approx(0.5 + c_low * 0.1 + conc)
    assert t["eq41_sound_constants"] == "inf"
    assert t["eq42"] == pytest.approx(0.5 + c_low * 0.1 + conc + c_low * 0.2)
    assert t["concentration_sound"] == pytest.approx(10.0 * math.sqrt(math.log(40) / 8))
    # W1 form + each TD-episode mean's largest distance to its bounds: max(1.0, 0.5) + max(0.5, 0.5)
    assert t["telescoping_population"] == pytest.approx(5.0 + 1.0 + 0.5)
    assert t["return_lower_bound"] == 1.0
    assert t["gap_upper_bound"] == pytest.approx(max(4.5 - 1.0, 4.0 - 2.5))
    assert t["delta_A_upper"] == 0.3
    assert out["bounds"]["telescoping_mean_form"]["verdict"] == "held"
    assert out["bounds"]["telescoping_mean_form"]["tightness"] == pytest.approx(1.5)
    kinds = {x["id"]: x["kind"] for x in out["terms"]}
    assert kinds["eq41_lower_constants"] == "rests on an unproved step"
    assert kinds["telescoping_w1"] == "sound upper bound"
    # a Hoeffding term holds with probability 1 - delta: statistical, whatever range it uses
    assert kinds["concentration_sound"] == "statistical"
    assert kinds["concentration_empirical"] == "estimate"
    assert kinds["telescoping_population"] == "statistical"
    assert kinds["return_lower_bound"] == kinds["gap_upper_bound"] == "statistical"
    assert kinds["delta_A_upper"] == "asymptotic (bootstrap; outside the union bound)"
    assert len({x["id"] for x in out["terms"]}) == len(out["terms"])  # ids are unique
    _the_report_holds_its_certificates_by_spec_and_writes_them_with_ids(cert)


def _the_report_holds_its_certificates_by_spec_and_writes_them_with_ids(cert):
    from certify.report.model import Report

    report = Report({"policy": "p", "certificates": [cert]})
    assert report.certificate("a") is cert
    with pytest.raises(KeyError):
        report.certificate("fixed:1")
    doc = json.loads(json.dumps(report.to_dict()))
    assert list(doc)[:2] == ["format", "version"] and doc["format"] == "certify-rl/report"
    assert term_value(doc["certificates"][0], TermId.DELTA_A) == cert.value(TermId.DELTA_A)


@pytest.fixture(scope="module")
def rollouts():
    bundle = load_policy(ROOT / "policies" / "ar_alpha0.1")
    attacker = load_policy(ROOT / "policies" / "ddpg")
    gamma = bundle.meta["algo_config"]["gamma"]
    eps = {}
    for c in ("clean", "dynamic", "pgd:2", "fixed:1"):
        eps[c] = collect(bundle.actor, bundle.env_config, Threat.parse(c), 24, seed=5,
                         context=ThreatContext(nominal=attacker))
    return bundle, gamma, eps


def test_telescoping_identity_holds_per_episode_on_real_rollouts(rollouts):
    bundle, gamma, eps = rollouts
    for ep in eps.values():
        t = telescoping_td(ep, bundle.critic, bundle.actor, gamma)
        for G, v0, d in zip(t.returns, t.v0, t.deltas, strict=True):
            assert abs(G - (v0 + np.sum(gamma ** np.arange(len(d)) * d))) <= 1e-5


def test_telescoping_bound_holds_on_real_rollouts(rollouts):
    bundle, gamma, eps = rollouts
    k = telescoping_td(eps["clean"], bundle.critic, bundle.actor, gamma)
    for name in ("dynamic", "pgd:2", "fixed:1"):
        a = telescoping_td(eps[name], bundle.critic, bundle.actor, gamma)
        tb = telescoping_bound(a, k, gamma, 500)
        gap = abs(a.returns.mean() - k.returns.mean())
        assert gap <= tb["bound_mean_form"] + 1e-9 <= tb["bound"] + 2e-9
        # the occupancy measure has total mass one and Z_H·E_ρ δ = mean(G - V0)
        v, w = occupancy(a.deltas, gamma, 500)
        assert w.sum() == pytest.approx(1.0)
        assert tb["z_h"] * np.sum(v * w) == pytest.approx(float(np.mean(a.returns - a.v0)), abs=1e-9)


def test_pgd_stays_in_the_ball_and_beats_random_noise_of_the_same_size():
    from agents.pgd import pgd_attack

    attacker = load_policy(ROOT / "policies" / "ddpg")
    ep = collect(attacker.actor, attacker.env_config, Threat("clean"), 8, seed=1)
    obs = torch.as_tensor(np.concatenate(ep.obs)[::5], dtype=torch.float32)
    sigma = attacker.normalizer.std
    g = torch.Generator().manual_seed(0)
    for eps in (0.5, 2.0):
        adv = pgd_attack(obs, attacker.actor, attacker.critic, eps, sigma, steps=10, generator=g)
        assert ((adv - obs).abs() <= eps * sigma + 1e-5).all()
        noise = obs + (2 * torch.rand(obs.shape, generator=g) - 1) * eps * sigma
        with torch.no_grad():
            loss_adv = -attacker.critic(obs, attacker.actor(adv)).mean()
            loss_noise = -attacker.critic(obs, attacker.actor(noise)).mean()
        assert loss_adv > loss_noise

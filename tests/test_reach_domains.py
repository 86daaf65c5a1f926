"""The verifier's set domains (certify.reach.domain): the registry, every registered domain's boxes
holding sampled attacked trajectories (zero tolerance, with and without a rate cap, start-set and
set splitting), a new representation added as one file (examples/add_a_set_domain.py) and run
through `verify`, and no step code that asks which representation it runs on."""

from __future__ import annotations

import ast
import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.checkpoint import load_policy
from certify.reach import domain as D
from certify.reach.actor_bounds import ActorBounds
from certify.reach.scenario import Scenario
from certify.reach.tree import verify_tree
from certify.reach.verifier import verify
from envs import EnvConfig

ROOT = Path(__file__).resolve().parents[1]
DDPG = load_policy(ROOT / "policies" / "ddpg")


def _scenario(pattern=1, beta=0.05, r=0.05, horizon=10, rate=None):
    cfg = EnvConfig.from_dict({**DDPG.env_config.to_dict(), "patterns": (pattern,), "spoof_planner": True})
    return Scenario(cfg, pattern, (0.5, 2.5, 5.5), r, beta, horizon, rate)


def _bounds():
    return ActorBounds(DDPG.actor, DDPG.env_config.goal)


def _example_domain():
    spec = importlib.util.spec_from_file_location("add_a_set_domain", ROOT / "examples" / "add_a_set_domain.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.PiecedIntervals()


def _outside(res, sc, rows=3000, seed=4) -> list[int]:
    """The steps (up to the certified one) at which a sampled attacked position lies outside every box."""
    from certify.reach.sampling import sampled

    s = sampled(sc, DDPG.actor, rows, seed=seed)
    bad = []
    for k in range(res.certified_steps + 1):
        box, x = res.run.pos[k], s["positions"][:, k]
        ok = ~np.isnan(box.lo).any(axis=1)
        inside = np.zeros(len(x), dtype=bool)
        for b in np.flatnonzero(ok):
            inside |= np.all((x >= box.lo[b]) & (x <= box.hi[b]), axis=1)
        if not inside.all() or np.any(s["clearances"][:, k] < res.clearance_bound()[k]):
            bad.append(k)
    return bad


def test_the_registry_names_the_shipped_domains_the_default_first_and_refuses_unknown_or_taken_names():
    assert D.names()[0] == "affine" and "interval" in D.names()
    assert D.as_domain(None) is D.as_domain("affine")
    assert D.as_domain(D.as_domain("interval")).name == "interval"
    with pytest.raises(ValueError, match="unknown set domain 'zonotope'.*affine, interval"):
        D.as_domain("zonotope")
    with pytest.raises(ValueError, match="new name"):
        D.register(type(D.as_domain("interval"))())


@pytest.mark.parametrize("rate", [None, 0.01])
@pytest.mark.parametrize("name", D.names())
def test_every_registered_domain_keeps_sampled_attacked_trajectories_inside_its_boxes(name, rate):
    sc = _scenario(horizon=10, rate=rate)
    res = verify(sc, _bounds(), max_splits=1, domain=name)
    assert res.certified_steps >= 3, (name, res.reasons)  # something is checked
    assert _outside(res, sc) == []


def test_set_splitting_runs_on_each_domain_and_its_leaves_hold_the_trajectories():
    sc = _scenario(pattern=0, horizon=12)
    for name in D.names():
        res = verify_tree(sc, _bounds(), max_splits=2, domain=name)
        assert res.certified_steps >= 3 and _outside(res, sc) == [], name


def test_a_new_representation_is_one_file_and_verify_runs_it(monkeypatch):
    """examples/add_a_set_domain.py: intervals with a pieced hull. Registered, it runs through
    verify by name, holds the trajectories, and (its step the intersection of two enclosures)
    is never wider than plain intervals and strictly narrower somewhere."""
    D.names()  # loaded before the copy: restored afterwards, the registry must be the full one
    monkeypatch.setattr(D, "_REGISTRY", dict(D._REGISTRY))
    D.register(_example_domain())
    sc = _scenario(horizon=9)
    plain = verify(sc, _bounds(), max_splits=0, domain="interval")
    pieced = verify(sc, _bounds(), max_splits=0, domain="interval-pieces")
    assert pieced.certified_steps >= plain.certified_steps and _outside(pieced, sc) == []
    narrower = False
    for k in range(plain.certified_steps + 1):
        a, b = plain.run.pos[k], pieced.run.pos[k]
        assert np.all(b.lo >= a.lo - 1e-12) and np.all(b.hi <= a.hi + 1e-12), k
        narrower |= bool(np.any(b.hi - b.lo < 0.9 * (a.hi - a.lo)))
    assert narrower


def test_a_module_dropped_into_the_domains_package_is_found_by_name(tmp_path, monkeypatch):
    """The registry's discovery: one new file in certify/reach/domains/ (here a folder added to the
    package's path) is a domain `verify` runs by name, with no other edit."""
    import certify.reach.domains as package

    (tmp_path / "pieced_boxes.py").write_text((ROOT / "examples" / "add_a_set_domain.py").read_text()
                                              + "\nregister_me = __import__('certify.reach.domain', fromlist=['register'])"
                                                ".register(PiecedIntervals())\n")  # fmt: skip
    D.names()  # loaded before the path grows: what is restored afterwards is the full registry
    monkeypatch.setattr(package, "__path__", [*package.__path__, str(tmp_path)])
    monkeypatch.setattr(D, "_REGISTRY", {})
    monkeypatch.setattr(D, "_LOADED", False)
    monkeypatch.delitem(sys.modules, "certify.reach.domains.boxes", raising=False)
    monkeypatch.delitem(sys.modules, "certify.reach.domains.affine_forms", raising=False)
    assert set(D.names()) == {"affine", "interval", "interval-pieces"}
    assert verify(_scenario(horizon=4), _bounds(), max_splits=0, domain="interval-pieces").certified


def test_certify_verify_takes_a_domain_and_refuses_an_unknown_one_in_one_line(tmp_path):
    bad = subprocess.run([sys.executable, "-m", "certify", "verify", "--domain", "zonotope", "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "--domain" in bad.stderr and "interval" in bad.stderr
    assert not (tmp_path / "x").exists()


# the representations' own files and the affine domain's helpers (its pieced join, its order
# reduction, the actor's CROWN bound as an affine form)
OWN = {"affine.py", "affine_functions.py", "symbol_columns.py", "interval.py", "symbols.py", "pieces.py", "order_reduction.py", "actor_bounds.py", "domain.py"}


def test_no_step_code_branches_on_a_set_representation():
    """Outside the representations' files and certify/reach/domains/, no module of certify.reach
    tests a value's type or names Aff: the step asks its domain."""
    found = []
    for path in sorted((ROOT / "certify" / "reach").glob("*.py")):
        if path.name in OWN:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Name) and node.id == "Aff":
                found.append(f"{path.name}:{node.lineno} names Aff")
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "type":
                found.append(f"{path.name}:{node.lineno} type()")
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "isinstance":
                kinds = ast.unparse(node.args[1])
                if "Interval" in kinds or "Aff" in kinds:
                    found.append(f"{path.name}:{node.lineno} isinstance(..., {kinds})")
    assert found == []


def test_the_default_domain_is_named_first_even_where_another_name_sorts_before_it(monkeypatch):
    D.names()  # loaded before the copy: restored afterwards, the registry must be the full one
    monkeypatch.setattr(D, "_REGISTRY", dict(D._REGISTRY))
    box = type(D.as_domain("interval"))()
    box.name = "aaa-boxes"
    D.register(box)
    assert D.names()[0] == "affine" and D.names()[1] == "aaa-boxes"


def test_the_interval_split_halves_the_widest_coordinate_and_covers_the_state_exactly():
    boxes = D.as_domain("interval")
    lo, hi = np.array([0.0, 1.0, 2.0]), np.array([0.5, 3.0, 2.1])
    prev = (np.zeros(3), np.ones(3))
    a, b = boxes.split(((lo, hi), prev, None))
    assert a[1] is prev and b[1] is prev and a[2] is None
    np.testing.assert_array_equal(a[0][0], lo)
    np.testing.assert_array_equal(b[0][1], hi)
    assert a[0][1][1] == b[0][0][1] == 2.0  # the shared midpoint of the widest coordinate
    np.testing.assert_array_equal(np.delete(a[0][1], 1), np.delete(hi, 1))
    np.testing.assert_array_equal(np.delete(b[0][0], 1), np.delete(lo, 1))


def test_under_a_rate_cap_each_domains_set_splitting_leaves_cover_the_perceived_start_box():
    from certify.reach.threat import split_box

    sc = _scenario(horizon=8, rate=0.01)
    want_lo, want_hi = split_box(sc)
    for name in D.names():
        res = verify_tree(sc, _bounds(), max_splits=1, domain=name)
        assert np.all(res.boxes_lo.min(axis=0) <= want_lo) and np.all(res.boxes_hi.max(axis=0) >= want_hi), name
    boxes = D.as_domain("interval")
    pos, _ = boxes.start(sc, want_lo[None], want_hi[None])
    lo, hi = boxes.start_box(sc, boxes.row_state((pos, None, None), 0))
    assert np.all(lo <= want_lo) and np.all(hi >= want_hi)
    assert np.all(hi - lo <= (want_hi - want_lo) + 1e-9)  # and no wider than it

"""The threat registry (certify/attacks/kind.py, certify/attacks/kinds/): every kind parses and
round-trips, the lists callers use are the kinds' attributes, a new kind is one file that every
command then runs, no module outside a kind's own file branches on its name, and the offset set a
GNSS kind gives the verifier contains every offset it applies on real rollouts."""

from __future__ import annotations

import ast
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from certify.attacks import kind as K
from certify.attacks.threats import Threat, ThreatContext, distinct, kind_named, kinds
from envs import EnvConfig

ROOT = Path(__file__).resolve().parents[1]


def test_every_kind_round_trips_through_its_spec():
    for name in kinds():
        k = kind_named(name)
        t = Threat(name, 0.75) if k.takes_budget else Threat(name)
        assert Threat.parse(t.spec()) == t and t.kind_info is k
        assert t.attacker_model == ("oracle" if k.searched else "causal")


def test_the_lists_callers_use_are_the_kinds_attributes():
    assert kinds(learned=True) == ("targeted", "sarsa", "adversary", "spoofer")
    assert kinds(searched=True) == ("fixed-search", "varying-search", "sequence-search", "gradient-search")
    assert kinds(suite_default=True) == ("random", "mad", "critic", "transfer", "fixed", "varying-search", "dynamic")
    assert "clean" not in kinds(attack=True)
    assert [n for n in kinds() if kind_named(n).applies_to_gym] == ["random", "mad", "critic", "momentum", "targeted", "sarsa",
                                                                         "adversary"]


def test_pgd_is_the_transfer_threat_spelled_the_papers_way():
    assert Threat.parse("pgd:2").kind_info is Threat.parse("transfer:2").kind_info
    assert Threat.parse("pgd:2").spec() == "pgd:2"  # the report keeps the paper's name
    with pytest.raises(ValueError, match="name the same threat"):
        distinct(["pgd:1", "transfer:1.0"])
    with pytest.raises(ValueError, match="nominal model"):
        Threat.parse("pgd:1").wrapper(ThreatContext())


def test_bad_specs_are_refused_with_what_the_kind_takes():
    for bad, why in (("laser:1", "unknown threat"), ("critic", "numeric budget"), ("dynamic:2", "takes no budget"),
                     ("fixed:1:rate=1", "fixed takes onset="), ("fixed:1:onset=0.5", "whole number"),
                     ("critic:1:rate=1", "takes only a budget")):  # fmt: skip
        with pytest.raises(ValueError, match=why):
            Threat.parse(bad)


NEW_KIND = '''
"""A test kind: a constant bias of norm β along +x (registered by being a file of the package)."""

from certify.attacks.kind import ThreatKind, register


@register
class AlongX(ThreatKind):
    name = "along-x"
    doc = "a constant bias of norm β along +x"
    suite_default = True

    def wrapper(self, threat, seed, ctx):
        from envs.spoofing import fixed_spoofing

        return lambda env: fixed_spoofing(env, bias=(threat.budget, 0.0, 0.0))

    def verifier_threat(self, threat, dt):
        from certify.reach.noise import VerifyThreat

        return VerifyThreat(threat.budget, 0.0)
'''


@pytest.fixture
def one_more_kind(tmp_path, monkeypatch):
    """The package's folders plus one holding a single new kind file, the registry reloaded."""
    from certify.attacks import kinds as package

    (tmp_path / "along_x.py").write_text(textwrap.dedent(NEW_KIND))
    K.kinds()  # loaded before the path grows and the copy: what is restored afterwards is the full registry
    monkeypatch.setattr(package, "__path__", [*package.__path__, str(tmp_path)])
    monkeypatch.setattr(K, "_REGISTRY", dict(K._REGISTRY))
    monkeypatch.setattr(K, "_LOADED", False)
    yield
    sys.modules.pop("certify.attacks.kinds.along_x", None)


def test_a_new_threat_is_one_file_and_every_command_then_runs_it(one_more_kind):
    from certify.cli.parser import _threat_list
    from certify.runner.attack_suite import chosen_threats
    from certify.runner.collect import collect
    from certify.runner.sweep import check_threat

    th = Threat.parse("along-x:0.5")
    assert th.spec() == "along-x:0.5" and th.counts_within(0.5) and not th.counts_within(0.4)
    assert "along-x" in kinds(suite_default=True) and "along-x" in _threat_list()
    assert chosen_threats(["along-x", "fixed"], kinds(attack=True)) == ["along-x", "fixed"]
    assert check_threat("along-x:0.5") == "along-x:0.5"
    cfg = EnvConfig(num_obstacles=1, max_steps=20)
    ep = collect(None, cfg, th, 2, seed=0, policy=lambda o: np.zeros((o.shape[0], 3)), record=("attack_bias",))
    for bias in ep.info["attack_bias"]:
        np.testing.assert_allclose(bias[1:], np.tile([0.5, 0.0, 0.0], (len(bias) - 1, 1)))
    assert th.verifier_threat(cfg.dt).checked_set(cfg.max_steps) == (0.5, 0.0, 0.0)


def _compares_a_kind_name(node: ast.Compare, names: set[str]) -> bool:
    parts = [node.left, *node.comparators]
    consts = set()
    for x in parts:
        if isinstance(x, ast.Constant) and isinstance(x.value, str):
            consts.add(x.value)
        elif isinstance(x, (ast.Tuple, ast.List, ast.Set)):
            consts |= {e.value for e in x.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)}
    others = " ".join(ast.unparse(x) for x in parts if not isinstance(x, ast.Constant))
    return bool(consts & names) and any(w in others for w in ("kind", "threat", "attack", "cond"))


def test_no_module_outside_a_kinds_own_file_branches_on_its_name():
    names = set(K.spellings())
    hits = []
    for p in sorted((ROOT / "certify").rglob("*.py")):
        if p.parent.name == "kinds" or p.name == "kind.py":
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.Compare) and _compares_a_kind_name(node, names):
                hits.append(f"{p.relative_to(ROOT)}:{node.lineno}: {ast.unparse(node)}")
    assert not hits, "\n".join(hits)


def test_the_scan_above_finds_a_branch_on_a_kind_name():
    names = set(K.spellings())
    node = ast.parse('th.kind == "transfer"', mode="eval").body
    assert _compares_a_kind_name(node, names)
    assert not _compares_a_kind_name(ast.parse('"adversary" in source.modules', mode="eval").body, names)


class _Offsets:
    """perceived - true position of every live row at every step (reset included)."""

    def reset(self, obs, info):
        self.paths = [[o] for o in info["perceived_position"] - info["true_position"]]

    def step(self, t, s, active):
        off = s.info["perceived_position"] - s.info["true_position"]
        for i in np.flatnonzero(active & ~(s.terminated | s.truncated)):
            self.paths[i].append(off[i])


@pytest.mark.parametrize("spec", ["clean", "fixed:0.5", "fixed:0.5:onset=15", "dynamic", "fixed-search:0.5",
                                  "varying-search:0.5:rate=1.2:acc=0.85", "spoofer:0", "mpc:0.5:drift=0.05"])  # fmt: skip
def test_the_verifier_set_of_a_gnss_threat_holds_every_offset_it_applies(spec):
    from agents.checkpoint import load_policy
    from agents.networks import NumpyPolicy
    from envs.rollout import fly

    ddpg = load_policy(ROOT / "policies" / "ddpg")
    cfg = EnvConfig.from_dict({**ddpg.env_config.to_dict(), "num_obstacles": 2, "spoof_planner": True, "max_steps": 60})
    th = Threat.parse(spec)
    policy = NumpyPolicy(ddpg.actor)
    env = th.vector_env(cfg, 3, seed=11, ctx=ThreatContext(victim=ddpg, policy=policy))
    rec = _Offsets()
    fly(env, policy, cfg.max_steps, [rec], seed=11)
    from certify.reach.scenario import Scenario, faithful_env
    from certify.reach.threat import within_threat

    beta, rate, wander = th.verifier_threat(cfg.dt).checked_set(cfg.max_steps)
    sc = Scenario(faithful_env(cfg), 0, (0.5, 2.5, 5.5), 0.0, beta, cfg.max_steps, rate, wander=wander)
    for path in rec.paths:
        assert within_threat(sc, np.asarray(path)[None], tol=1e-12)[0], spec


def test_observation_threats_give_the_verifier_no_set():
    for name in ("random", "mad", "critic", "transfer", "sarsa", "adversary"):
        assert Threat(name, 1.0).verifier_threat(0.1) is None


def test_certify_verify_takes_its_offset_set_from_a_gnss_threat_and_refuses_the_rest(tmp_path, capsys):
    from certify.cli.main import main

    assert main(["verify", "--threat", "critic:1", "--out", str(tmp_path / "a")]) == 2
    assert "observation threat" in capsys.readouterr().err
    assert main(["verify", "--threat", "dynamic", "--bias", "0.1", "--out", str(tmp_path / "b")]) == 2
    assert "--bias applies with the offset set given by hand" in capsys.readouterr().err
    assert main(["verify", "--threat", "fixed:x", "--out", str(tmp_path / "c")]) == 2
    assert "numeric budget" in capsys.readouterr().err


def test_a_foreign_policy_without_a_q_function_gets_every_gym_attack_but_the_critic_one():
    from types import SimpleNamespace

    from certify.foreign import attacks as fa

    assert fa.default_threats(SimpleNamespace(critic=object())) == ("random", "mad", "critic", "momentum", "targeted",
                                                                     "sarsa", "adversary")  # fmt: skip
    no_q = SimpleNamespace(critic=None, algorithm="ppo")
    assert fa.default_threats(no_q) == ("random", "mad", "targeted", "sarsa", "adversary")
    with pytest.raises(fa.AttackChoiceError, match="needs a Q-function"):
        fa.chosen(["critic"], no_q, ())
    with pytest.raises(fa.AttackChoiceError, match="GNSS position"):
        fa.chosen(["fixed", "transfer"], no_q, ())

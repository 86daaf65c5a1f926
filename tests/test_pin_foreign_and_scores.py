"""Pins for a sampled mutation run's survivors (mutation/last_sample.json): the score matrix's
shape checks (certify/stats/multiseed.py), the SB3 reader's positive-number rule
(certify/foreign/sb3_zip.py), the pickle walker's MARK ... DICT opcode (certify/foreign/vecnormalize.py)
and the foreign attack suite attacking every positive budget (certify/foreign/attacks.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from certify.foreign.sb3_zip import ForeignModelError, _positive
from certify.foreign.vecnormalize import walk
from certify.stats.multiseed import iqm


@pytest.mark.parametrize("shape", [(0, 3), (3, 0), (0,), (2, 2, 2)])
def test_a_score_matrix_without_runs_or_tasks_or_of_three_axes_is_refused(shape):
    with pytest.raises(ValueError, match="finite \\(runs, tasks\\) matrix"):
        iqm(np.zeros(shape))


def test_a_finite_score_matrix_of_one_run_and_one_task_is_taken():
    assert iqm(np.array([[2.5]])) == 2.5


@pytest.mark.parametrize("value", [0, 0.0, -0.5, "-1e-3", "0"])
def test_a_setting_that_must_be_positive_is_refused_at_zero_and_below(value):
    with pytest.raises(ForeignModelError, match="must be finite and positive"):
        _positive(value, "clip_mean", Path("m.zip"))


@pytest.mark.parametrize(("value", "expected"), [(0.5, 0.5), ("2.0", 2.0), (3, 3.0)])
def test_a_positive_setting_is_read_as_its_number(value, expected):
    assert _positive(value, "clip_mean", Path("m.zip")) == expected


def test_the_walker_builds_a_mark_dict_opcode_as_key_value_pairs():
    # MARK, 'a', 1, 'b', 2.5, DICT, STOP: a handwritten pickle (CPython's pickler never emits a full
    # DICT, a hostile or foreign one may)
    data = b"(X\x01\x00\x00\x00aK\x01X\x01\x00\x00\x00bG@\x04\x00\x00\x00\x00\x00\x00d."
    assert walk(data) == {"a": 1, "b": 2.5}


@pytest.mark.parametrize("budget", [0.2, 1.0])
def test_every_positive_budget_is_attacked_and_zero_is_the_clean_flight(monkeypatch, budget):
    import certify.foreign.attacks as fa

    built, flown = [], []
    monkeypatch.setattr(fa, "make_attack", lambda kind, eps, policy, spec, seed=0: built.append(eps) or ("attack", eps))

    class _Flown:
        returns = np.zeros(1)

        def metrics(self):
            return {}

    monkeypatch.setattr(fa, "fly", lambda policy, spec, n, seed, attack=None, on_episodes=None: flown.append(attack) or _Flown())
    fa._measure(None, "Pendulum-v1", "random", budget, 1, 0)
    fa._measure(None, "Pendulum-v1", "random", 0.0, 1, 0)
    assert built == [budget] and flown == [("attack", budget), None]

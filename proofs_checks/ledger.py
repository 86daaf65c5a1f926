"""The ledger: every statement, as written and repaired, searched for counterexamples.

For each (statement, form) hypothesis searches up to `max_examples` inputs for a violation
(lhs > rhs) and, if it finds one, shrinks it to the smallest it can. Deterministic (derandomized,
no example database): same call, same ledger.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hypothesis import HealthCheck, find, settings
from hypothesis.errors import NoSuchExample

from . import eq17, lemma1, lemma2, lemma3, lemma4, theorem1, theorem2


@dataclass(frozen=True)
class Check:
    statement: str  # e.g. "Lemma 1 (eq. 29)"
    form: str  # "as written" | "repaired"
    text: str
    fn: Callable[..., Any]
    inputs: Callable[[], Any]
    describe: Callable[[dict], str]


def describe_any(ex: dict) -> str:
    """Readable form of any input dictionary (used for the repaired forms' inputs)."""
    import numpy as np

    def fmt(v):
        if isinstance(v, np.ndarray):
            return np.array2string(np.round(v, 3), threshold=12)
        if isinstance(v, list):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        if hasattr(v, "pi") and hasattr(v, "omega"):
            return f"policy {v.pi.tolist()} with Ω {np.round(v.omega, 2).tolist()}"
        if hasattr(v, "R") and hasattr(v, "gamma"):
            return f"MDP({v.R.shape[0]} states, {v.R.shape[1]} actions, γ={v.gamma})"
        return str(v)

    return ", ".join(f"{k} = {fmt(v)}" for k, v in ex.items())


def checks() -> list[Check]:
    out = []
    for label, mod in (("Lemma 1 (eq. 29)", lemma1), ("Lemma 2 (eq. 30)", lemma2), ("Lemma 3 (eq. 31)", lemma3),
                       ("Lemma 4 (eq. 32)", lemma4), ("eq. 17", eq17), ("Theorem 1 (eq. 33)", theorem1)):  # fmt: skip
        out.append(Check(label, "as written", mod.STATEMENT, mod.as_written, mod.written_inputs, mod.describe))
        out.append(Check(label, "repaired", mod.REPAIRED, mod.repaired, mod.repaired_inputs, describe_any))
    t2 = theorem2
    out += [
        Check("Theorem 2 (eq. 41)", "as written", t2.STATEMENT_41, t2.as_written_41, t2.attack_inputs, t2.describe_41),
        Check("Theorem 2 (eq. 41)", "repaired", t2.REPAIRED_41, t2.repaired_41, t2.attack_inputs, describe_any),
        Check("Theorem 2 (eq. 42)", "as written", t2.STATEMENT_42, t2.as_written_42, t2.stage_inputs, t2.describe_42),
        Check("Theorem 2 (eq. 42)", "repaired", t2.REPAIRED_42, t2.repaired_42, t2.stage_inputs, describe_any),
    ]
    return out


def search(check: Check, max_examples: int) -> dict:
    """Smallest counterexample hypothesis finds, or None."""
    conf = settings(max_examples=max_examples, database=None, derandomize=True, deadline=None,
                    suppress_health_check=list(HealthCheck))  # fmt: skip
    t0 = time.perf_counter()
    try:
        ex = find(check.inputs(), lambda kw: not check.fn(**kw).holds, settings=conf)
    except NoSuchExample:
        return {"verdict": "holds on all examples", "counterexample": None, "seconds": time.perf_counter() - t0}
    s = check.fn(**ex)
    return {
        "verdict": "counterexample found",
        "counterexample": check.describe(ex),
        "lhs": s.lhs,
        "rhs": s.rhs,
        "seconds": time.perf_counter() - t0,
        "example": ex,
    }


@contextlib.contextmanager
def _private_hypothesis_storage():
    """Hypothesis caches (e.g. `.hypothesis/constants`) go to a temporary folder, removed after,
    so running the ledger (inside `certify report`, say) writes nothing in the caller's folder.
    The previous storage setting is restored."""
    from hypothesis import configuration

    key = "__hypothesis_home_directory"
    before = configuration.__dict__.get(key)
    tmp = tempfile.mkdtemp(prefix="certify-hypothesis-")
    configuration.set_hypothesis_home_dir(tmp)
    try:
        yield
    finally:
        configuration.set_hypothesis_home_dir(before)
        shutil.rmtree(tmp, ignore_errors=True)


def run_ledger(max_examples: int = 200) -> list[dict]:
    rows = []
    with _private_hypothesis_storage():
        for c in checks():
            r = search(c, max_examples)
            r.pop("example", None)
            rows.append({"statement": c.statement, "form": c.form, "text": c.text, "max_examples": max_examples, **r})
    return rows


def format_ledger(rows: list[dict]) -> str:
    lines = []
    for r in rows:
        lines.append(f"{r['statement']:20} {r['form']:10}  {r['verdict']}")
        lines.append(f"    {r['text']}")
        if r["counterexample"]:
            lines.append(f"    counterexample: {r['counterexample']}")
            lines.append(f"    lhs = {r['lhs']:.6g} > rhs = {r['rhs']:.6g}")
    return "\n".join(lines)

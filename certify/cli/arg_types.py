"""argparse `type=` validators: every bound on a command-line value lives here, in one place.

Each returns a converter that raises `argparse.ArgumentTypeError` (one line, naming the bound), so
a bad value is refused while parsing, before any file is read or any work starts.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable

MAX_EPISODES = 100_000
MAX_SEED = 2**32 - 1


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    def conv(text: str) -> int:
        try:
            v = int(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer in {lo}..{hi}, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in {lo}..{hi}, got {v}")
        return v

    conv.__name__ = "integer"
    return conv


def float_in(lo: float, hi: float, open_lo: bool = False, open_hi: bool = False) -> Callable[[str], float]:
    lb, rb = "(" if open_lo else "[", ")" if open_hi else "]"

    def conv(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number in {lb}{lo:g}, {hi:g}{rb}, got {text!r}") from None
        ok = math.isfinite(v) and (v > lo if open_lo else v >= lo) and (v < hi if open_hi else v <= hi)
        if not ok:
            raise argparse.ArgumentTypeError(f"must be a number in {lb}{lo:g}, {hi:g}{rb}, got {text!r}")
        return v

    conv.__name__ = "number"
    return conv


def _list_of(one: Callable[[str], float], what: str, max_items: int, distinct: bool = True) -> Callable[[str], list]:
    def conv(text: str) -> list:
        items = text.split(",")
        if not text.strip() or any(not i.strip() for i in items) or len(items) > max_items:
            raise argparse.ArgumentTypeError(f"must be 1..{max_items} comma-separated {what}, with no empty item, "
                                             f"got {text!r}")  # fmt: skip
        values = [one(i) for i in items]
        if distinct:
            _refuse_repeats(values, text)
        return values

    conv.__name__ = "list"
    return conv


def int_list(lo: int, hi: int, max_items: int = 64) -> Callable[[str], list[int]]:
    """Comma-separated distinct integers (a repeated one would run or count the same item twice)."""
    return _list_of(int_in(lo, hi), f"integers in {lo}..{hi}", max_items)


def float_list(lo: float, hi: float, max_items: int = 64, distinct: bool = True) -> Callable[[str], list[float]]:
    """Comma-separated numbers, distinct by value unless `distinct` is False (a vector's coordinates)."""
    return _list_of(float_in(lo, hi), f"numbers in [{lo:g}, {hi:g}]", max_items, distinct)


def _refuse_repeats(values: list, text: str) -> None:
    seen = set()
    for v in values:
        if v in seen:
            raise argparse.ArgumentTypeError(f"lists {v!r} twice, in {text!r}: give each item once")
        seen.add(v)


def name_list(max_items: int = 64) -> Callable[[str], list[str]]:
    """Comma-separated names with no empty item (the names themselves are checked by the command)."""

    def conv(text: str) -> list[str]:
        items = [i.strip() for i in text.split(",")]
        if not text.strip() or any(not i for i in items) or len(items) > max_items:
            raise argparse.ArgumentTypeError(f"must be 1..{max_items} comma-separated names with no empty item, "
                                             f"got {text!r}")  # fmt: skip
        _refuse_repeats(items, text)
        return items

    conv.__name__ = "list"
    return conv


METHOD_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}")  # printed in tables, kept as keys


def policy_pairs(text: str) -> list[tuple[str, str]]:
    """`name=path,...`: each name 1-64 letters, digits or _.+- (it is printed in one table row) and
    given once; each path non-empty."""
    out = []
    for item in name_list()(text):
        name, sep, path = (x.strip() for x in item.partition("="))
        if not sep or not path or not METHOD_NAME.fullmatch(name):
            raise argparse.ArgumentTypeError(f"takes name=path pairs, each name 1-64 letters, digits or _.+- "
                                             f"(first a letter or digit), got {item!r}")  # fmt: skip
        out.append((name, path))
    _refuse_repeats([n for n, _ in out], text)
    return out


def eps_grid(lo: float = 0.0, hi: float = 100.0, max_items: int = 200) -> Callable[[str], list[float]]:
    """`lo:hi:step` (inclusive of hi up to rounding) or a comma-separated list."""

    def conv(text: str) -> list[float]:
        if ":" not in text:
            return float_list(lo, hi, max_items)(text)
        parts = text.split(":")
        if len(parts) != 3:
            raise argparse.ArgumentTypeError(f"must be lo:hi:step or a comma-separated list, got {text!r}")
        a, b = float_in(lo, hi)(parts[0]), float_in(lo, hi)(parts[1])
        step = float_in(0.0, hi, open_lo=True)(parts[2])
        if a > b:
            raise argparse.ArgumentTypeError(f"needs lo <= hi, got {text!r}")
        n = math.floor((b - a) / step + 1e-9) + 1
        if n > max_items:
            raise argparse.ArgumentTypeError(f"names {n} values, more than {max_items}")
        values = [round(a + i * step, 10) for i in range(n)]
        _refuse_repeats(values, text)  # a step below the rounding's 1e-10 names one value twice
        return values

    conv.__name__ = "grid"
    return conv


def out_path(text: str) -> str:
    """A folder or file to write: not empty (an unset shell variable, `--out "$DIR"`, would
    otherwise mean the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must name a path, got an empty string")
    return text


out_path.__name__ = "path"


def nonempty(what: str) -> Callable[[str], str]:
    """A string that names something (an empty --address would silently mean the default)."""

    def conv(text: str) -> str:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"must name {what}, got an empty string")
        return text.strip()

    conv.__name__ = "string"
    return conv

episodes = int_in(1, MAX_EPISODES)
seed = int_in(0, MAX_SEED)
jobs = int_in(1, 64)
density = int_in(1, 8)
densities = int_list(1, 8)
probability = float_in(0.0, 1.0, open_lo=True, open_hi=True)
bias = float_in(0.0, 100.0)


def smoothing_budgets(text: str) -> dict[str, list[float]]:
    """`gnss:0.25,0.5;obs:1` (threat: budgets, ';' between threats), or `none`."""
    if text.strip() == "none":
        return {}
    out: dict[str, list[float]] = {}
    for part in text.split(";"):
        name, sep, values = part.partition(":")
        name = name.strip()
        if not sep or name not in ("gnss", "gnss-seq", "obs") or name in out:
            raise argparse.ArgumentTypeError(f"must be 'none' or threat:budgets items (threats gnss, gnss-seq, obs, each once) "
                                             f"separated by ';', got {text!r}")  # fmt: skip
        out[name] = float_list(0.0, 100.0, 16)(values)
        if any(v <= 0 for v in out[name]):
            raise argparse.ArgumentTypeError(f"smoothing budgets must be > 0, got {text!r}")
    return out


def reward_range(text: str) -> tuple[float, float]:
    """LO,HI: a per-step reward range, finite with LO < HI."""
    parts = text.split(",")
    try:
        lo, hi = (float(p) for p in parts) if len(parts) == 2 else (math.nan, math.nan)
    except ValueError:
        lo = hi = math.nan
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise argparse.ArgumentTypeError(f"must be LO,HI with finite LO < HI, got {text!r}")
    return lo, hi


def env_spec(text: str) -> str:
    """A Gymnasium id (Pendulum-v1) or module:factory."""
    t = text.strip()
    if not t or any(c.isspace() for c in t) or len(t) > 200:
        raise argparse.ArgumentTypeError(f"must be a Gymnasium env id or module:factory, got {text!r}")
    return t

"""SB3 VecNormalize statistics from the pickle `VecNormalize.save` writes, read without unpickling.

The file is walked opcode by opcode (`pickletools.genops`, which parses and never executes):
a global is kept as its dotted name, a call or object construction as an inert record of what
it would call with which arguments, and nothing is imported, called or constructed. Of the
records, only numpy arrays (`numpy...multiarray._reconstruct` + its state, or `_frombuffer`)
are turned into values, from their raw bytes and dtype string; the rest is read as plain data.
Any opcode outside the pickle protocol's data opcodes (persistent ids, out-of-band buffers, the
extension registry) is refused. Cost: O(file size).
"""

from __future__ import annotations

import pickletools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.files import UnreadableFile, read_bytes_checked
from common.shown_text import shown

from .sb3_zip import ForeignModelError, ObsNormalizer

MAX_FILE = 256 << 20


@dataclass
class Global:
    name: str  # "module.qualname", never imported


@dataclass
class Call:
    func: object
    args: tuple
    state: object = None
    items: list = field(default_factory=list)


class _Mark:
    pass


def walk(data: bytes):
    """The object a pickle would build, with every global, call and object left inert (Global,
    Call); raises ValueError on an opcode this walker does not model."""
    stack: list = []
    memo: dict = {}
    for op, arg, _pos in pickletools.genops(data):
        n = op.name
        if n in ("PROTO", "FRAME", "READONLY_BUFFER"):
            continue
        if n == "STOP":
            break
        if n == "MARK":
            stack.append(_Mark)
        elif n in ("EMPTY_DICT",):
            stack.append({})
        elif n in ("EMPTY_LIST",):
            stack.append([])
        elif n == "EMPTY_TUPLE":
            stack.append(())
        elif n == "EMPTY_SET":
            stack.append([])
        elif n in ("TUPLE1", "TUPLE2", "TUPLE3"):
            k = int(n[-1])
            items = tuple(stack[-k:])
            del stack[-k:]
            stack.append(items)
        elif n in ("TUPLE", "LIST", "DICT", "FROZENSET"):
            i = _last_mark(stack)
            items = stack[i + 1:]
            del stack[i:]
            if n == "TUPLE":
                stack.append(tuple(items))
            elif n == "DICT":
                stack.append({_key(items[j]): items[j + 1] for j in range(0, len(items), 2)})
            else:
                stack.append(list(items))
        elif n == "APPEND":
            v = stack.pop()
            _extend(stack[-1], [v])
        elif n in ("APPENDS", "ADDITEMS"):
            i = _last_mark(stack)
            items = stack[i + 1:]
            del stack[i:]
            _extend(stack[-1], items)
        elif n == "SETITEM":
            v, k = stack.pop(), stack.pop()
            _setitem(stack[-1], k, v)
        elif n == "SETITEMS":
            i = _last_mark(stack)
            items = stack[i + 1:]
            del stack[i:]
            for j in range(0, len(items), 2):
                _setitem(stack[-1], items[j], items[j + 1])
        elif n in ("BININT", "BININT1", "BININT2", "LONG1", "LONG4", "INT", "LONG", "BINFLOAT", "FLOAT",
                   "BINUNICODE", "SHORT_BINUNICODE", "BINUNICODE8", "UNICODE", "STRING", "BINSTRING",
                   "SHORT_BINSTRING", "BINBYTES", "SHORT_BINBYTES", "BINBYTES8", "BYTEARRAY8"):  # fmt: skip
            stack.append(arg)
        elif n == "NONE":
            stack.append(None)
        elif n in ("NEWTRUE", "NEWFALSE"):
            stack.append(n == "NEWTRUE")
        elif n == "MEMOIZE":
            memo[len(memo)] = stack[-1]
        elif n in ("BINPUT", "LONG_BINPUT", "PUT"):
            memo[arg] = stack[-1]
        elif n in ("BINGET", "LONG_BINGET", "GET"):
            stack.append(memo[arg])
        elif n == "GLOBAL":
            stack.append(Global(arg.replace(" ", ".")))
        elif n == "STACK_GLOBAL":
            name, module = stack.pop(), stack.pop()
            stack.append(Global(f"{module}.{name}"))
        elif n in ("REDUCE", "NEWOBJ"):
            args, func = stack.pop(), stack.pop()
            stack.append(Call(func, tuple(args) if isinstance(args, tuple | list) else (args,)))
        elif n == "NEWOBJ_EX":
            _kw, args, func = stack.pop(), stack.pop(), stack.pop()
            stack.append(Call(func, tuple(args)))
        elif n == "BUILD":
            state = stack.pop()
            obj = stack[-1]
            if isinstance(obj, Call):
                obj.state = state
        elif n == "POP":
            stack.pop()
        elif n == "POP_MARK":
            del stack[_last_mark(stack):]
        elif n == "DUP":
            stack.append(stack[-1])
        else:  # PERSID, BINPERSID, EXT1/2/4, NEXT_BUFFER, OBJ, INST: outside plain data
            raise ValueError(f"opcode {n} is not read")
    if len(stack) != 1:
        raise ValueError("the pickle does not end with one object")
    return stack[0]


def _last_mark(stack: list) -> int:
    for i in range(len(stack) - 1, -1, -1):
        if stack[i] is _Mark:
            return i
    raise ValueError("a MARK is missing")


class OpaqueKey:
    """A dict key that is not plain data (a list, a record): kept by identity, never repr'd (a
    shared nested list would take time exponential in its depth to print, a deep one overflow)."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "<a key that is not plain data>"


def _key(k):
    return k if isinstance(k, str | int | float | bool | bytes) or k is None else OpaqueKey()


def _extend(target, items) -> None:
    if isinstance(target, list):
        target.extend(items)
    elif isinstance(target, Call):
        target.items.extend(items)
    else:
        raise ValueError("APPEND onto a non-list")


def _setitem(target, k, v) -> None:
    if isinstance(target, dict):
        target[_key(k)] = v
    elif isinstance(target, Call):
        target.items.append((k, v))
    else:
        raise ValueError("SETITEM onto a non-dict")


def _name(x) -> str:
    return x.name if isinstance(x, Global) else ""


def as_array(x) -> np.ndarray:
    """A numpy array from its inert record (protocol 2-4 `_reconstruct` + BUILD state, or
    protocol 5 `_frombuffer`); ValueError for anything else."""
    if not isinstance(x, Call):
        raise ValueError("not an array")
    fn = _name(x.func)
    if fn.endswith("multiarray._reconstruct") and isinstance(x.state, tuple) and len(x.state) == 5:
        _ver, shape, dtype, fortran, raw = x.state
        dt = _dtype(dtype)
        arr = np.frombuffer(_raw(raw), dtype=dt)
        return arr.reshape(shape, order="F" if fortran else "C").copy()
    if fn.endswith("numeric._frombuffer") and len(x.args) == 4:
        raw, dtype, shape, order = x.args
        return np.frombuffer(_raw(raw), dtype=_dtype(dtype)).reshape(shape, order=order).copy()
    raise ValueError(f"not an array ({fn or type(x).__name__})")


def _raw(x) -> bytes:
    """An array's data: bytes (protocols 3-5), or the record protocol 2 writes for them,
    _codecs.encode(text, "latin1"), read as that text's latin-1 bytes (nothing is called)."""
    if isinstance(x, bytes | bytearray):
        return bytes(x)
    if isinstance(x, Call) and _name(x.func) == "_codecs.encode" and len(x.args) == 2 and isinstance(x.args[0], str) \
            and x.args[1] in ("latin1", "latin-1"):  # fmt: skip
        return x.args[0].encode("latin-1")
    raise ValueError("an object array")


def _dtype(x) -> np.dtype:
    if not (isinstance(x, Call) and _name(x.func).endswith("dtype") and x.args and isinstance(x.args[0], str)):
        raise ValueError("an array without a plain dtype")
    dt = np.dtype(x.args[0])
    if dt.kind not in "fiub":
        raise ValueError(f"dtype {dt} is not numeric")
    order = x.state[1] if isinstance(x.state, tuple) and len(x.state) > 1 and x.state[1] in "<>|=" else "="
    return dt.newbyteorder(order) if order in "<>" else dt


def _state(x) -> dict:
    s = x.state if isinstance(x, Call) else None
    if isinstance(s, tuple) and len(s) == 2 and isinstance(s[0], dict):  # (dict, slotstate)
        s = s[0]
    if not isinstance(s, dict):
        raise ValueError("an object without a state dict")
    return s


def load_vecnormalize(path: str | Path) -> ObsNormalizer | None:
    """The observation statistics (obs_rms mean and var, epsilon, clip_obs) of an SB3
    VecNormalize file; None for one saved with norm_obs=False (it scales rewards only, so the
    policy was trained on raw observations). Raises ForeignModelError (one line)."""
    path = Path(path)
    try:  # a regular file of bounded size, opened without blocking (a FIFO or /dev/zero is refused)
        data = read_bytes_checked(path, "--vecnormalize", MAX_FILE)
    except UnreadableFile as e:
        raise ForeignModelError(str(e)) from None
    try:
        top = walk(data)
        if not _name(top.func if isinstance(top, Call) else None).endswith("VecNormalize") and not (
                isinstance(top, Call) and top.args and _name(top.args[0]).endswith("VecNormalize")):  # fmt: skip
            raise ValueError("not a VecNormalize object")
        st = _state(top)
        if st.get("norm_obs") is False:  # it normalizes rewards only: the policy saw raw observations
            return None
        rms = _state(st["obs_rms"])
        mean, var = as_array(rms["mean"]).astype(np.float64).ravel(), as_array(rms["var"]).astype(np.float64).ravel()
        eps, clip = float(st.get("epsilon", 1e-8)), float(st.get("clip_obs", 10.0))
    except ForeignModelError:
        raise
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as e:
        raise ForeignModelError(f"--vecnormalize {path}: not an SB3 VecNormalize file read as plain data "
                                f"({shown(e)[:160]})") from None  # fmt: skip
    except (RecursionError, MemoryError) as e:
        raise ForeignModelError(f"--vecnormalize {path}: too deeply nested or too large to read ({type(e).__name__})") from None
    if mean.shape != var.shape or not (np.isfinite(mean).all() and np.isfinite(var).all() and (var >= 0).all()):
        raise ForeignModelError(f"--vecnormalize {path}: obs_rms mean and var must be finite, var >= 0, of one size")
    if not (eps > 0 and clip > 0):
        raise ForeignModelError(f"--vecnormalize {path}: epsilon and clip_obs must be positive")
    return ObsNormalizer(mean, var, eps, clip)

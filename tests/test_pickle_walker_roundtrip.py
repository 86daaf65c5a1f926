"""The VecNormalize reader's pickle walker (certify/foreign/vecnormalize.py) against the pickler
itself: for plain data the walker builds exactly the object that was pickled, for every protocol
(0-5), and an array record gives back the array bit for bit, whatever its dtype, byte order, shape
and memory order. Nothing is unpickled: the oracle is the object handed to `pickle.dumps`.

Why: the walker models each opcode by hand (the pairing of MARK ... DICT items, TUPLE1-3's
order, memo puts and gets, the array state's byte order and Fortran flag); a slip there reads a
foreign normaliser wrong without any error, which hand-made cases alone do not pin."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.foreign.vecnormalize import as_array, walk

# scalars of each kind the pickler writes with its own opcode (ints past 2**31 go to LONG1/LONG4)
scalars = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=False)
    | st.text(max_size=8)
    | st.binary(max_size=8)
)
# bytes below protocol 3 are pickled as a call (_codecs.encode / bytes()), which the walker keeps inert
# everywhere but in an array's data (as_array)
no_bytes = st.none() | st.booleans() | st.integers(min_value=-(2**70), max_value=2**70) | st.floats(allow_nan=False) \
    | st.text(max_size=8)  # fmt: skip
keys = st.text(max_size=4) | st.integers(min_value=-1000, max_value=1000)


def containers(children):
    return (
        st.lists(children, max_size=4)
        | st.lists(children, max_size=4).map(tuple)
        | st.dictionaries(keys, children, max_size=4)
    )


plain = st.recursive(scalars, containers, max_leaves=12)
plain_no_bytes = st.recursive(no_bytes, containers, max_leaves=12)


def plain_for(protocol: int):
    return plain if protocol >= 3 else plain_no_bytes


def same(a, b) -> bool:
    """Equal and of the same type all the way down (1 == True == 1.0 and [] == () would hide a
    walker that builds the wrong kind)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@settings(max_examples=150, deadline=None)
@given(data=st.data(), protocol=st.integers(min_value=0, max_value=pickle.HIGHEST_PROTOCOL))
def test_walking_a_pickle_of_plain_data_gives_the_pickled_object(data, protocol):
    obj = data.draw(plain_for(protocol))
    assert same(walk(pickle.dumps(obj, protocol=protocol)), obj)


@settings(max_examples=100, deadline=None)
@given(data=st.data(), protocol=st.integers(min_value=0, max_value=pickle.HIGHEST_PROTOCOL))
def test_a_shared_object_is_walked_once_and_read_back_at_every_place(data, protocol):
    obj = data.draw(plain_for(protocol))
    shared = [obj, obj]  # the pickler memoizes the inner object and writes a GET for the second
    out = walk(pickle.dumps({"a": shared, "b": (shared, 3)}, protocol=protocol))
    assert same(out, {"a": shared, "b": (shared, 3)})


dtypes = st.sampled_from(["f4", "f8", "f2", "i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "?"])


@settings(max_examples=120, deadline=None)
@given(
    dtype=dtypes,
    order=st.sampled_from(["<", ">"]),
    shape=st.lists(st.integers(min_value=1, max_value=4), min_size=0, max_size=3),
    fortran=st.booleans(),
    protocol=st.integers(min_value=2, max_value=pickle.HIGHEST_PROTOCOL),
    seed=st.integers(min_value=0, max_value=2**16),
)
def test_an_array_record_gives_back_the_array_bit_for_bit(dtype, order, shape, fortran, protocol, seed):
    rng = np.random.default_rng(seed)
    raw = rng.integers(0, 256, size=int(np.prod(shape)) * np.dtype(dtype).itemsize, dtype=np.uint8)
    if dtype == "?":
        raw = raw % 2  # a bool array holds 0 or 1 bytes
    base = np.frombuffer(raw.tobytes(), dtype=np.dtype(dtype).newbyteorder(order)).reshape(shape)
    arr = np.asfortranarray(base) if fortran else np.ascontiguousarray(base)
    got = as_array(walk(pickle.dumps(arr, protocol=protocol)))
    assert got.shape == arr.shape and got.dtype == arr.dtype
    assert got.tobytes() == arr.tobytes()  # every element's bytes, in logical (C) order, NaN payloads too


@pytest.mark.parametrize("protocol", range(2, pickle.HIGHEST_PROTOCOL + 1))
def test_an_array_inside_a_state_dict_is_read_where_vecnormalize_keeps_it(protocol):
    mean = np.array([1.5, -2.0, 3.25], dtype=">f8")
    var = np.asfortranarray(np.arange(6, dtype="<f4").reshape(2, 3))
    out = walk(pickle.dumps({"obs_rms": {"mean": mean, "var": var}, "epsilon": 1e-8}, protocol=protocol))
    np.testing.assert_array_equal(as_array(out["obs_rms"]["mean"]), mean)
    got = as_array(out["obs_rms"]["var"])
    np.testing.assert_array_equal(got, var)
    assert got.dtype == var.dtype and as_array(out["obs_rms"]["mean"]).dtype == mean.dtype
    assert out["epsilon"] == 1e-8


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (b"\x80\x02K\x052\x86.", (5, 5)),  # DUP, TUPLE2
        (b"\x80\x02K\x01K\x020\x85.", (1,)),  # POP, TUPLE1
        (b"\x80\x02K\x01(K\x02K\x031\x85.", (1,)),  # MARK, POP_MARK
        (b"\x80\x04\x8f(K\x01K\x02\x90.", [1, 2]),  # EMPTY_SET, ADDITEMS: a set is read as a list
        (b"\x80\x04(K\x03K\x04\x91.", [3, 4]),  # FROZENSET
        (b"\x80\x02]K\x07a.", [7]),  # EMPTY_LIST, APPEND
        (b"\x80\x02}X\x01\x00\x00\x00kK\x09s.", {"k": 9}),  # EMPTY_DICT, SETITEM
    ],
)
def test_the_opcodes_cpythons_pickler_does_not_write_are_walked_as_the_protocol_defines(data, expected):
    # hand-assembled: a foreign or hostile writer may use them
    assert same(walk(data), expected)


@pytest.mark.parametrize("data", [b"\x80\x02K\x01Q.", b"\x80\x02Pab\n."])  # BINPERSID, PERSID
def test_a_persistent_id_is_refused_not_walked(data):
    with pytest.raises(ValueError, match="is not read"):
        walk(data)

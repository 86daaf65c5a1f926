"""Pins for the model-zip reader's rules (certify/foreign/zip_members.py) at their boundaries and
by their reasons: the bomb rule's 8 MiB and 50x, a member of exactly the size limit, the
encryption flag named as such, bytes that are not a zip, and the views rule (tied weights pass,
many views of one storage do not). Synthetic zips and tensors: no SB3 needed."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import pytest
import torch

from certify.foreign.zip_members import (
    MAX_RATIO,
    RATIO_FREE,
    ForeignModelError,
    check_plain_tensors,
    open_zip,
    read_member,
)

P = Path("model.zip")


def _zip(members: dict[str, bytes], method=zipfile.ZIP_DEFLATED) -> zipfile.ZipFile:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", method) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return zipfile.ZipFile(io.BytesIO(buf.getvalue()))


def test_the_bomb_rule_is_fifty_times_beyond_eight_mib():
    # the documented rule (docs/FOREIGN.md), not the module's own names for it
    assert RATIO_FREE == 8 * 2**20 and MAX_RATIO == 50


@pytest.mark.parametrize(("extra", "bomb"), [(0, False), (1, True)])
def test_a_member_at_exactly_fifty_times_passes_and_one_byte_more_is_a_bomb(extra, bomb):
    z = _zip({"blob": b"x"})
    info = z.getinfo("blob")  # the header's sizes, as a hostile writer may set them
    info.compress_size = RATIO_FREE // MAX_RATIO + 1
    info.file_size = MAX_RATIO * info.compress_size + extra
    try:
        read_member(z, "blob", P, 64 << 20)  # past the rule, the member's own bytes are read (b"x")
        refused = ""
    except ForeignModelError as e:
        refused = str(e)
    assert ("compression bomb" in refused) is bomb


def test_a_member_of_eight_mib_or_less_passes_the_ratio_at_any_size():
    z = _zip({"blob": b"\0" * 16})
    info = z.getinfo("blob")
    info.compress_size, info.file_size = 1, RATIO_FREE
    try:
        read_member(z, "blob", P, 64 << 20)
        refused = ""
    except ForeignModelError as e:
        refused = str(e)
    assert "compression bomb" not in refused
    info.file_size = RATIO_FREE + 1
    with pytest.raises(ForeignModelError, match="compression bomb"):
        read_member(z, "blob", P, 64 << 20)


@pytest.mark.parametrize("method", [zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED])
def test_a_member_of_exactly_the_size_limit_is_read_and_one_byte_over_is_refused(method):
    data = bytes(range(256)) * 4
    z = _zip({"m": data}, method)
    assert read_member(z, "m", P, len(data)) == data
    with pytest.raises(ForeignModelError, match=f"is {len(data)} bytes, over the {len(data) - 1} limit"):
        read_member(z, "m", P, len(data) - 1)


def test_the_encryption_flag_is_refused_as_encryption():
    z = _zip({"m": b"abc"})
    z.getinfo("m").flag_bits |= 0x1
    with pytest.raises(ForeignModelError, match="is encrypted \\(SB3 never encrypts"):
        read_member(z, "m", P, 1 << 20)
    z2 = _zip({"m": b"abc"})
    z2.getinfo("m").flag_bits |= 0x8  # a data descriptor: not encryption
    assert read_member(z2, "m", P, 1 << 20) == b"abc"


@pytest.mark.parametrize("raw", [b"", b"not a zip at all", b"PK\x03\x04" + b"\0" * 30])
def test_bytes_that_are_not_a_zip_are_one_line(raw):
    with pytest.raises(ForeignModelError, match="not a zip"):
        open_zip(raw, P)


def test_an_absent_member_is_none_unless_required():
    z = _zip({"m": b"abc"})
    assert read_member(z, "other", P, 10, required=False) is None
    with pytest.raises(ForeignModelError, match="no 'other' inside"):
        read_member(z, "other", P, 10)


def test_tied_weights_pass_and_many_views_of_one_storage_do_not():
    t = torch.zeros(2**20)  # 4 MiB: the rule's 1 MiB slack alone cannot hold two views
    check_plain_tensors({"a": t, "b": t}, P)  # tied: twice the storage, the rule's allowance
    check_plain_tensors({"a": t, "b": t[: 2**18]}, P)
    with pytest.raises(ForeignModelError, match="view"):
        check_plain_tensors({"a": t, "b": t, "c": t}, P)

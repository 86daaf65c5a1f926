"""The members of a model zip and the tensors of its state dict, checked before anything is built.

A zip from a user is read as hostile: every way a member can fail to decompress (a bad CRC, a
corrupt deflate stream, an unknown compression method, the encryption flag, a stream that holds
more than its header says) ends in one ForeignModelError line, and a member that would inflate far
beyond its compressed size is refused before it is inflated. Tensors that are not plain (sparse,
quantized, nested or meta tensors, another device) are refused before any operation touches them,
and so is a tensor whose logical size exceeds the bytes of its storage (a stride-0 `expand` in a
small file asks for gigabytes as soon as it is copied): after these checks the state dict holds
at most as many values as the file holds bytes. Cost: O(size of the file).
"""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

import torch

MiB = 1 << 20
# Compressed network weights shrink by little (random floats); a member inflating more than this
# ratio beyond a few MiB is a compression bomb, not a model.
MAX_RATIO = 50
RATIO_FREE = 8 * MiB
READABLE = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflate", zipfile.ZIP_BZIP2: "bzip2",
            zipfile.ZIP_LZMA: "lzma"}  # fmt: skip
PLAIN_DTYPES = (torch.float16, torch.bfloat16, torch.float32, torch.float64)


class ForeignModelError(ValueError):
    """A file that is not a model this reader supports (message: one line, naming what is missing)."""


def open_zip(raw: bytes, path: Path) -> zipfile.ZipFile:
    import io

    try:
        return zipfile.ZipFile(io.BytesIO(raw))
    except (zipfile.BadZipFile, zlib.error, ValueError, EOFError, OverflowError, NotImplementedError):
        raise ForeignModelError(f"{path}: not a zip (an SB3 model is the zip model.save writes)") from None


def member_info(z: zipfile.ZipFile, name: str, path: Path) -> zipfile.ZipInfo | None:
    try:
        return z.getinfo(name)
    except KeyError:
        return None


def read_member(z: zipfile.ZipFile, name: str, path: Path, limit: int, required: bool = True) -> bytes | None:
    """The bytes of member `name`, at most `limit` of them, or a one-line refusal saying why the
    member cannot be read. None for an absent member that is not required."""
    info = member_info(z, name, path)
    if info is None:
        if required:
            raise ForeignModelError(f"{path}: not a Stable-Baselines3 model zip (no '{name}' inside)")
        return None
    if info.flag_bits & 0x1:
        raise ForeignModelError(f"{path}: its '{name}' is encrypted (SB3 never encrypts a model)")
    if info.compress_type not in READABLE:
        raise ForeignModelError(f"{path}: its '{name}' uses compression method {info.compress_type}, not one of "
                                f"{', '.join(READABLE.values())}")  # fmt: skip
    if info.file_size > limit:
        raise ForeignModelError(f"{path}: its '{name}' is {info.file_size} bytes, over the {limit} limit")
    if info.file_size > RATIO_FREE and info.file_size > MAX_RATIO * max(info.compress_size, 1):
        raise ForeignModelError(f"{path}: its '{name}' would inflate {info.compress_size} bytes to {info.file_size} "
                                f"(over {MAX_RATIO}x): a compression bomb, not a model")  # fmt: skip
    try:
        with z.open(info) as f:
            data = f.read(info.file_size + 1)  # to its header's size (<= limit), then its CRC is checked
    except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError, ValueError, OSError) as e:
        why = "bad CRC" if "CRC" in str(e) else type(e).__name__ if not str(e) else " ".join(str(e).split())[:120]
        raise ForeignModelError(f"{path}: its '{name}' cannot be decompressed ({why})") from None
    if len(data) > limit:
        raise ForeignModelError(f"{path}: its '{name}' holds more than the {limit} bytes allowed")
    return data


def check_plain_tensors(sd: dict, path: Path) -> None:
    """Every value a dense CPU floating-point tensor no larger than its storage; then finite.
    Raises ForeignModelError naming the first offending tensor (its name written out safely)."""
    from common.shown_text import shown

    storages: dict[int, int] = {}
    logical = 0
    for k, v in sd.items():
        what = f"{path}: tensor {shown(k)[:80]!r}"
        if v.is_nested or v.layout != torch.strided:
            kind = "nested" if v.is_nested else str(v.layout).removeprefix("torch.")
            raise ForeignModelError(f"{what} is not dense ({kind}): only plain tensors are read")
        if v.is_meta or v.device.type != "cpu":
            raise ForeignModelError(f"{what} is on device {v.device.type!r}, not a CPU tensor with values")
        if v.is_quantized or v.dtype not in PLAIN_DTYPES:
            raise ForeignModelError(f"{what} has dtype {str(v.dtype).removeprefix('torch.')}: not finite floating point")
        held = v.untyped_storage().nbytes()
        if v.numel() * v.element_size() > held:
            raise ForeignModelError(f"{what} has {v.numel()} values over a storage of {held} bytes (strides "
                                    f"{tuple(v.stride())[:4]}): a tensor larger than its file is refused")  # fmt: skip
        storages[v.untyped_storage().data_ptr()] = held
        logical += v.numel() * v.element_size()
    if logical > 2 * sum(storages.values()) + MiB:  # many views of one storage: tied weights are two, not thousands
        raise ForeignModelError(f"{path}: its tensors view {logical} bytes of {sum(storages.values())} stored: refused")
    for k, v in sd.items():
        if not bool(torch.isfinite(v).all()):
            raise ForeignModelError(f"{path}: tensor {shown(k)[:80]!r} is not finite floating point")

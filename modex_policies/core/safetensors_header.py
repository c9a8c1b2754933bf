"""A validated reader of a safetensors file's header, so a bad file is refused before any of
its tensors is read or any network is built for it.

Layout (https://github.com/huggingface/safetensors, "Format"): an unsigned little-endian
64-bit length N, N bytes of a UTF-8 JSON object, then the byte buffer. The object maps each
tensor name to ``{"dtype", "shape", "data_offsets": [begin, end]}`` (offsets into the buffer)
and may hold ``"__metadata__"``, a string -> string map. :func:`read_header` checks all of it
(types, sizes, that the tensors tile the buffer exactly, as ``safetensors`` itself requires)
and names what is wrong, and what the file looks like when it is another kind of file.
"""

from __future__ import annotations

import json
import math
import os
import struct
import zipfile
from dataclasses import dataclass
from pathlib import Path

#: The largest header safetensors reads (its ``MAX_HEADER_SIZE``).
MAX_HEADER_BYTES = 100_000_000
#: Bytes per element of each safetensors dtype this reader accepts.
DTYPE_BYTES = {
    "BOOL": 1,
    "U8": 1,
    "I8": 1,
    "F8_E5M2": 1,
    "F8_E4M3": 1,
    "I16": 2,
    "U16": 2,
    "F16": 2,
    "BF16": 2,
    "I32": 4,
    "U32": 4,
    "F32": 4,
    "I64": 8,
    "U64": 8,
    "F64": 8,
}
METADATA_KEY = "__metadata__"
ENTRY_KEYS = frozenset({"data_offsets", "dtype", "shape"})


class HeaderError(ValueError):
    """A file is not a well-formed safetensors file; the message names the file and why.

    Attributes:
        looks_like: what the file seems to be instead (``"a torch.save (zip) file"``, ...),
            or ``None`` when it is not recognised.
    """

    def __init__(self, message: str, looks_like: str | None = None):
        super().__init__(message)
        self.looks_like = looks_like


@dataclass(frozen=True)
class TensorEntry:
    """One tensor of the header: dtype name, shape and its [begin, end) bytes in the buffer."""

    dtype: str
    shape: tuple[int, ...]
    begin: int
    end: int

    @property
    def numel(self) -> int:
        return math.prod(self.shape)


@dataclass(frozen=True)
class Header:
    """A checked header: the metadata, every tensor's entry and the file's size in bytes."""

    metadata: dict[str, str]
    tensors: dict[str, TensorEntry]
    file_size: int


def looks_like(path: Path, head: bytes) -> str | None:
    """What a file that is not safetensors seems to be, from its first bytes."""
    if head.startswith(b"PK"):
        try:
            with zipfile.ZipFile(path) as z:
                names = z.namelist()
        except (zipfile.BadZipFile, OSError):
            return "a damaged zip archive"
        if names and all(n.endswith(".npy") for n in names):
            shown = ", ".join(n[:-4] for n in names[:4]) + (", ..." if len(names) > 4 else "")
            return f"a NumPy .npz archive (arrays {shown}: an evaluation bank or an episode file?)"
        if any(n.endswith("data.pkl") for n in names):
            return "a torch.save (zip) file"
        return "a zip archive"
    magic = {
        b"\x93NUMPY": "a NumPy .npy array",
        b"\x1f\x8b": "a gzip file",
        b"\x89HDF\r\n\x1a\n": "an HDF5 file",
        b"\x89PNG": "a PNG image",
    }
    for start, kind in magic.items():
        if head.startswith(start):
            return kind
    if head[:1] == b"\x80" and head[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05"):
        return "a Python pickle"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return None
    if text and all(c.isprintable() or c in "\t\r\n" for c in text):
        return f"a text file (it starts with {text[:24]!r})"
    return None


def _refuse(path: Path, problem: str, head: bytes) -> HeaderError:
    kind = looks_like(path, head)
    if kind is not None:
        return HeaderError(f"{path} is {kind}, not a safetensors file", looks_like=kind)
    return HeaderError(f"{path} {problem}")


def _no_duplicates(pairs: list[tuple[str, object]]) -> dict:
    out = dict(pairs)
    if len(out) != len(pairs):
        seen = [k for i, (k, _) in enumerate(pairs) if k in dict(pairs[:i])]
        raise ValueError(f"key {seen[0]!r} appears twice")
    return out


def read_header(path: str | os.PathLike) -> Header:
    """Read and check the header of the safetensors file ``path`` (its tensor bytes unread).

    Raises:
        HeaderError: not a safetensors file (too short, a header length beyond the file,
            invalid JSON, a malformed entry or metadata, tensors that do not tile the buffer).
    """
    path = Path(path)
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(min(size, 64))
        if size < 8:
            raise _refuse(path, f"is {size} bytes long: too short for a safetensors header", head)
        (n,) = struct.unpack("<Q", head[:8])
        if n > size - 8:
            raise _refuse(
                path,
                f"is not a complete safetensors file: its header claims {n} bytes but the "
                f"file has {size - 8} after the length field (truncated or not a checkpoint)",
                head,
            )
        if n > MAX_HEADER_BYTES:
            raise _refuse(path, f"has a {n}-byte header, over safetensors' limit", head)
        f.seek(8)
        raw = f.read(n)
    try:
        header = json.loads(raw, object_pairs_hook=_no_duplicates)
    except (UnicodeDecodeError, ValueError, RecursionError) as e:  # deep nesting too
        raise _refuse(path, f"is not a safetensors file (unreadable header: {e})", head) from None
    if not isinstance(header, dict):
        raise _refuse(path, "is not a safetensors file (header is not a JSON object)", head)
    metadata = _metadata(header.pop(METADATA_KEY, None), path)
    tensors = {name: _entry(name, value, path) for name, value in header.items()}
    _check_layout(tensors, size - 8 - n, path)
    return Header(metadata, tensors, size)


def _metadata(value: object, path: Path) -> dict[str, str]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise HeaderError(
            f"{path} has a malformed safetensors header: {METADATA_KEY} is a "
            f"{type(value).__name__}, not an object of strings"
        )
    for key, v in value.items():
        if not isinstance(v, str):
            raise HeaderError(
                f"{path} has a malformed safetensors header: metadata value {key!r} is a "
                f"{type(v).__name__} ({v!r:.40}), not a string"
            )
    return value


def _count_list(x: object, length: int | None = None) -> bool:
    """A list (of ``length`` items) of non-negative ints (JSON's true/false are not ints)."""
    return (
        type(x) is list
        and (length is None or len(x) == length)
        and all(type(i) is int and i >= 0 for i in x)
    )


def _entry(name: str, value: object, path: Path) -> TensorEntry:
    def bad(problem: str) -> HeaderError:
        return HeaderError(f"{path} has a malformed safetensors header: tensor {name!r} {problem}")

    if type(value) is not dict or value.keys() != ENTRY_KEYS:
        got = sorted(value) if isinstance(value, dict) else type(value).__name__
        raise bad(f"is not an object with keys {sorted(ENTRY_KEYS)} (got {got})")
    dtype, shape, offsets = value["dtype"], value["shape"], value["data_offsets"]
    if type(dtype) is not str or dtype not in DTYPE_BYTES:
        raise bad(f"has dtype {dtype!r}, not one of {sorted(DTYPE_BYTES)}")
    if not _count_list(shape):
        raise bad(f"has shape {shape!r}, not a list of non-negative ints")
    if not _count_list(offsets, 2):
        raise bad(f"has data_offsets {offsets!r}, not a [begin, end] pair of non-negative ints")
    begin, end = offsets
    if begin > end:
        raise bad(f"has data_offsets {offsets!r}: begin after end")
    need = math.prod(shape) * DTYPE_BYTES[dtype]
    if end - begin != need:
        raise bad(
            f"has data_offsets {offsets!r} ({end - begin} bytes), but {dtype} of shape "
            f"{shape} takes {need} bytes"
        )
    return TensorEntry(dtype, tuple(shape), begin, end)


def _check_layout(tensors: dict[str, TensorEntry], buffer_len: int, path: Path) -> None:
    """The tensors must tile the byte buffer: no overlap, no gap, nothing beyond its end."""
    end = max((e.end for e in tensors.values()), default=0)
    if end > buffer_len:
        raise HeaderError(
            f"{path} is truncated: its tensors need {end} bytes after the header, the file has "
            f"{buffer_len}"
        )
    pos, prev = 0, None
    for name, e in sorted(tensors.items(), key=lambda kv: (kv[1].begin, kv[1].end)):
        if e.begin != pos:
            if prev is None:
                what = "leaves a gap at the start of the buffer"
            elif e.begin < pos:
                what = f"overlaps {prev!r} (which ends at {pos})"
            else:
                what = f"leaves a gap after {prev!r} (which ends at {pos})"
            raise HeaderError(
                f"{path} has a malformed safetensors header: tensor {name!r} at bytes "
                f"[{e.begin}, {e.end}) {what}"
            )
        pos, prev = e.end, name
    if pos != buffer_len:
        raise HeaderError(
            f"{path} has {buffer_len - pos} bytes after its last tensor (not a safetensors "
            "file written whole)"
        )

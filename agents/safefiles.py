"""Strict readers for the files a model or checkpoint is made of: JSON, ``.npz``, safetensors.

Nothing here unpickles, and nothing is allocated before its declared size is checked
(:mod:`agents.limits`):

- every file is opened through :func:`apc_env.safeio.open_regular`: a regular file inside
  its folder (:func:`member`: a link or ``..`` out of it is refused), opened non-blocking so
  that a FIFO cannot hang, its size on the descriptor checked before a byte is read;
- JSON (:func:`read_json`) is parsed by ``json`` with NaN, infinities, duplicate keys and
  integers of more than 4,300 digits refused, then its nesting is checked;
- an ``.npz`` (:func:`read_arrays`) is read member by member through its zip directory and
  each member's ``.npy`` header (numpy's ``read_magic`` / ``read_array_header_*``): the
  compressed and uncompressed sizes, the dtype (plain numbers and bools: an object array,
  the one place an ``.npz`` can hold a pickle, is refused) and the shape must agree with
  one another and with the limits before the data are read, and the zip's CRC is checked;
- a safetensors file (:func:`read_tensors`) has its 8-byte header length and JSON header
  parsed here, each tensor's dtype, shape and offsets checked against the header and the
  file's real size (and against the tensors the caller expects), before safetensors
  parses it; float tensors must be finite.

Every refusal is a :class:`ModelFileError`: one line naming the file, the member and what
is wrong, quoting at most a short excerpt of what it read (:func:`apc_env.safeio.excerpt`).
"""

from __future__ import annotations

import json
import math
import os
import zipfile
import zlib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from apc_env.safeio import UnsafeFileError, excerpt, inside, open_regular, read_regular

from . import limits

__all__ = ["ModelFileError", "check_entries", "check_finite", "entries", "member", "parse_json", "quoted",
           "read_arrays", "read_json", "read_tensors", "write_json", "write_tensors"]


class ModelFileError(ValueError):
    """A model or checkpoint file that is refused: a user error (the message names the file and why)."""


def check_entries(where: Any, found: Iterable[str], expected: Iterable[str], what: str = "entry") -> None:
    """ModelFileError unless ``found`` is exactly ``expected`` (naming the first missing or unexpected one)."""
    found, expected = set(found), set(expected)
    missing = sorted(expected - found, key=str)
    if missing:
        raise ModelFileError(f"{where}: missing {what} {quoted(missing[0])}")
    extra = sorted(found - expected, key=str)
    if extra:
        raise ModelFileError(f"{where}: unexpected {what} {quoted(extra[0])} (refusing what the format does not hold)")


def quoted(name: Any, limit: int = 60) -> str:
    """A name read from a file, quoted and cut for a message (``'obs_mean'``)."""
    return f"'{excerpt(name, limit)}'" if isinstance(name, str) else excerpt(name, limit)


# ---------------------------------------------------------------------------- files in a folder

def member(folder: Path, name: str) -> Path:
    """``folder / name`` resolved; ModelFileError if it leaves ``folder`` (a link or ``..`` out of it)."""
    try:
        return inside(folder, name)
    except UnsafeFileError as err:
        raise ModelFileError(str(err)) from None


def entries(folder: Path) -> list[str]:
    """The names in ``folder`` (at most MAX_NPZ_MEMBERS of them are looked at: a format has a handful)."""
    try:
        with os.scandir(folder) as it:
            names = []
            for entry in it:
                names.append(entry.name)
                if len(names) > limits.MAX_NPZ_MEMBERS:
                    raise ModelFileError(f"{folder}: more than {limits.MAX_NPZ_MEMBERS:,} entries; not a model folder")
            return names
    except OSError as err:
        raise ModelFileError(f"{folder}: cannot list it ({err.strerror})") from None


def _read(path: Path, max_bytes: int, what: str) -> bytes:
    try:
        return read_regular(path, max_bytes, what)
    except UnsafeFileError as err:
        raise ModelFileError(str(err)) from None


# ---------------------------------------------------------------------------- JSON

def _no_constant(text: str) -> Any:
    raise ValueError(f"{text} is not a number the format holds")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{excerpt(text, 30)} overflows a float")
    return value


def _unique(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {excerpt(key, 40)}")
        out[key] = value
    return out


def _depth(value: Any) -> int:
    """The nesting depth of a parsed JSON value (iterative)."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, (dict, list)):
            deepest = max(deepest, depth)
            if depth > limits.MAX_JSON_DEPTH:
                return depth
            stack.extend((v, depth + 1) for v in (node.values() if isinstance(node, dict) else node))
    return deepest


def parse_json(raw: bytes, where: Any) -> Any:
    """JSON bytes, strictly: no NaN or infinities, no duplicate keys, at most MAX_JSON_DEPTH deep."""
    try:
        data = json.loads(raw, parse_constant=_no_constant, parse_float=_finite_float, object_pairs_hook=_unique)
    except RecursionError:
        raise ModelFileError(f"{where}: nested too deeply (at most {limits.MAX_JSON_DEPTH} levels)") from None
    except UnicodeDecodeError:
        raise ModelFileError(f"{where}: not a JSON file (not UTF-8 text)") from None
    except json.JSONDecodeError as err:
        raise ModelFileError(f"{where}: not a JSON file ({err.msg} at line {err.lineno})") from None
    except ValueError as err:  # one of the hooks, or an integer of more than 4,300 digits
        raise ModelFileError(f"{where}: not a JSON file the format reads ({excerpt(str(err), 80)})") from None
    if _depth(data) > limits.MAX_JSON_DEPTH:
        raise ModelFileError(f"{where}: nested more than {limits.MAX_JSON_DEPTH} levels deep")
    return data


def read_json(path: Path, keys: Iterable[str] | None = None, max_bytes: int = limits.MAX_JSON_BYTES) -> Any:
    """A JSON file (an object with exactly ``keys``, if given) of at most ``max_bytes``."""
    data = parse_json(_read(path, max_bytes, "file"), path)
    if keys is not None:
        if not isinstance(data, dict):
            raise ModelFileError(f"{path}: expected a JSON object")
        check_entries(path, data, keys, "key")
    return data


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON (floats round-trip exactly)."""
    Path(path).write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")


# ---------------------------------------------------------------------------- .npz

_ARRAY_KINDS = "biuf"
"""The dtype kinds an ``.npz`` of the format holds: bool, signed and unsigned integers, floats."""
_NPY_MAGIC = b"\x93NUMPY"
_ZIP_MAGIC = b"PK\x03\x04"


def _npy_header(stream: Any, where: str) -> tuple[tuple[int, ...], bool, np.dtype]:
    """``(shape, fortran_order, dtype)`` of an ``.npy`` stream positioned at its start (its data not read)."""
    version = np.lib.format.read_magic(stream)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(stream, max_header_size=limits.MAX_NPY_HEADER_BYTES)
    elif version in ((2, 0), (3, 0)):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(stream, max_header_size=limits.MAX_NPY_HEADER_BYTES)
    else:
        raise ModelFileError(f"{where}: .npy version {version} (the format reads 1.0 to 3.0)")
    if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None or dtype.kind not in _ARRAY_KINDS:
        detail = "pickled objects" if dtype.hasobject else f"dtype {excerpt(str(dtype), 40)}"
        raise ModelFileError(f"{where}: holds {detail}; the format holds plain numbers and bools only")
    if dtype.byteorder == ">":
        raise ModelFileError(f"{where}: big-endian dtype {dtype.str}; the format holds little-endian arrays")
    if len(shape) > limits.MAX_ARRAY_DIMS or any(d < 0 for d in shape):
        raise ModelFileError(f"{where}: shape {excerpt(shape, 60)} (at most {limits.MAX_ARRAY_DIMS} non-negative sizes)")
    return shape, fortran, dtype


def read_arrays(path: Path, keys: Iterable[str] | None = None, max_bytes: int = limits.MAX_NORM_BYTES,
                budget: Mapping[str, int] | None = None, finite: bool | str = True) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` (exactly ``keys``, if given), every size checked before any data are read.

    ``max_bytes`` bounds the file and the sum of its members' uncompressed sizes, except for the
    members that ``budget`` names, each of which may add up to its own bound. ``finite``: float
    arrays must hold no NaN (``"nan"``: no NaN, infinities allowed) or neither NaN nor infinities.
    """
    budget = dict(budget or {})
    limit = max_bytes + sum(budget.values())
    try:
        with open_regular(path, limit, "file") as f:
            head = f.read(len(_NPY_MAGIC))
            if head.startswith(_NPY_MAGIC):
                raise ModelFileError(f"{path}: a .npy file where an .npz archive (a zip of .npy arrays) belongs")
            if not head.startswith(_ZIP_MAGIC):
                raise ModelFileError(f"{path}: not an .npz archive (a zip of .npy arrays)")
            f.seek(0)
            with zipfile.ZipFile(f) as z:
                return _read_members(path, z, keys, max_bytes, budget, finite)
    except UnsafeFileError as err:
        raise ModelFileError(str(err)) from None
    except ModelFileError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError, OSError, ValueError, KeyError,
            NotImplementedError, RuntimeError, OverflowError, RecursionError) as err:
        detail = excerpt(" ".join(str(err).split()), 80) or type(err).__name__
        raise ModelFileError(f"{path}: not a readable .npz archive ({detail})") from None


def _read_members(path: Path, z: zipfile.ZipFile, keys: Iterable[str] | None, max_bytes: int,
                  budget: dict[str, int], finite: bool | str) -> dict[str, np.ndarray]:
    infos = z.infolist()
    if len(infos) > limits.MAX_NPZ_MEMBERS:
        raise ModelFileError(f"{path}: {len(infos):,} members (at most {limits.MAX_NPZ_MEMBERS:,})")
    names: dict[str, zipfile.ZipInfo] = {}
    for info in infos:
        where = f"{path}: member {quoted(info.filename)}"
        if not info.filename.endswith(".npy") or "/" in info.filename:
            raise ModelFileError(f"{where}: not an .npy array (refusing what the format does not hold)")
        name = info.filename[: -len(".npy")]
        if name in names:
            raise ModelFileError(f"{where}: given twice")
        if info.flag_bits & 0x1:
            raise ModelFileError(f"{where}: encrypted")
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            raise ModelFileError(f"{where}: compression method {info.compress_type} (the format writes stored or "
                                 "deflated members)")
        names[name] = info
    if keys is not None:
        check_entries(path, names, keys, "array")
    general = 0
    for name, info in names.items():
        own = budget.get(name)
        if own is not None:
            if info.file_size > own:
                raise ModelFileError(f"{path}: member {quoted(info.filename)}: {info.file_size:,} bytes "
                                     f"uncompressed, more than the {own:,} its run's config needs")
            continue
        general += info.file_size
        if general > max_bytes:
            raise ModelFileError(f"{path}: its members hold more than {max_bytes:,} bytes uncompressed "
                                 f"(at {quoted(info.filename)}: {info.file_size:,} bytes)")
    shapes = {}
    for name, info in names.items():  # every header before any data
        where = f"{path}: member {quoted(info.filename)}"
        with z.open(info) as stream:
            shape, fortran, dtype = _npy_header(stream, where)
            offset = stream.tell()
        count = math.prod(shape)
        if offset + count * dtype.itemsize != info.file_size:
            raise ModelFileError(f"{where}: its header declares {excerpt(shape, 60)} x {dtype.str} "
                                 f"({count * dtype.itemsize:,} bytes of data), the member holds "
                                 f"{info.file_size - offset:,}")
        shapes[name] = (shape, fortran, dtype, offset)
    out = {}
    for name, (shape, fortran, dtype, offset) in shapes.items():
        info = names[name]
        where = f"{path}: member {quoted(info.filename)}"
        buf = bytearray(info.file_size - offset)
        with z.open(info) as stream:
            stream.read(offset)
            got = stream.readinto(buf)
            if got != len(buf) or stream.read(1):
                raise ModelFileError(f"{where}: holds {got:,} bytes of data, its header declares {len(buf):,}")
        array = np.frombuffer(buf, dtype=dtype).reshape(shape, order="F" if fortran else "C")
        if finite and dtype.kind == "f":
            bad = np.isnan(array).any() if finite == "nan" else not np.isfinite(array).all()
            if bad:
                raise ModelFileError(f"{where}: holds {'NaN' if finite == 'nan' else 'NaN or infinite'} values")
        out[name] = array
    return out


# ---------------------------------------------------------------------------- safetensors

_DTYPES = {"F64": ("float64", 8), "F32": ("float32", 4), "F16": ("float16", 2), "BF16": ("bfloat16", 2),
           "I64": ("int64", 8), "I32": ("int32", 4), "I16": ("int16", 2), "I8": ("int8", 1), "U8": ("uint8", 1),
           "BOOL": ("bool", 1)}
"""safetensors dtypes the format reads: its name -> (torch's name, bytes per element)."""
_TENSOR_KEYS = {"dtype", "shape", "data_offsets"}


def _is_count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def tensor_header(data: bytes, path: Path) -> dict[str, tuple[str, tuple[int, ...]]]:
    """``{name: (torch dtype name, shape)}`` of a safetensors file's bytes, every entry checked against the file.

    The header is 8 bytes of little-endian length and a JSON object; each tensor's
    ``data_offsets`` must lie in the data that follows, hold exactly its shape times its
    dtype's size, and together cover the data without a gap or an overlap (the format's rule).
    """
    if len(data) < 8:
        raise ModelFileError(f"{path}: {len(data)} bytes, shorter than a safetensors header's 8-byte length")
    size = int.from_bytes(data[:8], "little")
    if size > limits.MAX_SAFETENSORS_HEADER_BYTES:
        raise ModelFileError(f"{path}: its safetensors header declares {size:,} bytes, more than the "
                             f"{limits.MAX_SAFETENSORS_HEADER_BYTES:,} allowed")
    if 8 + size > len(data):
        raise ModelFileError(f"{path}: its safetensors header declares {size:,} bytes, the file has only "
                             f"{len(data) - 8:,} after the length")
    header = parse_json(data[8 : 8 + size], f"{path}: safetensors header")
    if not isinstance(header, dict):
        raise ModelFileError(f"{path}: its safetensors header is not a JSON object")
    meta = header.pop("__metadata__", None)
    if meta:
        first = sorted(meta)[0] if isinstance(meta, dict) else meta
        raise ModelFileError(f"{path}: unexpected metadata {excerpt(first, 40)} in the safetensors header")
    if len(header) > limits.MAX_TENSORS:
        raise ModelFileError(f"{path}: {len(header):,} tensors (at most {limits.MAX_TENSORS:,})")
    body = len(data) - 8 - size
    spans, out = [], {}
    for name, entry in header.items():
        where = f"{path}: tensor {quoted(name)}"
        if not isinstance(entry, dict) or set(entry) != _TENSOR_KEYS:
            raise ModelFileError(f"{where}: not a tensor entry (needs exactly dtype, shape and data_offsets)")
        dtype, shape, offsets = entry["dtype"], entry["shape"], entry["data_offsets"]
        if dtype not in _DTYPES:
            raise ModelFileError(f"{where}: dtype {excerpt(dtype, 20)} (the format reads {', '.join(_DTYPES)})")
        if not isinstance(shape, list) or len(shape) > limits.MAX_ARRAY_DIMS or not all(map(_is_count, shape)):
            raise ModelFileError(f"{where}: shape {excerpt(shape, 60)} is not a list of sizes")
        if not isinstance(offsets, list) or len(offsets) != 2 or not all(map(_is_count, offsets)):
            raise ModelFileError(f"{where}: data_offsets {excerpt(offsets, 60)} are not two byte offsets")
        begin, end = offsets
        nbytes = math.prod(shape) * _DTYPES[dtype][1]
        if not begin <= end <= body or end - begin != nbytes:
            raise ModelFileError(f"{where}: {dtype} {excerpt(shape, 60)} needs {nbytes:,} bytes, its offsets "
                                 f"[{begin:,}, {end:,}] give {end - begin:,} of the file's {body:,}")
        spans.append((begin, end, name))
        out[name] = (_DTYPES[dtype][0], tuple(shape))
    position = 0
    for begin, end, name in sorted(spans):
        if begin != position:
            raise ModelFileError(f"{path}: tensor {quoted(name)} starts at byte {begin:,} of the data, not at "
                                 f"{position:,} (the data must be covered without gaps or overlaps)")
        position = end
    if position != body:
        raise ModelFileError(f"{path}: {body - position:,} bytes after the last tensor (the data must be covered "
                             "without gaps)")
    return out


def read_tensors(path: Path, keys: Iterable[str] | None = None, max_bytes: int = limits.MAX_POLICY_BYTES,
                 expected: Mapping[str, tuple[str, tuple[int, ...]]] | None = None) -> dict[str, Any]:
    """The torch tensors of a safetensors file, checked (see :func:`tensor_header`) before safetensors parses it.

    ``keys``: the tensors it must hold, exactly; ``expected``: ``{name: (torch dtype name,
    shape)}`` it must hold, exactly (a network's, :func:`agents.modelfile.tensor_specs`).
    Float tensors must be finite.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load

    data = _read(path, max_bytes, "file")
    header = tensor_header(data, path)
    if keys is not None:
        check_entries(path, header, keys, "tensor")
    if expected is not None:
        check_entries(path, header, expected, "tensor")
        for name, (dtype, shape) in header.items():
            if (dtype, shape) != tuple(expected[name]):
                want_dtype, want_shape = expected[name]
                raise ModelFileError(f"{path}: tensor {quoted(name)} is {dtype} {excerpt(shape, 60)}, the network's "
                                     f"{want_dtype} {excerpt(tuple(want_shape), 60)}: it does not fit the network its "
                                     "config describes")
    try:
        tensors = load(data)
    except (SafetensorError, ValueError, RuntimeError, OverflowError) as err:
        detail = excerpt(" ".join(str(err).split()), 80) or type(err).__name__
        raise ModelFileError(f"{path}: not a safetensors file ({detail})") from None
    for name, tensor in tensors.items():
        check_finite(tensor, f"{path}: tensor {quoted(name)}")
    return tensors


def check_finite(tensor: Any, where: str) -> None:
    """ModelFileError if a torch float tensor holds NaN or infinities."""
    import torch

    if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
        raise ModelFileError(f"{where}: holds NaN or infinite values")


def write_tensors(path: Path, tensors: dict[str, Any]) -> None:
    """Write torch tensors to a safetensors file (contiguous CPU copies, no metadata)."""
    from safetensors.torch import save_file

    save_file({k: v.detach().cpu().contiguous().clone() for k, v in tensors.items()}, str(path))

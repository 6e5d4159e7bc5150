"""Reading files a stranger may have made: only regular files, only as many bytes as stated, never blocking.

Every file the package reads on a user's behalf (a scenario YAML, an agent config, a model
folder's members) goes through :func:`read_regular`: it opens the path non-blocking (so a
FIFO cannot hang the open), checks on the *opened descriptor* that it is a regular file (so
FIFOs, sockets and devices such as ``/dev/zero`` are refused, and a swap between a check and
the open changes nothing), and refuses a file larger than the caller's limit before reading
a byte of it. :func:`inside` resolves a member of a folder and refuses one that leaves it
(through ``..`` or a symlink). :func:`excerpt` is the one way a refusal quotes what it read:
a short, bounded text, however large or deeply nested the value is.

Every refusal is an :class:`UnsafeFileError` (a ``ValueError``) with a one-line message
that names the file; callers that own a format (scenarios, model folders) re-raise it as
their own error type.
"""

from __future__ import annotations

import os
import reprlib
import stat
from pathlib import Path
from typing import Any

__all__ = ["MAX_PATH_CHARS", "UnsafeFileError", "check_path_text", "excerpt", "inside", "read_regular"]

MAX_PATH_CHARS = 1024
"""The longest path text accepted from a user (Linux's PATH_MAX is 4096, a file name 255 bytes)."""

_EXCERPT = reprlib.Repr()
_EXCERPT.maxlevel = 2
_EXCERPT.maxdict = _EXCERPT.maxlist = _EXCERPT.maxtuple = _EXCERPT.maxset = 4
_EXCERPT.maxstring = _EXCERPT.maxother = 40
_EXCERPT.maxlong = 24


class UnsafeFileError(ValueError):
    """A file refused before it was read: not a regular file, too large, outside its folder, or unreadable."""


def excerpt(value: Any, limit: int = 80) -> str:
    """A bounded ``repr`` of ``value`` for an error message: at most ``limit`` characters, whatever it holds.

    A string is quoted as it is (white space folded), cut at ``limit``.
    ``reprlib`` cuts every level (a few items, a few levels, long strings and integers
    elided), so neither a YAML alias bomb nor a 5,000-digit integer is expanded.
    """
    text = value if isinstance(value, str) else _EXCERPT.repr(value)
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_path_text(text: str, what: str) -> None:
    """Refuse a path text that no file system would take (too long, or with a NUL), naming ``what``."""
    if len(text) > MAX_PATH_CHARS:
        raise UnsafeFileError(f"{what}: a path of {len(text)} characters (at most {MAX_PATH_CHARS}): "
                              f"{excerpt(text, 40)}")
    if "\0" in text:
        raise UnsafeFileError(f"{what}: a path with a NUL character")


def inside(folder: str | os.PathLike[str], member: str | os.PathLike[str]) -> Path:
    """``folder / member`` resolved (symlinks followed), refused unless it stays inside ``folder`` resolved."""
    root = Path(folder).resolve()
    target = (root / member).resolve()
    if target != root and root not in target.parents:
        raise UnsafeFileError(f"{Path(folder) / member}: leaves its folder {Path(folder)} (a link or '..' "
                              f"to {excerpt(str(target), 60)}); a folder's files must be inside it")
    return target


def read_regular(path: str | os.PathLike[str], max_bytes: int, what: str = "file") -> bytes:
    """The bytes of the regular file at ``path``, refused (UnsafeFileError) before reading if it is not one
    or is larger than ``max_bytes``.

    Opened with ``O_NONBLOCK`` so that a FIFO returns at once, then checked with ``fstat``
    on the descriptor: what is read is what was checked. A file that grows while it is read
    is cut at ``max_bytes + 1`` bytes and refused as too large.
    """
    where = f"{what} '{excerpt(str(path), 200)}'"
    check_path_text(str(path), what)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as err:
        raise UnsafeFileError(f"{where}: cannot read it ({err.strerror})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise UnsafeFileError(f"{where}: not a regular file ({_kind(info.st_mode)}); refusing to read it")
        if info.st_size > max_bytes:
            raise UnsafeFileError(f"{where}: {info.st_size:,} bytes, more than the {max_bytes:,} allowed")
        chunks, left = [], max_bytes + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        data = b"".join(chunks)
    except OSError as err:
        raise UnsafeFileError(f"{where}: cannot read it ({err.strerror})") from None
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise UnsafeFileError(f"{where}: grew past the {max_bytes:,} bytes allowed while it was read")
    return data


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"

"""Reading files a stranger may have made (only regular files, only as many bytes as stated, never
blocking), and writing results whole or not at all.

Every file the package reads on a user's behalf (a scenario YAML, an agent config, a model
folder's members) goes through :func:`read_regular` (or :func:`open_regular`, for a reader of
part of a file such as a zip's directory): it opens the path non-blocking (so a FIFO cannot
hang the open), checks on the *opened descriptor* that it is a regular file (so
FIFOs, sockets and devices such as ``/dev/zero`` are refused, and a swap between a check and
the open changes nothing), and refuses a file larger than the caller's limit before reading
a byte of it. :func:`inside` resolves a member of a folder and refuses one that leaves it
(through ``..`` or a symlink). :func:`excerpt` is the one way a refusal quotes what it read:
a short, bounded text, however large or deeply nested the value is.

Every refusal is an :class:`UnsafeFileError` (a ``ValueError``) with a one-line message
that names the file; callers that own a format (scenarios, model folders) re-raise it as
their own error type. :func:`sha256_regular` hashes a file under the same checks, a chunk at
a time.

Every result the package writes (results JSONs, tables, plots, manifests) goes through
:func:`atomic_output` (or :func:`write_atomic`): the data goes to a temporary file in the
destination's folder, is flushed to disk, and is renamed onto the destination only when it
is complete. A failed write (a full disk, Ctrl-C, a crash) leaves the previous file as it
was and no half-written one; it raises :class:`OutputWriteError` (one line, naming the file).
"""

from __future__ import annotations

import hashlib
import os
import reprlib
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO

__all__ = [
    "MAX_NAME_BYTES", "MAX_PATH_CHARS", "OutputWriteError", "UnsafeFileError", "atomic_output", "check_path_text",
    "excerpt", "inside", "open_regular", "read_regular", "sha256_regular", "write_atomic",
]

MAX_PATH_CHARS = 1024
"""The longest path text accepted from a user (Linux's PATH_MAX is 4096, a file name 255 bytes)."""
MAX_NAME_BYTES = 255
"""The longest file name (one component of a path) accepted, bytes: NAME_MAX of Linux's file systems."""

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


def check_path_text(text: str, what: str = "") -> None:
    """Refuse a path text that no file system would take (too long in all or in one name, or with a NUL),
    naming ``what`` (nothing when empty); the path itself is quoted as a short excerpt only."""
    head = f"{what}: " if what else ""
    if len(text) > MAX_PATH_CHARS:
        raise UnsafeFileError(f"{head}a path of {len(text)} characters (at most {MAX_PATH_CHARS}): {excerpt(text, 40)}")
    if "\0" in text:
        raise UnsafeFileError(f"{head}a path with a NUL character: {excerpt(repr(text), 40)}")
    longest = max(text.split(os.sep), key=lambda part: len(os.fsencode(part)))
    if len(os.fsencode(longest)) > MAX_NAME_BYTES:
        raise UnsafeFileError(f"{head}a file name of {len(os.fsencode(longest))} bytes (at most {MAX_NAME_BYTES}): "
                              f"{excerpt(longest, 40)}")


def inside(folder: str | os.PathLike[str], member: str | os.PathLike[str]) -> Path:
    """``folder / member`` resolved (symlinks followed), refused unless it stays inside ``folder`` resolved."""
    try:
        root = Path(folder).resolve()
        target = (root / member).resolve()
    except (OSError, RuntimeError) as err:  # a link loop (RuntimeError before Python 3.13)
        raise UnsafeFileError(f"{Path(folder) / member}: cannot be resolved ({excerpt(str(err), 80)})") from None
    if target != root and root not in target.parents:
        raise UnsafeFileError(f"{Path(folder) / member}: leaves its folder {Path(folder)} (a link or '..' "
                              f"to {excerpt(str(target), 60)}); a folder's files must be inside it")
    return target


@contextmanager
def open_regular(path: str | os.PathLike[str], max_bytes: int | None = None, what: str = "file") -> Iterator[BinaryIO]:
    """The regular file at ``path`` open for binary reading (seekable), refused (UnsafeFileError) before a
    byte is read if it is not one or is larger than ``max_bytes`` (None: any size).

    Opened with ``O_NONBLOCK`` so that a FIFO returns at once, then checked with ``fstat``
    on the descriptor: what is read is what was checked. The one opening of every reader
    here, and of a reader of part of a file (a zip's directory and members, agents.safefiles).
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
        if max_bytes is not None and info.st_size > max_bytes:
            raise UnsafeFileError(f"{where}: {info.st_size:,} bytes, more than the {max_bytes:,} allowed")
        file = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    with file:
        yield file


def read_regular(path: str | os.PathLike[str], max_bytes: int, what: str = "file") -> bytes:
    """The bytes of the regular file at ``path``, refused (UnsafeFileError) before reading if it is not one
    or is larger than ``max_bytes`` (:func:`open_regular`). A file that grows while it is read is cut at
    ``max_bytes + 1`` bytes and refused as too large.
    """
    where = f"{what} '{excerpt(str(path), 200)}'"
    with open_regular(path, max_bytes, what) as file:
        try:
            data = file.read(max_bytes + 1)
        except OSError as err:
            raise UnsafeFileError(f"{where}: cannot read it ({err.strerror})") from None
    if len(data) > max_bytes:
        raise UnsafeFileError(f"{where}: grew past the {max_bytes:,} bytes allowed while it was read")
    return data


def sha256_regular(path: str | os.PathLike[str], what: str = "file") -> str:
    """The SHA-256 (hex) of the regular file at ``path``, read a chunk at a time under the checks of
    :func:`open_regular` (non-blocking open, ``S_ISREG`` on the descriptor); UnsafeFileError otherwise."""
    where = f"{what} '{excerpt(str(path), 200)}'"
    digest = hashlib.sha256()
    with open_regular(path, None, what) as file:
        try:
            while chunk := file.read(1 << 20):
                digest.update(chunk)
        except OSError as err:
            raise UnsafeFileError(f"{where}: cannot read it ({err.strerror})") from None
    return digest.hexdigest()


class OutputWriteError(OSError):
    """A result that could not be written (a full disk, a folder that went away): the destination is unchanged."""


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()
"""The mode a new output file gets (what ``open(path, "w")`` would give it under this process's umask)."""


@contextmanager
def atomic_output(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path in ``path``'s folder to write into; renamed onto ``path`` when the block ends.

    The temporary file (``.NAME.XXXXXXXX.tmp``, created empty) is flushed to disk and then
    renamed with ``os.replace`` (atomic on POSIX file systems), so ``path`` holds either its
    previous content or the whole new one. If the block raises (Ctrl-C included) or a write
    fails, the temporary file is deleted and ``path`` is left as it was; an ``OSError`` is
    raised as :class:`OutputWriteError`. A symlink at ``path`` keeps pointing where it did:
    its target is replaced. The new file gets the mode of the one it replaces, or the
    umask's default. Writers that pick a format by the file name (matplotlib's ``savefig``)
    must be told the format.
    """
    target = Path(os.path.realpath(path))
    tmp: Path | None = None
    try:
        _replaceable(target, path)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
        tmp = Path(name)
        os.close(fd)
        yield tmp
        mode = _replaceable(target, path)
        os.chmod(tmp, _FILE_MODE if mode is None else mode)
        fd = os.open(tmp, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, target)
        tmp = None
    except OSError as err:
        if isinstance(err, OutputWriteError):
            raise
        reason = err.strerror or " ".join(str(err).split())
        raise OutputWriteError(f"cannot write {excerpt(str(path), 200)} ({reason}); it was left as it was") from None
    finally:
        if tmp is not None:
            try:
                tmp.unlink()
            except OSError:
                pass


def _replaceable(target: Path, shown: str | os.PathLike[str]) -> int | None:
    """The mode of the regular file at ``target`` (None if there is none); OutputWriteError for anything else
    (a folder, a device such as ``/dev/full``, a FIFO): an output never replaces what is not a file."""
    try:
        info = os.lstat(target)
    except FileNotFoundError:
        return None
    if not stat.S_ISREG(info.st_mode):
        raise OutputWriteError(f"cannot write {excerpt(str(shown), 200)}: not a regular file ({_kind(info.st_mode)}); "
                               "give the path of a new file or of a file to replace")
    return stat.S_IMODE(info.st_mode)


def write_atomic(path: str | os.PathLike[str], data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` whole or not at all (:func:`atomic_output`); returns ``path``."""
    with atomic_output(path) as tmp:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    return Path(path)


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"

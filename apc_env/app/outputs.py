"""Output paths checked before any work: a result that cannot be written is found first, not last.

:func:`check_output_file` and :func:`check_output_dir` raise ``ValueError`` (one line) for a
path no file system takes (too long, a NUL), a folder where a file is needed, a file where a
folder is needed (the path itself or one of its parents), an existing output that is not a
regular file (``/dev/full``, a FIFO: results are written to a temporary file and renamed
onto the output, :func:`apc_env.safeio.atomic_output`, which never replaces a device), or a
place that cannot be written. They create the output's folder and write and delete a probe
file in it: that is the only check that answers for every file system and user (root
ignores permission bits, read-only mounts ignore nobody).
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

from ..safeio import check_path_text

__all__ = ["check_output_dir", "check_output_file"]


def _writable_dir(folder: Path, shown: Path) -> None:
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"{shown}: {existing} is a file, so no folder can be made there")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise ValueError(f"{shown}: cannot write in {folder} ({err.strerror or err})") from None


def check_output_file(path: str | Path) -> Path:
    """``path`` as a writable output file (its folder is created); ValueError otherwise."""
    check_path_text(str(path))
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder: give the name of a file to write, e.g. {path / 'results.json'}")
    real = Path(os.path.realpath(path))  # a symlink's target is what gets replaced
    if real.exists() and not stat.S_ISREG(real.stat().st_mode):
        raise ValueError(f"{path}: not a regular file (a device, a FIFO or a socket): give the name of a new file "
                         "or of a file to replace")
    _writable_dir(real.parent, path)
    if real.exists() and not os.access(real, os.W_OK):
        raise ValueError(f"{path}: exists and cannot be written")
    return path


def check_output_dir(path: str | Path) -> Path:
    """``path`` as a writable output folder (created); ValueError otherwise."""
    check_path_text(str(path))
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path} is a file: give a folder to write the outputs into")
    _writable_dir(path, path)
    return path

"""numba's on-disk cache, kept honest across files.

numba checks a cached kernel only against its own file: when a compiled function it calls
lives in another file and changes, the stale machine code is loaded (and may crash). So a
module whose kernels call across files stamps the hash of every source they depend on and
drops its cache when the stamp differs.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numba


_CORE = Path(__file__).parent


def core_sources() -> list[Path]:
    """Every source file of the physics core (``apc_env/core`` and its ``wake`` models): what a core
    kernel may call, so what its cache is stamped with."""
    return sorted(_CORE.glob("*.py")) + sorted((_CORE / "wake").glob("*.py"))


def invalidate_stale_cache(module_file: str | Path, sources: list[Path], stamp_name: str) -> None:
    """Delete ``module_file``'s cached kernels if any file of ``sources`` changed since they were cached."""
    module = Path(module_file)
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sorted(sources))).hexdigest()
    cache = Path(numba.config.CACHE_DIR) if numba.config.CACHE_DIR else module.parent / "__pycache__"
    stamp = cache / f"{stamp_name}.sources"
    try:
        if stamp.exists() and stamp.read_text() == digest:
            return
        cache.mkdir(parents=True, exist_ok=True)
        for old in cache.glob(f"{module.stem}.*.nb[ic]"):
            old.unlink(missing_ok=True)
        stamp.write_text(digest)
    except OSError:  # a read-only install: its files cannot have changed since they were cached
        pass

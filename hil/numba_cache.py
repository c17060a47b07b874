"""One numba disk cache per version of the sources, so a cached ISR is never stale.

numba's `cache=True` keys a function's cache on its own source file only: edit a helper in
another file (a sharing function the current ISR calls, a frame packer a node calls) and
the caller keeps running the old compiled code from the cache. For a firmware emulator
that is a silent wrong answer. hil therefore points numba at a cache directory named by
a digest of every source file of `firmware/`, `plant/` and `hil/`, and of the DBC
(path, size and modification time; compiled code freezes the frame table read from the
DBC): any edit gives a fresh directory, an unchanged tree reuses its warm
cache. The few newest directories are kept, older ones removed.

Importing `hil` applies it (before numba compiles anything of the project) without
importing numba (0.45 s: a command that compiles nothing does not pay for it); it is left
alone when the user sets NUMBA_CACHE_DIR.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import sys
from pathlib import Path

_PACKAGES = ("firmware", "plant", "hil")
KEEP = 4  # cache directories kept


def _root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hil" / "numba"


def source_digest() -> str:
    """A digest of the project's source files (names, sizes, modification times)."""
    top = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for package in _PACKAGES:
        for path in sorted([*(top / package).rglob("*.py"), *(top / package).rglob("*.dbc")]):
            st = path.stat()
            h.update(f"{path.relative_to(top)}:{st.st_size}:{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:16]


def configure() -> str | None:
    """Point numba at this source version's cache directory; returns it (None if the
    user chose one, or if no cache directory can be made)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    root = _root()
    path = root / source_digest()
    try:
        path.mkdir(parents=True, exist_ok=True)
        os.utime(path)
        others = sorted((p for p in root.iterdir() if p.is_dir() and p != path),
                        key=lambda p: p.stat().st_mtime, reverse=True)
        for old in others[KEEP - 1:]:
            shutil.rmtree(old, ignore_errors=True)
    except OSError:
        return None
    os.environ["NUMBA_CACHE_DIR"] = str(path)  # numba reads it when imported; node processes inherit it
    numba = sys.modules.get("numba")
    if numba is not None:  # imported before hil: its config has been read already
        numba.config.CACHE_DIR = str(path)
    return str(path)

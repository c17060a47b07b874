"""Generated numba modules: compiled loops that call a firmware's or a plant's kernels by name.

numba cannot cache a function that takes jitted functions as arguments (a cache miss in
every process: seconds of compiling), so a compiled loop that must call one firmware's
`tick` or one motor's kernels is generated as a small module that imports them by name,
and numba caches it like any source file. Used by the batch runner (hil.nodes.batch) and
by the bus nodes' compiled steps (hil.nodes.node_steps).

A module lives in a cache directory (`$HIL_CACHE_DIR`, else `$XDG_CACHE_HOME/hil`, else
`~/.cache/hil`); its file name carries a hash of its own text and of every source it
depends on (the packages of the modules it imports), so an edit anywhere below it gives
a fresh module and a fresh compile rather than stale cached code.
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import re
import sys
from pathlib import Path
from types import ModuleType


class NotGeneratable(Exception):
    """A function a generated module cannot import by name (one line, for the caller)."""


def cache_dir() -> Path:
    """Where the generated modules (and numba's cache of them) live."""
    if os.environ.get("HIL_CACHE_DIR"):
        return Path(os.environ["HIL_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hil"


def function_name(fn) -> tuple[str, str]:
    """(module, name) under which a module-level numba function can be imported."""
    py = getattr(fn, "py_func", None)
    if py is None:
        raise NotGeneratable(f"{fn!r} is not a numba function")
    module, name = py.__module__, py.__name__
    if py.__qualname__ != name or getattr(sys.modules.get(module), name, None) is not fn:
        raise NotGeneratable(f"{module}.{py.__qualname__} is not importable by name")
    return module, name


def source_digest(text: str, modules, files=()) -> str:
    """Hash of `text`, of every .py file of the packages of `modules`, and of `files`."""
    h = hashlib.sha256(text.encode())
    sources = {Path(__file__), *map(Path, files)}
    for name in modules:
        mod = sys.modules.get(name) or importlib.import_module(name)
        top = sys.modules[name.partition(".")[0]]
        if getattr(top, "__path__", None) is not None:
            sources.update(Path(top.__file__).parent.rglob("*.py"))
        else:
            sources.add(Path(mod.__file__))
    for f in sorted(sources):
        h.update(str(f).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


_LOADED: dict[tuple[str, str], ModuleType] = {}


def generated_module(kind: str, stem: str, source: str, depends, files=()) -> ModuleType:
    """Import the module whose text is `source` (formatted with `digest`), generating it.

    `kind` names the subdirectory and the family ("batch", "node"), `stem` the variant
    (e.g. firmware and motor), `depends` the modules whose packages' sources it depends
    on. `source` may hold "{digest}", replaced by the hash that names the file."""
    digest = source_digest(source, depends, files)
    key = (kind, f"{stem}_{digest}")
    if key in _LOADED:
        return _LOADED[key]
    text = source.replace("{digest}", digest)
    directory = cache_dir() / kind
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"hil_{kind}_{stem}_{digest}.py"
    if not path.exists() or path.read_text() != text:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)  # atomic: concurrent runs write the same text
    _prune(directory, f"hil_{kind}_{stem}_", keep=path)
    module_name = f"_hil_{kind}_{stem}_{digest}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    _LOADED[key] = module
    return module


def _prune(directory: Path, prefix: str, keep: Path, versions: int = 4) -> None:
    """Remove the generated modules of older sources beyond the newest `versions`."""
    ours = re.compile(re.escape(prefix) + r"[0-9a-f]{16}\.py")  # not a longer stem's files
    old = sorted((p for p in directory.glob(f"{prefix}*.py") if p != keep and ours.fullmatch(p.name)),
                 key=lambda p: p.stat().st_mtime, reverse=True)
    for p in old[versions - 1:]:
        try:
            p.unlink()
        except OSError:
            pass  # another process pruned it first

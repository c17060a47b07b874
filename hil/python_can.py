"""python-can, imported without asammdf until an .mf4 trace needs it.

`import can` imports python-can's MF4 reader and writer, and they import asammdf when it
is installed (the `hil[mf4]` extra), which imports pandas and pyarrow: 0.8 s of the 0.9 s
that `import can` took in every process that imports it (`python -X importtime -m hil
--version` on the 2-core machine), the host and both node processes of every run
included, none of which touches an .mf4 file unless asked to. This is ours because
python-can has no switch for it:

- `hide_asammdf_from_can()` (hil/__init__.py) has the process's first `import can`,
  whoever makes it, run python-can's modules with asammdf hidden (an import finder that
  wraps python-can's loader): its mf4 module then takes asammdf as not installed. At the
  first import, not at hil's: `import hil` stays light (a `hil run` starts the nodes'
  launcher before it loads anything heavy, hil.node_launcher);
- `mf4_support()` (before an .mf4 is read or written) imports asammdf and runs
  python-can's mf4 module again, in place: its reader and writer find asammdf from then
  on, the classes python-can's Logger and LogReader already hold included (their methods
  read the module's globals).
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys


class _HidingLoader(importlib.abc.Loader):
    """python-can's own loader, running its package with asammdf hidden."""

    def __init__(self, loader):
        self._loader = loader

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        hide = "asammdf" not in sys.modules
        if hide:
            sys.modules["asammdf"] = None  # `import asammdf` raises ImportError meanwhile
        try:
            self._loader.exec_module(module)
        finally:
            if hide and "asammdf" in sys.modules and sys.modules["asammdf"] is None:
                del sys.modules["asammdf"]

    def __getattr__(self, name):  # resource readers and the like: python-can's loader's
        return getattr(self._loader, name)


class _CanFinder(importlib.abc.MetaPathFinder):
    """Finds `can` as the other finders do, once, with _HidingLoader around its loader."""

    def find_spec(self, name, path=None, target=None):
        if name != "can":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None:
            spec.loader = _HidingLoader(spec.loader)
        return spec


def hide_asammdf_from_can() -> None:
    """The process's first `import can` runs with asammdf hidden (a no-op once python-can
    is imported)."""
    if "can" not in sys.modules and not any(isinstance(f, _CanFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _CanFinder())


def mf4_support() -> None:
    """python-can's .mf4 reader and writer made to work; ImportError if asammdf is not
    installed."""
    import asammdf  # noqa: F401

    import can.io.mf4 as mf4

    if mf4.asammdf is None:
        importlib.reload(mf4)

"""python-can, imported without asammdf until an .mf4 trace needs it.

`import can` imports python-can's MF4 reader and writer, and they import asammdf when it
is installed (the `hil[mf4]` extra), which imports pandas and pyarrow: 0.8 s of the 0.9 s
that `import can` took in every process that imports it (`python -X importtime -m hil
--version` on the 2-core machine), the host and both node processes of every run
included, none of which touches an .mf4 file unless asked to. This is ours because
python-can has no switch for it:

- `import_can()` (hil/__init__.py, before anything of hil imports can) hides asammdf
  while python-can is imported: its mf4 module then takes asammdf as not installed;
- `mf4_support()` (before an .mf4 is read or written) imports asammdf and runs
  python-can's mf4 module again, in place: its reader and writer find asammdf from then
  on, the classes python-can's Logger and LogReader already hold included (their methods
  read the module's globals).
"""
from __future__ import annotations

import importlib
import sys


def import_can() -> None:
    """Import python-can with asammdf hidden (a no-op if it is imported already)."""
    if "can" in sys.modules:
        return
    hide = "asammdf" not in sys.modules
    if hide:
        sys.modules["asammdf"] = None  # `import asammdf` raises ImportError meanwhile
    try:
        import can  # noqa: F401  (imported for sys.modules, asammdf hidden)
    finally:
        if hide and "asammdf" in sys.modules and sys.modules["asammdf"] is None:
            del sys.modules["asammdf"]


def mf4_support() -> None:
    """python-can's .mf4 reader and writer made to work; ImportError if asammdf is not
    installed."""
    import asammdf  # noqa: F401

    import can.io.mf4 as mf4

    if mf4.asammdf is None:
        importlib.reload(mf4)

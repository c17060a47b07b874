"""hil: the harness of the emulated drive (wire format, buses, nodes, runs, tools).

Importing it first points numba's disk cache at a directory of the current sources
(hil.numba_cache), so that compiled ISRs, plant kernels and frame packers are never
stale after an edit.

The Python API (hil.api) is re-exported here: `hil.run(...)`, `hil.Run`,
`hil.load_scenario(...)`, `hil.scenarios()`. The name `hil.run` is the API's function;
the module of the bus runner, hil/run.py, is imported by name (`from hil.run import
run_on_bus`, or `sys.modules["hil.run"]`), never reached as the attribute `hil.run`.
"""
import sys as _sys
import types as _types

from hil import numba_cache as _numba_cache

_numba_cache.configure()

from hil.python_can import hide_asammdf_from_can as _hide_asammdf_from_can  # noqa: E402

_hide_asammdf_from_can()  # python-can without asammdf (pandas, pyarrow) until an .mf4 needs it

_API = ("Run", "load_scenario", "run", "scenarios")


def __getattr__(name):
    """The API's names, imported with hil.api (numpy, python-can) when first used: `import
    hil` itself is light, and a `hil run` starts its nodes' launcher before anything heavy."""
    if name in _API:
        from hil import api

        return getattr(api, name)
    raise AttributeError(f"module 'hil' has no attribute {name!r}")


class _Package(_types.ModuleType):
    """hil's module type: importing the submodule hil.run (the bus runner) does not
    replace the attribute `hil.run` (the API's function) with that module."""

    def __setattr__(self, name, value):
        if name == "run" and isinstance(value, _types.ModuleType):
            return  # the module stays in sys.modules["hil.run"]
        super().__setattr__(name, value)


_sys.modules[__name__].__class__ = _Package

__all__ = list(_API)

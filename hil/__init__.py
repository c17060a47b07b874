"""hil: the harness of the emulated drive (wire format, buses, nodes, runs, tools).

Importing it first points numba's disk cache at a directory of the current sources
(hil.numba_cache), so that compiled ISRs, plant kernels and frame packers are never
stale after an edit.
"""
from hil import numba_cache as _numba_cache

_numba_cache.configure()

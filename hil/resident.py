"""Zeroed numpy arrays whose pages are resident, on huge pages where large, before a
compiled loop writes them.

numpy's zeros of more than a few hundred kilobytes are fresh anonymous mappings from the C
allocator, and Linux maps their pages lazily: each 4 KiB page costs a page fault the first
time it is written. A recording loop writing a few hundred bytes a tick then takes a
fault every 10-20 ticks, inside its timed (or real-time) window: on this project's virtual
machine about 0.9 us a fault, 15 % of the batch SRM loop (docs/performance.md). This is
the real-time practice of faulting memory in before the loop starts: one
`madvise(MADV_POPULATE_WRITE)` call (Linux 5.14 and later) maps every page of the array
in the kernel, without a trap per page (0.4-0.7 us a page here, against 0.8-1.3 us for
faulting them in by writes). An array the allocator made from memory it already had (its
last page resident: `mincore`) is left alone: populating resident pages costs 0.17 us a
page for nothing.

Even mapped, a 4 KiB page is a TLB entry, and a loop streaming through fresh pages misses
the TLB every 10-20 ticks; in a virtual machine each miss walks two levels of page tables.
That was most of what recording the signals cost here (15-24 % of the batch loop, 2 % on
huge pages). So an array of HUGE_MIN_BYTES or more gets an anonymous mapping of its own
and in it a 2 MiB-aligned region, rounded up to whole 2 MiB pages, advised MADV_HUGEPAGE
(transparent huge pages, where the kernel has them for `madvise`) before it is
populated: one TLB entry per 2 MiB. The rounding costs up to 2 MiB of resident memory per
array (a 1 MiB array takes 2 MiB).

Where the calls are not available (another kernel or OS, THP off) the pages stay small or
lazy: the same results, the old cost.
"""
from __future__ import annotations

import ctypes
import mmap
import sys

import numpy as np

MADV_HUGEPAGE = 14         # linux/mman.h
MADV_POPULATE_WRITE = 23   # linux/mman.h (Linux 5.14)
HUGE_PAGE = 2 << 20        # [bytes] x86-64's PMD page
HUGE_MIN_BYTES = 1 << 20   # arrays this large or larger go on huge pages
_MIN_BYTES = 1 << 16       # smaller arrays come from the allocator's resident heap

_madvise = _mincore = None
if sys.platform.startswith("linux"):
    try:
        _libc = ctypes.CDLL(None, use_errno=True)
        _madvise = _libc.madvise
        _madvise.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
        _madvise.restype = ctypes.c_int
        _mincore = _libc.mincore
        _mincore.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_char_p)
        _mincore.restype = ctypes.c_int
    except (OSError, AttributeError):
        _madvise = _mincore = None


def _page_resident(address: int) -> bool:
    """True if the page holding `address` is mapped in memory now."""
    page = mmap.PAGESIZE
    vec = ctypes.create_string_buffer(1)
    if _mincore(address // page * page, page, vec) != 0:
        return False   # cannot tell: populate (harmless)
    return bool(vec.raw[0] & 1)


def populate(a: np.ndarray, huge: bool = False) -> bool:
    """Make the pages under `a` resident now (its contents unchanged), advised onto huge
    pages first if `huge` (`a` then spans whole aligned huge pages); False if the system
    could not (they then fault in as they are written)."""
    if _madvise is None or a.nbytes < _MIN_BYTES:
        return False
    if _page_resident(a.ctypes.data + a.nbytes - 1):
        return True   # memory the allocator had: resident already (see the docstring)
    if huge:
        _madvise(a.ctypes.data, a.nbytes, MADV_HUGEPAGE)   # refused: small pages, same data
    page = mmap.PAGESIZE
    start = a.ctypes.data // page * page   # whole pages: the array's first and last are shared
    end = a.ctypes.data + a.nbytes
    return _madvise(start, end - start, MADV_POPULATE_WRITE) == 0


def _on_huge_pages(nbytes: int) -> np.ndarray:
    """`nbytes` zeroed bytes starting a 2 MiB-aligned region of whole huge pages (advised
    MADV_HUGEPAGE, then populated), in an anonymous mapping of their own, unmapped when
    the returned view and its bases are gone. Not the C allocator's: in a process that has
    run before, it serves large arrays from heap memory whose small pages are already
    there, and a huge page cannot take the place of small ones already mapped."""
    size = -(-nbytes // HUGE_PAGE) * HUGE_PAGE
    mapping = mmap.mmap(-1, size + HUGE_PAGE, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    raw = np.frombuffer(mapping, dtype=np.uint8)   # room to align; zero, lazily mapped
    region = raw[(-raw.ctypes.data) % HUGE_PAGE:][:size]
    populate(region, huge=True)
    return region[:nbytes]


def zeros(shape, dtype=np.float64) -> np.ndarray:
    """`np.zeros(shape, dtype)` (C order) with its pages resident, on huge pages from
    HUGE_MIN_BYTES on (see the module docstring)."""
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if _madvise is None or nbytes < HUGE_MIN_BYTES:
        a = np.zeros(shape, dtype=dtype)
        populate(a)
        return a
    return _on_huge_pages(nbytes).view(dtype).reshape(shape)

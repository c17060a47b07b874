"""hil.resident: recording arrays whose pages are mapped before a compiled loop writes them."""
import sys

import numpy as np
import pytest

from hil import resident
from hil.nodes.batch import run_batch
from hil.scenario import load_scenario

linux = pytest.mark.skipif(not sys.platform.startswith("linux") or resident._madvise is None,
                           reason="madvise/mincore are Linux calls")


def _last_page_resident(a):
    return resident._page_resident(a.ctypes.data + a.nbytes - 1)


@linux
def test_a_fresh_large_array_is_made_resident_and_stays_zero():
    # 64 MiB: above glibc's largest dynamic mmap threshold (32 MiB), so a fresh mapping
    # whose pages are not there until written
    lazy = np.zeros(8 << 20)
    assert not _last_page_resident(lazy)
    a = resident.zeros(8 << 20)
    assert _last_page_resident(a)
    assert a.dtype == np.float64 and a.shape == (8 << 20,) and not a.any()


def _huge_kb_of_mapping(address):
    """AnonHugePages [kB] of the mapping of this process that holds `address`."""
    inside = False
    for line in open("/proc/self/smaps"):
        head = line.split()[0]
        if "-" in head and not head.endswith(":"):
            lo, hi = (int(x, 16) for x in head.split("-"))
            inside = lo <= address < hi
        elif inside and line.startswith("AnonHugePages:"):
            return int(line.split()[1])
    return 0


def _thp_for_madvise():
    try:
        mode = open("/sys/kernel/mm/transparent_hugepage/enabled").read()
    except OSError:
        return False
    return "[never]" not in mode


@linux
def test_a_large_array_lies_on_huge_pages_aligned_and_zero():
    a = resident.zeros((5000, 60), dtype=np.float64)     # 2.4 MB: two 2 MiB pages
    assert a.shape == (5000, 60) and a.dtype == np.float64 and a.flags.c_contiguous
    assert a.ctypes.data % resident.HUGE_PAGE == 0 and not a.any()
    assert _last_page_resident(a)
    if _thp_for_madvise():
        assert _huge_kb_of_mapping(a.ctypes.data) >= 2048
    a[:] = 3.0                                          # an ordinary writeable array
    assert a.sum() == 3.0 * a.size


@linux
def test_small_and_already_resident_arrays_are_left_alone():
    small = np.zeros(100)
    assert resident.populate(small) is False         # below the threshold: not touched
    a = np.zeros(8 << 20)
    a[:] = 1.0                                        # written: resident
    assert resident.populate(a) is True
    assert (a == 1.0).all()                           # contents unchanged


def test_zeros_takes_shape_and_dtype_like_numpy():
    a = resident.zeros((3000, 16), dtype=np.uint8)
    assert a.shape == (3000, 16) and a.dtype == np.uint8 and not a.any()


@linux
def test_the_batch_loop_records_into_resident_memory(monkeypatch):
    # every recording array of a batch run goes through hil.resident, and the run's
    # results are those of lazily mapped arrays
    made = []
    real = resident.zeros

    def spy(shape, dtype=np.float64):
        a = real(shape, dtype)
        made.append(a)
        return a

    scenario = load_scenario("srm-loria", ["scenario.duration=0.2"])
    monkeypatch.setattr(resident, "zeros", lambda shape, dtype=np.float64: np.zeros(shape, dtype))
    lazy = run_batch(scenario)
    monkeypatch.setattr(resident, "zeros", spy)
    result = run_batch(scenario)
    assert len(made) == 6   # signal rows, probe rows, the frame log's four arrays
    assert all(_last_page_resident(a) for a in made if a.nbytes >= resident._MIN_BYTES)
    assert len(lazy.signals) > 20
    for name in lazy.signals:
        assert np.array_equal(lazy.signals[name], result.signals[name])
    assert lazy.frames.n == result.frames.n
    assert np.array_equal(lazy.frames.data[:lazy.frames.n], result.frames.data[:result.frames.n])

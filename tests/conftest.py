"""Test setup: import hil first, so numba's cache matches the sources under test."""
import hil  # noqa: F401  (configures numba's cache directory, see hil.numba_cache)

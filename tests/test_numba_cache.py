"""hil.numba_cache: a cache directory per source version, the user's choice respected."""
import os
import subprocess
import sys

from hil import numba_cache


def _configure_in_child(env):
    code = "import hil, os; print(os.environ['NUMBA_CACHE_DIR'])"
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=60).stdout.strip()


def test_cache_dir_is_named_by_the_source_digest_and_old_ones_are_pruned(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    root = tmp_path / "hil" / "numba"
    for i in range(6):  # caches of older source versions
        (root / f"old{i}").mkdir(parents=True)
        os.utime(root / f"old{i}", (1000 + i, 1000 + i))
    chosen = _configure_in_child(env)
    assert chosen == str(root / numba_cache.source_digest())
    assert len([p for p in root.iterdir()]) == numba_cache.KEEP
    assert (root / "old5").exists() and not (root / "old0").exists()  # the newest are kept


def test_a_user_choice_of_cache_dir_is_left_alone(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "mine"))
    assert _configure_in_child(env) == str(tmp_path / "mine")


def test_digest_follows_file_changes(tmp_path, monkeypatch):
    pkg = tmp_path / "firmware"
    pkg.mkdir()
    (pkg / "a.py").write_text("x = 1\n")
    monkeypatch.setattr(numba_cache, "__file__", str(tmp_path / "hil" / "numba_cache.py"))
    before = numba_cache.source_digest()
    (pkg / "a.py").write_text("x = 22\n")
    assert numba_cache.source_digest() != before

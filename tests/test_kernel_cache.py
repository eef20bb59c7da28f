"""The bnb kernels' numba cache is dropped when any source of the package changed (numba
itself only notices a change of the caller's own file)."""

from __future__ import annotations

from pathlib import Path

from cdpr_damping.solvers import _bnb
from cdpr_damping.solvers._bnb import STAMP, drop_stale_cache, sources_digest


def _cached(cache: Path) -> None:
    for name in ("search.search-43.py311.nbi", "search.search-43.py311.1.nbc"):
        (cache / name).write_bytes(b"compiled")


def test_a_changed_callee_drops_the_cache_and_nothing_else(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    (tmp_path / "search.py").write_text("from .heuristics import tail\n")
    (tmp_path / "heuristics.py").write_text("def tail(): return 8\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    _cached(cache)
    (cache / "search.cpython-311.pyc").write_bytes(b"bytecode")
    assert drop_stale_cache(tmp_path)  # no digest yet: compiled from unknown sources
    assert sorted(p.name for p in cache.iterdir()) == [STAMP, "search.cpython-311.pyc"]
    _cached(cache)
    assert not drop_stale_cache(tmp_path)  # unchanged sources: the cache stays
    assert len(list(cache.glob("*.nb[ic]"))) == 2
    (tmp_path / "heuristics.py").write_text("def tail(): return 3\n")  # the callee only
    assert drop_stale_cache(tmp_path)
    assert not list(cache.glob("*.nb[ic]"))
    assert (cache / STAMP).read_text() == sources_digest(tmp_path)
    _cached(cache)  # with NUMBA_CACHE_DIR numba caches elsewhere: nothing is touched here
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "elsewhere"))
    (tmp_path / "heuristics.py").write_text("def tail(): return 4\n")
    assert not drop_stale_cache(tmp_path)
    assert len(list(cache.glob("*.nb[ic]"))) == 2


def test_the_package_stamp_is_its_sources_digest():
    """Importing the package checked (and wrote) the digest of its own sources."""
    package = Path(_bnb.__file__).resolve().parent
    stamp = package / "__pycache__" / STAMP
    if stamp.exists():  # (absent where the package directory is read-only)
        assert stamp.read_text() == sources_digest(package)

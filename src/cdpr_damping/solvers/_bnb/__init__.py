"""Compiled kernels of the ``bnb`` backend (numba ``@njit(cache=True)``), by concern.

* :mod:`.options`: :class:`BnBOptions` (every option, its default and its type: the one
  definition read by the solver, its error messages and the kernels), the statistics record
  :data:`STATS_DTYPE` and the search limits :class:`Limits`.
* :mod:`.budget`: the clock and the deterministic work counter (when to stop).
* :mod:`.linalg`: small dense loops (no BLAS on the search path).
* :mod:`.dual`: the node bound (the Lagrange dual of the relaxation, maximised by Newton).
* :mod:`.heuristics`: incumbents (local search, pattern, re-timing and tail moves).
* :mod:`.tree`: reduced-cost fixing, branching and children of binary variables.
* :mod:`.semi`: the same, and the coordinate moves, of semi-continuous variables.
* :mod:`.search`: the one depth-first node loop of both (final bound included).

Everything here also runs as plain Python with ``NUMBA_DISABLE_JIT=1`` (slowly). See
:mod:`cdpr_damping.solvers.bnb` for the algorithm.

numba's on-disk cache (``cache=True``) is invalidated by a change of the function's own
source file only, not by a change in a callee defined in another module: the caller keeps
the old callee compiled in (an edited kernel, or a ``git pull`` into an editable install
that changes some of these files). :func:`drop_stale_cache` therefore runs when this package
is imported: it deletes the package's cached kernels when any of its sources differ from
those they were compiled from (a digest kept beside them).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

#: File beside the cached kernels with the digest of the sources they were compiled from.
STAMP = "kernels-sources.sha256"


def sources_digest(package: Path) -> str:
    """SHA-256 of the names and contents of the ``*.py`` files of ``package``."""
    digest = hashlib.sha256()
    for path in sorted(package.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def drop_stale_cache(package: Path | None = None) -> bool:
    """Delete the numba cache files (``__pycache__/*.nbi``, ``*.nbc``) of ``package``
    (default: this one) when its sources changed since the digest :data:`STAMP` was
    written, and write the new digest. Nothing happens with ``NUMBA_CACHE_DIR`` set (numba
    caches elsewhere then) or where the directory is not writable.

    Returns
    -------
    bool
        Whether cache files were found stale (and deleted).
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return False
    package = Path(__file__).resolve().parent if package is None else Path(package)
    cache = package / "__pycache__"
    try:
        new = sources_digest(package)
        old = (cache / STAMP).read_text() if (cache / STAMP).exists() else None
        if old == new:
            return False
        stale = list(cache.glob("*.nb[ic]")) if cache.is_dir() else []
        for path in stale:
            path.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        (cache / STAMP).write_text(new)
    except OSError:  # a read-only install: numba does not cache there either
        return False
    return bool(stale)


drop_stale_cache()

"""Compilation helper: numba ``njit`` with an on-disk cache that cannot go stale.

numba keys a cached function on its own source file only; a compiled plant step that calls
physics functions from other modules would keep running old code after those change. We
fingerprint every source file of the package and drop the package's numba cache when the
fingerprint moves, so an edited physics formula is always the one that runs.
"""

from __future__ import annotations

import hashlib
import os
import types
from pathlib import Path

import numba

_PACKAGE = Path(__file__).resolve().parent


#: subpackages without compiled code: editing them need not drop the compiled plant
_NOT_COMPILED = ("baselines", "training", "eval")


def _fingerprint() -> str:
    digest = hashlib.sha256(numba.__version__.encode())
    for path in sorted(_PACKAGE.rglob("*.py")):
        if path.relative_to(_PACKAGE).parts[0] in _NOT_COMPILED:
            continue
        digest.update(path.relative_to(_PACKAGE).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _guard_cache() -> None:
    marker = _PACKAGE / "__pycache__" / "numba_fingerprint.txt"
    current = _fingerprint()
    try:
        if marker.read_text() == current:
            return
    except OSError:
        pass
    try:
        for cached in _PACKAGE.rglob("__pycache__/*.nb[ic]"):
            cached.unlink(missing_ok=True)
        marker.parent.mkdir(exist_ok=True)
        tmp = marker.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(current)
        os.replace(tmp, marker)
    except OSError:
        # read-only install: numba then caches in its user directory keyed by path
        pass


_guard_cache()


def njit(*args, **kwargs):
    """``numba.njit(cache=True, ...)``; fastmath stays off so results are bit-reproducible."""
    kwargs.setdefault("cache", True)
    kwargs.setdefault("inline", "always")
    kwargs.setdefault("error_model", "numpy")
    return numba.njit(*args, **kwargs)


#: Batches at least this large are stepped on numba's thread pool; smaller ones serially.
#: Threads pay a hand-off per call and, when the cores are busy (SB3's torch threads, a second
#: process), a single-row step was seen to slow from 10 us to several ms.
PARALLEL_MIN_ROWS = 256


def njit_batch(func):
    """Compile a row loop written with ``numba.prange`` twice: serial and parallel.

    Returns a dispatcher ``f(*args)`` that runs the parallel build when the first argument
    has at least ``PARALLEL_MIN_ROWS`` rows.
    """
    serial = njit(func)
    # a distinct function object: numba names its cache files after the qualified name, and
    # two builds of one function would otherwise share (and overwrite) one cache entry
    twin = types.FunctionType(func.__code__, func.__globals__, func.__name__ + "_parallel",
                              func.__defaults__, func.__closure__)
    twin.__qualname__ = func.__qualname__ + "_parallel"
    twin.__doc__ = func.__doc__
    parallel = njit(parallel=True)(twin)

    def dispatch(*args):
        if args[0].shape[0] >= PARALLEL_MIN_ROWS:
            return parallel(*args)
        return serial(*args)

    dispatch.__doc__ = func.__doc__
    dispatch.__name__ = func.__name__
    dispatch.serial = serial
    dispatch.parallel = parallel
    return dispatch

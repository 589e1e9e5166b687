"""One BLAS thread while the pipeline runs: its matrices are small, threads only contend.

The identification works on stacks of small matrices (``n_par`` ~ 100 normal equations,
2 x 2 to 8 x 8 blocks per frequency line); OpenBLAS's worker threads gain nothing there,
and on a shared machine they spin and wait for a busy core: the default fit took 7.5 s
with two threads on a loaded 2-core machine and 1.05 s with one (issue 12, item 6).
:func:`single_blas_thread` sets the thread count of every OpenBLAS loaded in the process
(numpy's and scipy's copies) to one and restores it afterwards. The numbers do not change:
the same kernels run, only not split across threads (the default 2 x 2 results are
identical to 1e-12, ``tests/test_default_unchanged.py``).

It uses the OpenBLAS entry points ``openblas_set_num_threads`` / ``openblas_get_num_threads``
(with the symbol suffixes of the ``scipy-openblas`` wheels) of the libraries listed in
``/proc/self/maps``; where there is none (another BLAS, another system) it does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import threading
from collections.abc import Iterator
from pathlib import Path

__all__ = ["single_blas_thread"]

#: Symbol names of the thread-count functions: plain OpenBLAS and the scipy-openblas wheels.
_SYMBOLS = (("openblas_get_num_threads", "openblas_set_num_threads"),
            ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
            ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"))

_LOCK = threading.Lock()
_DEPTH = 0
_SAVED: list[tuple[object, int]] = []


def _openblas_controls() -> list[tuple[object, object]]:
    """``(get, set)`` functions of every OpenBLAS library mapped into this process."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return []
    paths = dict.fromkeys(line.split()[-1] for line in maps.splitlines()
                          if "openblas" in line.rsplit("/", 1)[-1].lower()
                          and line.split()[-1].startswith("/"))
    out = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get_name, set_name in _SYMBOLS:
            get, set_ = getattr(lib, get_name, None), getattr(lib, set_name, None)
            if get is not None and set_ is not None:
                get.restype, get.argtypes = ctypes.c_int, []
                set_.restype, set_.argtypes = None, [ctypes.c_int]
                out.append((get, set_))
                break
    return out


@contextlib.contextmanager
def single_blas_thread() -> Iterator[None]:
    """Run the block with one OpenBLAS thread (nested and concurrent uses are counted).

    numpy and scipy must be imported first (their libraries are found when mapped).
    """
    global _DEPTH
    import numpy  # noqa: F401  (maps numpy's OpenBLAS)
    import scipy.linalg  # noqa: F401  (and scipy's)

    with _LOCK:
        if _DEPTH == 0:
            _SAVED.clear()
            for get, set_ in _openblas_controls():
                n = int(get())
                if n > 1:
                    set_(1)
                    _SAVED.append((set_, n))
        _DEPTH += 1
    try:
        yield
    finally:
        with _LOCK:
            _DEPTH -= 1
            if _DEPTH == 0:
                for set_, n in _SAVED:
                    set_(n)
                _SAVED.clear()

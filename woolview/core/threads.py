"""How many threads the linear-algebra library may use: set before NumPy loads, or for
the length of a block."""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["limit_blas_threads", "one_blas_thread"]

BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit_blas_threads() -> bool:
    """Give NumPy's BLAS one thread, unless the environment says otherwise.

    woolview's matrix products are small (the descriptor search, the classifier, the
    fit), and idle OpenBLAS threads spin beside the threads that do the work (OpenCV's,
    the app's solve worker and UI thread), slowing them: in the app about 2x on two
    cores; a ``woolview register --preset dense`` of a 2464 x 1028 pair on two cores
    used about 9 s of user CPU time with the default threads and 7 s with one, in the
    same wall time, and two of them at once took 11.5 s instead of 8.2 s. A variable
    already set is left as it is. Only effective before NumPy is first imported.

    Returns
    -------
    bool
        Whether it could still take effect (NumPy not yet imported).
    """
    if "numpy" in sys.modules:
        return False
    for var in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(var, "1")
    return True


_lock = threading.Lock()
_owner: threading.Thread | None = None


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block with every loaded BLAS (NumPy's, SciPy's, OpenCV's) on one thread.

    What :func:`limit_blas_threads` does for a whole process, for a caller that
    imported NumPy with its default threads (a script, a notebook, a test): idle
    OpenBLAS threads spin for a while after each matrix product, and in the dense
    stage they took the cores from the compiled search between the classifier's
    products (a ``dense`` registration of a 2464 x 1028 pair on two cores: search
    1.65 s with the default threads, 0.83 s with one; ``benchmarks/bench_blas_threads.py``).

    The limit is process-wide (``threadpoolctl``), so one block at a time sets it: the
    thread that sets it gives the caller's threads back when it leaves (in the same
    thread, as ``threadpoolctl`` needs for OpenBLAS's shared pool), and a block entered
    meanwhile from another thread runs under that limit while it lasts and changes
    nothing itself. It covers the BLAS libraries loaded when the block starts, SciPy's
    included (imported for it). Nothing is done when the environment already gives
    OpenBLAS and MKL one thread.
    """
    global _owner
    if all(os.environ.get(v) == "1" for v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")):
        yield
        return
    with _lock:
        mine = _owner is None
        if mine:
            _owner = threading.current_thread()
    if not mine:
        yield
        return
    try:
        # SciPy's own BLAS loads with scipy.linalg, which a registration needs anyway:
        # loaded now, it is limited too (a library loaded later is not)
        import scipy.linalg  # noqa: F401
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        with _lock:
            _owner = None

"""How many threads the linear-algebra library may start, set before NumPy loads."""

from __future__ import annotations

import os
import sys

__all__ = ["limit_blas_threads"]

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

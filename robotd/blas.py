"""One BLAS thread per process, set before numpy is first imported.

numpy's OpenBLAS starts a thread per core for every matrix product, and the mapping code does
thousands of small ones per THINK (the ALN's least squares and split scoring): on a 2-core robot
that costs about twice the CPU for the same wall time (ALN training of one Boticelli scan 1.15 s
CPU with 2 threads, 0.65 s with one, 0.65-0.70 s wall either way; bench/bench_boticelli.py) and
the spinning threads compete with the control loop and the serial links. An operator's own
setting of these variables wins.
"""

from __future__ import annotations

import os

BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit_blas_threads() -> None:
    for var in BLAS_THREAD_VARS:
        os.environ.setdefault(var, "1")

"""NumPy's and SciPy's BLAS (OpenBLAS) held to one thread around the geometric path's small products.

Threaded, OpenBLAS's workers spin after each call and then slow the next k-d tree query and torch's own threads
several-fold on two cores. Measured on the snake's dev episodes: a whole update took 58-68 ms with the deformation
fit's products threaded, against 21-24 ms on one thread; with the Sinkhorn mat-vecs in NumPy threaded, 40 ms
against 20 ms. (torch's pool is not this BLAS and is not affected.) Entering the limit costs about 11 µs.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from functools import cache

from threadpoolctl import ThreadpoolController


@cache
def _controller() -> ThreadpoolController:
    return ThreadpoolController()


def one_blas_thread() -> AbstractContextManager[object]:
    return _controller().limit(limits=1, user_api="blas")

"""One BLAS thread for the solver's small dense products.

The synthesis multiplies (K x 6) matrices by vectors thousands of times; with several BLAS threads
on a busy 2-core machine each product waits on thread hand-offs (measured here: 0.37 s with one
thread against 4.2 s with the default, same problem).
"""

from __future__ import annotations

import functools
from typing import Callable, TypeVar

from threadpoolctl import threadpool_limits

F = TypeVar("F", bound=Callable)


def single_blas_thread(func: F) -> F:
    """Run ``func`` with BLAS limited to one thread (restored afterwards)."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return func(*args, **kwargs)

    return wrapper  # type: ignore[return-value]

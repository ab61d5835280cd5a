"""One BLAS thread for the solver's small dense products.

The synthesis multiplies (K x 6) matrices by vectors thousands of times; with several BLAS threads
on a busy 2-core machine each product waits on thread hand-offs (measured here: 0.37 s with one
thread against 4.2 s with the default, same problem).
"""

from __future__ import annotations

import functools
import threading
from typing import Callable, TypeVar

from threadpoolctl import ThreadpoolController

F = TypeVar("F", bound=Callable)

_controller: ThreadpoolController | None = None
_controller_lock = threading.Lock()
_depth = threading.local()  # calls of decorated functions running in this thread


def _blas() -> ThreadpoolController:
    # found once: looking the libraries up again on every call costs a noticeable part of a search
    global _controller
    with _controller_lock:
        if _controller is None:
            _controller = ThreadpoolController()
        return _controller


def single_blas_thread(func: F) -> F:
    """Run ``func`` with BLAS limited to one thread (restored afterwards; a call from inside
    another decorated function runs under the outer limit)."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        depth = getattr(_depth, "n", 0)
        _depth.n = depth + 1
        try:
            if depth:
                return func(*args, **kwargs)
            with _blas().limit(limits=1, user_api="blas"):
                return func(*args, **kwargs)
        finally:
            _depth.n = depth

    return wrapper  # type: ignore[return-value]

"""Cooperative cancellation of long work (a design whose browser tab has closed), and worker
processes that end with their parent.

A caller passes any object with ``is_set()`` (a ``threading.Event``) as ``cancel``; the solver
calls :func:`raise_if_cancelled` between subproblems and raises :class:`Cancelled`, so that the
work stops within one subproblem of the request being withdrawn. A worker process that runs
:func:`end_with_parent` first stops when its parent stops, however that ends.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
from typing import Protocol


class CancelToken(Protocol):
    """Anything with ``is_set()``, e.g. ``threading.Event``."""

    def is_set(self) -> bool: ...


class Cancelled(Exception):
    """The caller withdrew the request (its ``cancel`` token was set)."""


def raise_if_cancelled(cancel: CancelToken | None) -> None:
    """Raise :class:`Cancelled` if ``cancel`` is set (None: never)."""
    if cancel is not None and cancel.is_set():
        raise Cancelled("cancelled")


def end_with_parent() -> None:
    """Tie this worker process's life to its parent's: the first call of a pool's initializer.

    A thread of the worker waits on the parent's sentinel, a pipe whose other end only the parent
    (and workers forked after this one, which end the same way) holds, and ends the worker at once
    when it closes: it closes with the parent's end however that comes, SIGKILL included, and
    whichever of the parent's threads started the worker (``prctl(PR_SET_PDEATHSIG)`` follows the
    thread, and a forkserver's workers are not the parent's children). When the workers have
    gone, so have the last holders of the forkserver's and the resource tracker's pipes, and
    those two end too.

    A forked worker inherits its parent's Python signal handlers (``fjrtune``'s turn SIGTERM into a
    clean stop of the parent's own work): the worker gets Python's defaults back. Does nothing
    outside a multiprocessing child.
    """
    parent = multiprocessing.parent_process()
    if parent is None:
        return
    for signum, default in ((signal.SIGINT, signal.default_int_handler), (signal.SIGTERM, signal.SIG_DFL), (signal.SIGHUP, signal.SIG_DFL)):
        if callable(signal.getsignal(signum)):  # a Python handler (an ignored signal stays ignored)
            signal.signal(signum, default)

    def watch() -> None:
        parent.join()  # returns when the parent's end of the pipe has closed (at once if it has)
        os._exit(1)  # nothing to finish or flush: the results have nobody to go to

    threading.Thread(target=watch, name="fjrtune-parent-watch", daemon=True).start()

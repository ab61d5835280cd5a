"""One background thread that runs the newest request and drops stale ones.

viser runs non-async GUI callbacks concurrently in a thread pool, so one slider can fire its
callback several times at once. Each callback hands its request to a :class:`LatestWorker`
instead of computing: the worker keeps a single pending slot (a newer request replaces an older
one that has not started), runs one request at a time, and delivers a result only if no newer
request arrived while it ran. Requests are never queued up or run in parallel.

Each request gets its own ``threading.Event``, passed to the work as ``cancel=``; it is set when a
newer request supersedes the running one and when the worker stops (the tab closed). The
solver's ``design`` and ``synthesize`` check it between subproblems and raise
:class:`~fjrtune.solver.cancel.Cancelled`, so withdrawn work ends within one subproblem instead
of running to the end for a result nobody will see.
"""

from __future__ import annotations

import threading
import traceback
from typing import Callable, Generic, TypeVar

from fjrtune.solver.cancel import Cancelled

Req = TypeVar("Req")
Res = TypeVar("Res")


class LatestWorker(Generic[Req, Res]):
    """Run ``fn(request)`` in one daemon thread; the newest request wins.

    Parameters
    ----------
    fn : callable
        The work, ``fn(request, cancel=event) -> result``. Runs in the worker thread. ``event``
        (a ``threading.Event``) is set when the request is withdrawn; ``fn`` should then raise
        :class:`~fjrtune.solver.cancel.Cancelled` soon (the solver does).
    on_result : callable
        ``on_result(request, result)``, called in the worker thread for a request that is still
        the newest when it finishes.
    on_error : callable
        ``on_error(request, exc)`` for a newest request whose ``fn`` raised. The worker keeps
        running.
    on_busy : callable, optional
        ``on_busy(True)`` when the worker starts on a request while idle, ``on_busy(False)`` when
        it has nothing left to do.
    name : str
        Thread name, for debugging.
    """

    def __init__(
        self,
        fn: Callable[[Req], Res],
        on_result: Callable[[Req, Res], None],
        on_error: Callable[[Req, BaseException], None],
        on_busy: Callable[[bool], None] | None = None,
        name: str = "fjrtune-worker",
    ) -> None:
        self._fn = fn
        self._on_result = on_result
        self._on_error = on_error
        self._on_busy = on_busy
        self._cond = threading.Condition()
        self._pending: tuple[int, Req] | None = None
        self._ticket = 0  # number of the newest request submitted
        self._running: int | None = None  # ticket of the request being computed
        self._cancel = threading.Event()  # the running request's cancel token
        self.cancelled = 0  # number of requests that stopped early with Cancelled
        self._done_ticket = 0  # newest ticket whose outcome has been decided (delivered or dropped)
        self._stopped = False
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, request: Req) -> int:
        """Hand over a request; it replaces any request that has not started yet.

        Returns
        -------
        int
            The request's ticket (increasing).
        """
        with self._cond:
            if self._stopped:
                raise RuntimeError("worker is stopped")
            self._ticket += 1
            self._pending = (self._ticket, request)
            self._cancel.set()  # the running request, if any, is stale now
            self._cond.notify_all()
            return self._ticket

    def withdraw(self) -> None:
        """Cancel the running request and drop the pending one; the worker stays up for the next.

        Neither delivers a result nor an error: the withdrawn request counts as superseded.
        """
        with self._cond:
            if self._stopped:
                return
            self._ticket += 1  # what runs now is no longer the newest: its outcome is dropped
            self._pending = None
            self._cancel.set()
            if self._running is None:
                self._done_ticket = self._ticket  # nothing left to finish
            self._cond.notify_all()

    @property
    def busy(self) -> bool:
        """True while a request runs or waits."""
        with self._cond:
            return self._running is not None or self._pending is not None

    def is_current(self, ticket: int) -> bool:
        """True if ``ticket`` is the newest request submitted."""
        with self._cond:
            return ticket == self._ticket

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until every submitted request is finished or dropped; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._done_ticket >= self._ticket and self._running is None, timeout)

    @property
    def alive(self) -> bool:
        """True until the worker thread has ended (after :meth:`stop`)."""
        return self._thread.is_alive()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the thread to end after :meth:`stop`; True if it has."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def stop(self, timeout: float | None = 5.0) -> None:
        """Cancel the running request, drop the pending one and end the thread.

        Waits up to ``timeout`` seconds for the thread; it ends anyway once the running request
        has stopped (within one solver subproblem).
        """
        with self._cond:
            self._stopped = True
            self._pending = None
            self._cancel.set()
            self._cond.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    def _loop(self) -> None:
        idle = True
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending is not None or self._stopped)
                if self._stopped:
                    return
                assert self._pending is not None
                ticket, request = self._pending
                self._pending = None
                self._running = ticket
                cancel = self._cancel = threading.Event()
            if idle and self._on_busy is not None:
                self._call(self._on_busy, True)
            idle = False
            try:
                result = self._fn(request, cancel=cancel)
                failed: BaseException | None = None
            except Cancelled as exc:  # withdrawn: superseded or stopped, so never current
                result, failed = None, exc
                self.cancelled += 1
            except Exception as exc:  # noqa: BLE001 - reported through on_error
                result, failed = None, exc
            with self._cond:
                current = ticket == self._ticket and not self._stopped
            if current:
                if failed is None:
                    self._call(self._on_result, request, result)
                else:
                    self._call(self._on_error, request, failed)
            with self._cond:
                self._running = None
                self._done_ticket = max(self._done_ticket, ticket)
                nothing_left = self._pending is None
                if nothing_left:
                    self._done_ticket = self._ticket
            if nothing_left:
                idle = True
                if self._on_busy is not None:
                    self._call(self._on_busy, False)
            with self._cond:
                self._cond.notify_all()

    @staticmethod
    def _call(callback: Callable, *args) -> None:
        """Run a callback; an exception there must not kill the worker."""
        try:
            callback(*args)
        except Exception:  # noqa: BLE001 - printed, the worker keeps serving
            traceback.print_exc()

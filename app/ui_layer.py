"""The one way from a tab's worker threads to its GUI: values handed to viser's event loop.

Workers (designs, the whole-arm check, the drumming preview, exports) compute and return values;
they never write to the GUI themselves. What they deliver (a result, an error, an early design,
a busy flag) is handed to :meth:`UiLayer.call`, which runs the tab's drawing code on viser's event
loop, the thread that also applies the page's control messages, and waits for it: a worker that
reports idle has had its result drawn.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import threading
import traceback
from typing import Any, Callable


class UiLayer:
    """Run GUI code of one tab on viser's event loop.

    Parameters
    ----------
    loop : asyncio.AbstractEventLoop
        The server's event loop (``viser.ViserServer.get_event_loop()``).
    """

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._closed = threading.Event()

    def close(self) -> None:
        """The tab is gone: later calls do nothing."""
        self._closed.set()

    def call(self, fn: Callable, *args: Any) -> Any:
        """``fn(*args)`` on the event loop (at once when called there); its return value, or None
        when the tab has closed or the loop has stopped. An exception in ``fn`` is printed."""
        if self._closed.is_set():
            return None
        if _on_loop(self._loop):
            return _run(fn, args)
        done: concurrent.futures.Future = concurrent.futures.Future()
        try:
            self._loop.call_soon_threadsafe(lambda: done.set_result(_run(fn, args)))
        except RuntimeError:  # the server's loop has stopped: the tab is going
            return None
        while not self._closed.is_set():
            try:
                return done.result(timeout=0.1)
            except concurrent.futures.TimeoutError:
                continue
        return None

    def deliver(self, fn: Callable) -> Callable:
        """``fn`` as a callback for a worker: each call runs on the event loop (:meth:`call`)."""
        return lambda *args: self.call(fn, *args)


def _on_loop(loop: asyncio.AbstractEventLoop) -> bool:
    try:
        return asyncio.get_running_loop() is loop
    except RuntimeError:
        return False


def _run(fn: Callable, args: tuple) -> Any:
    try:
        return fn(*args)
    except Exception:  # noqa: BLE001 - a drawing error must not stop the event loop's work
        traceback.print_exc()
        return None

"""How a tab's callbacks fail: an exception becomes a notification, never a crash of the server."""

from __future__ import annotations

import functools
from typing import Any, Callable


def tab_gone(exc: BaseException) -> bool:
    """Whether ``exc`` is viser's warning (raised where warnings are errors, as in the tests) that a
    write went to a tab that has disconnected: a late result drawn as the tab closed, nothing wrong."""
    return isinstance(exc, UserWarning) and "on a closed connection" in str(exc)


def guarded(title: str) -> Callable:
    """Decorate a session callback: an exception becomes a notification titled ``title``.

    Parameters
    ----------
    title : str
        What the user was doing, the notification's title.

    Returns
    -------
    callable
        The decorator; the wrapped method returns None when it raised.
    """

    def wrap(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def inner(self: Any, *args, **kwargs):
            try:
                return fn(self, *args, **kwargs)
            except Exception as exc:  # noqa: BLE001 - shown to the user
                if not tab_gone(exc):
                    self.notify_error(title, exc)
                return None

        return inner

    return wrap

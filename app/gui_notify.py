"""What a tab tells the user besides its results: a callback's exception becomes a notification,
never a crash of the server; a wait for the arm's defaults says how far they are."""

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


def follow_defaults(method: str, show: Callable[[str], None], post: Callable[[Callable[[], None]], None]) -> Callable[[], None]:
    """Keep a tab's waiting line saying how far ``method``'s coupled-aware defaults are.

    ``show(text)`` (:func:`.coupled.defaults_text`) is called at once and after each step of
    their design: the step arrives in the thread designing them, which must not wait for the
    page, so ``post`` hands it to the tab's UI layer (:func:`ui_poster`). Call the returned
    ``stop()`` on the UI layer when the line says something else (a design, a verdict): a step
    posted before it is not shown.

    Parameters
    ----------
    method : str
    show : callable
        Writes the text into the tab's line; runs on the UI layer.
    post : callable
        ``post(fn)`` runs ``fn()`` on the UI layer later, without waiting.

    Returns
    -------
    callable
        ``stop()``.
    """
    from .coupled import defaults_text, watch_defaults

    following = [True]

    def on_ui(text: str) -> None:
        if following[0]:
            show(text)

    unwatch = watch_defaults(method, lambda text: post(lambda: on_ui(text)))
    show(defaults_text(method))

    def stop() -> None:
        following[0] = False
        unwatch()

    return stop


def ui_poster(loop: Any, ui: Any) -> Callable[[Callable[[], None]], None]:
    """``post`` for :func:`follow_defaults`: ``fn`` queued on viser's event ``loop`` and run there
    through the tab's ``ui`` (:class:`~.ui_layer.UiLayer`: nothing once the tab has closed)."""

    def post(fn: Callable[[], None]) -> None:
        try:
            loop.call_soon_threadsafe(ui.call, fn)
        except RuntimeError:  # the server's loop has stopped: the tab is going
            pass

    return post

"""The controls' confirmation: the server's values sent back to the page once the controls are quiet.

viser's client sends all inputs of a panel through one sender throttled to 50 ms that keeps only
the newest message (``GuiComponentContextProvider`` with ``makeThrottledMessageSender`` in viser's
client): a control changed less than 50 ms before another one is never sent, and the page goes on
showing a value the server did not receive. Confirming the controls after each design puts the
page back to the values that were designed (and are exported); the last move of a burst wins.

The control whose message came last is written back only after a longer quiet
(``SETTLE_QUIET_S``): its newest value cannot have been dropped (the sender drops a message only
for a newer one, which would have come later), while its next move may already be on its way
from a page that stalls under load, and a write-back then would undo it. It is written back at
all because an earlier write-back may have crossed the user's move on the way and left the page
showing the older value; the longer quiet settles that once the user has stopped.
"""

from __future__ import annotations

import traceback
from typing import Any

from viser._messages import GuiUpdateMessage

# The server sends every control's value back to the page only once this long has passed without
# a control message (several of the client's 50 ms send windows): a move the client dropped is
# then undone on the page even when no design follows it, and a value read while the user is still
# moving a control is never written back over a newer one.
CONFIRM_QUIET_S = 0.3
# ... and the control moved last only after this long without a control message.
SETTLE_QUIET_S = 2.0


class ConfirmMixin:
    """Confirmation of a :class:`~fjrtune.app.dashboard.ClientSession`'s controls."""

    def confirm_controls(self) -> None:
        """Send the server's value of every control back to the page, once the controls are quiet.

        The values are read and queued on viser's event loop, the thread that applies the
        control messages, so what is sent is the newest value the server has; and not while
        messages are still coming (a quiet timer is pending): a value read then may already be
        older than a move on its way, and written back it would undo the user's last move on the
        page. The quiet timer confirms instead, ``CONFIRM_QUIET_S`` after the newest message.
        Safe to call from any thread.
        """
        if self._closed:
            return
        try:
            self._loop.call_soon_threadsafe(self._confirm_unless_busy)
        except RuntimeError:  # the server's loop has stopped: the tab is going
            pass

    def _control_message(self, _client_id: int, message: GuiUpdateMessage) -> None:
        """A GUI message from the page, after viser applied it (event loop): confirm the controls
        ``CONFIRM_QUIET_S`` after the newest control message."""
        if message.uuid not in self._control_uuids:
            return
        self._last_control_uuid = message.uuid
        for timer in (self._confirm_timer, self._settle_timer):
            if timer is not None:
                timer.cancel()
        self._confirm_timer = self._loop.call_later(CONFIRM_QUIET_S, self._confirm_when_quiet)
        self._settle_timer = self._loop.call_later(SETTLE_QUIET_S, self._settle)

    def _confirm_unless_busy(self) -> None:
        if self._confirm_timer is None:  # else the pending quiet timer confirms the newer values
            self._send_control_values()

    def _confirm_when_quiet(self) -> None:
        self._confirm_timer = None
        self._send_control_values()

    def _settle(self) -> None:
        self._settle_timer = None
        self._send_control_values(include_last=True)

    def _send_control_values(self, include_last: bool = False) -> None:
        """Queue every control's value for the page, but the last one moved unless
        ``include_last`` (event loop only: no message is applied between reading the values and
        queueing them)."""
        if self._closed:
            return
        last = None if include_last else self._last_control_uuid
        handles: Any = [h for h in self.controls if h._impl.uuid != last]
        try:
            with self.client.atomic():
                for handle in handles:
                    # `handle.value = v` sends nothing when the server's value is already v
                    handle._queue_update("value", handle.value)
        except Exception:  # noqa: BLE001 - the tab may have gone meanwhile
            if not self._closed:
                traceback.print_exc()

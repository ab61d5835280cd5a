"""Progress of what the user waits for on the command line: what is being done and how far, on stderr.

The robot layer's long functions (:func:`fjrtune.robot.controllers.design_arm`,
:func:`fjrtune.robot.drumming.run_drumming`, :func:`fjrtune.robot.coupled_measurement.measure_coupled`,
:func:`fjrtune.robot.measurement.measure_joint`) take one callback: ``progress(what, k, n)`` after a
counted step (k of n), ``progress(what)`` for a line of its own. :class:`Progress` is that callback
for the commands. It writes to stderr only, so that stdout keeps the tables and the JSON a script
reads: on a terminal a tqdm bar per count, elsewhere (a log, a pipe, a test) plain lines
``<label>: <what>: k/n``, at most about ten per count (a 224-experiment measurement would
otherwise flood a log) and always the last, n/n.
"""

from __future__ import annotations

import sys
from typing import Any, TextIO

# Plain lines per count: a line when the count enters the next tenth, and the last.
_PLAIN_STEPS = 10


class Progress:
    """A command's progress on stderr (see the module docstring).

    Parameters
    ----------
    label : str
        What each line starts with: the command, and what part of it (``"compare: fjrtune"``).
    stream : text stream, optional
        Default: ``sys.stderr`` as it is when the Progress is made.
    bar : bool, optional
        A tqdm bar (True) or plain lines (False); default a bar when ``stream`` is a terminal.
    """

    def __init__(self, label: str, stream: TextIO | None = None, bar: bool | None = None) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        if bar is None:
            isatty = getattr(self.stream, "isatty", None)
            bar = bool(isatty and isatty())
        self.bar = bar
        self._count: tuple[str, int] | None = None  # (what, n) of the count under way
        self._done = 0
        self._tqdm: Any = None

    def __call__(self, what: str, done: int | None = None, total: int | None = None) -> None:
        """Tell a counted step (``done`` of ``total``) or, without counts, a line of its own."""
        if done is None or total is None:
            # a line of its own ends the count before it: it says what comes next or how it went
            self.close()
            print(f"{self.label}: {what}", file=self.stream, flush=True)
            return
        if self._count != (what, total) or done < self._done:
            self._finish()
            self._count, self._done = (what, total), 0
            if self.bar:
                from tqdm import tqdm

                self._tqdm = tqdm(total=total, desc=f"{self.label}: {what}", file=self.stream, leave=True,
                                  dynamic_ncols=True)
        previous, self._done = self._done, done
        if self._tqdm is not None:
            self._tqdm.update(done - previous)
        elif done >= total or _PLAIN_STEPS * done // total > _PLAIN_STEPS * previous // total:
            print(f"{self.label}: {what}: {done}/{total}", file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar under way (plain lines need nothing)."""
        self._finish()
        self._count, self._done = None, 0

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _finish(self) -> None:
        if self._tqdm is not None:
            self._tqdm.close()
            self._tqdm = None

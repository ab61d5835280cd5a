"""The ``fjrtune`` commands' exit statuses, one set for every command."""

from __future__ import annotations

import enum


class ExitCode(enum.IntEnum):
    """Exit status of an ``fjrtune`` command.

    A command stopped by a signal ends with 128 + the signal's number instead (what a shell
    reports for a process the signal ended), see :func:`fjrtune.app.cli.main`.
    """

    OK = 0
    #: bad input: an unreadable file, a bad argument, an impossible spec
    BAD_INPUT = 2
    #: the spec cannot be met (synth), or the loops are not stable together (check)
    NOT_MET = 3

"""A browser tab's state, without any GUI: data sets, settings and designs per joint.

A tab owns one :class:`SessionState`. The GUI turns control values into
:class:`~fjrtune.app.settings.TuneSettings` and asks for a
:class:`~fjrtune.app.design_service.DesignRequest`; the design service's outcome comes back through
:meth:`SessionState.accept`. Failures leave the last good design in place.
"""

from __future__ import annotations

import threading
from dataclasses import replace
from typing import Any

from fjrtune.solver.frf import FRFData

from .design_service import DesignOutcome, DesignRequest
from .settings import TuneSettings, default_settings


class SessionState:
    """One tab's state: active data per joint, settings per joint, last good design per joint.

    Parameters
    ----------
    datasets : dict of joint number to FRFData
        The data the tab starts with (shared, immutable).
    joint : int, optional
        The joint shown first; default joint 3 if present (the paper's example), else the first.
    closed_joints : collection of int
        Joints that start with "other joints closed" (``TuneSettings.closed``).
    matrix_names : list of str, optional
        The configurations of the tab's matrix data: a closed joint's design data has these.
    """

    def __init__(self, datasets: dict[int, FRFData], joint: int | None = None, closed_joints: Any = (),
                 matrix_names: list[str] | None = None) -> None:
        if not datasets:
            raise ValueError("no FRF data to tune on")
        self.datasets: dict[int, FRFData] = dict(sorted(datasets.items()))
        self.matrix_names = list(matrix_names) if matrix_names else None
        closed = set(closed_joints) if self.matrix_names else set()
        self.settings: dict[int, TuneSettings] = {j: replace(default_settings(j, frf), closed=j in closed)
                                                  for j, frf in self.datasets.items()}
        self.outcomes: dict[int, DesignOutcome] = {}
        self.joint: int = joint if joint in self.datasets else (3 if 3 in self.datasets else next(iter(self.datasets)))
        self.config: str = self.names[0]
        self._lock = threading.RLock()

    @property
    def names(self) -> list[str]:
        """The active joint's configurations: the matrix data's when it designs with the other
        joints closed, else its own FRF's."""
        if self.settings[self.joint].closed and self.matrix_names:
            return list(self.matrix_names)
        return self.frf.names

    @property
    def joints(self) -> list[int]:
        return list(self.datasets)

    @property
    def frf(self) -> FRFData:
        """The active joint's data."""
        return self.datasets[self.joint]

    @property
    def outcome(self) -> DesignOutcome | None:
        """The active joint's last good design."""
        return self.outcomes.get(self.joint)

    def _keep_config(self) -> None:
        """The selected configuration, or the first when the active joint's data lack it."""
        if self.config not in self.names:
            self.config = self.names[0]

    def set_matrix_names(self, names: list[str]) -> None:
        """The tab's matrix data changed: its configurations are a closed joint's from now on."""
        with self._lock:
            self.matrix_names = list(names)
            self._keep_config()

    def select_joint(self, joint: int) -> None:
        with self._lock:
            if joint not in self.datasets:
                raise ValueError(f"no FRF data for joint {joint}; have {', '.join(map(str, self.joints))}")
            self.joint = joint
            self._keep_config()

    def select_config(self, name: str) -> None:
        with self._lock:
            if name not in self.names:
                raise KeyError(f"no configuration {name!r}; have {', '.join(self.names)}")
            self.config = name

    def update_settings(self, settings: TuneSettings) -> DesignRequest:
        """Store the active joint's settings and make a request."""
        if settings.closed and not self.matrix_names:
            raise ValueError("no matrix data applies to the arm, so a joint cannot be designed with the other joints closed")
        with self._lock:
            if settings.schedule != "off":
                from fjrtune.solver.scheduled_synthesis import scheduling_values

                # refused here, before the fixed design's seconds: the data need a theta that varies
                try:
                    scheduling_values(self.datasets[self.joint])
                except ValueError as exc:
                    raise ValueError(f"no {settings.schedule} schedule for joint {self.joint}'s data: {exc}") from None
            self.settings[self.joint] = settings
            self._keep_config()
            return self.request()

    def request(self, joint: int | None = None) -> DesignRequest:
        with self._lock:
            j = self.joint if joint is None else joint
            settings = self.settings[j]
            last = self.outcomes.get(j)
            initial = None
            if last is not None and last.request.frf is self.datasets[j] and settings.method == "fjrtune":
                prev = last.request.settings
                if prev.method == "fjrtune" and (prev.order, prev.integrator) == (settings.order, settings.integrator):
                    initial = last.design.controller
            return DesignRequest(j, self.datasets[j], settings, initial)

    def replace_data(self, joint: int, frf: FRFData) -> DesignRequest:
        """Make ``frf`` the active data of ``joint`` (added if new) and select that joint.

        The joint is then designed on ``frf`` as measured ("other joints closed" off): the
        effective plant would come from the matrix data, not from the file just uploaded. The schedule goes
        off too (the new data may have no theta). Its
        spec is the default for ``frf`` (:func:`~fjrtune.app.settings.default_settings`, what
        Reset spec gives: the margins alone for data other than the bundled arm's, whose drive is
        unknown); the controller structure and the method stay.
        """
        with self._lock:
            self.datasets[joint] = frf
            self.datasets = dict(sorted(self.datasets.items()))
            kept = self.settings.get(joint, TuneSettings())
            # a schedule needs the new data's theta: off, as "other joints closed"
            self.settings[joint] = replace(kept.with_spec(default_settings(joint, frf).spec()), closed=False, schedule="off")
            self.joint = joint
            self.config = frf.names[0]
            return self.request()

    def matches(self, outcome: DesignOutcome) -> bool:
        """Whether ``outcome`` is for its joint's current data and settings."""
        with self._lock:
            req = outcome.request
            return self.datasets.get(req.joint) is req.frf and self.settings.get(req.joint) == req.settings

    def accept(self, outcome: DesignOutcome) -> bool:
        """Keep an outcome if it still matches the joint's data and settings; True if kept. A
        search's preview (no drive's controller yet: ``outcome.preview``) is never kept."""
        with self._lock:
            if getattr(outcome, "preview", False) or not self.matches(outcome):
                return False
            self.outcomes[outcome.request.joint] = outcome
            return True

    def missing_joints(self) -> list[int]:
        """Joints without a design for their current data and settings."""
        with self._lock:
            return [j for j in self.datasets if not self._current(j)]

    def _current(self, joint: int) -> bool:
        o = self.outcomes.get(joint)
        return o is not None and o.request.frf is self.datasets[joint] and o.request.settings == self.settings[joint]

"""A tab's data: the joint and configuration shown, "other joints closed", and FRF uploads.

An upload is either one joint's FRF (it becomes that joint's data, designed as measured) or the
arm's FRF matrix (the tab's matrix data for the whole-arm check and the effective plants).
Refused files leave the previous data active and say why.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fjrtune.robot import configurations
from fjrtune.robot.params import N_JOINTS

from . import export
from .coupled import bundled_matrix, is_matrix_csv, read_matrix_upload
from .effective import matrix_pose
from .gui_notify import guarded
from .markup import literal


class DataMixin:
    """The data selectors and uploads of a :class:`~fjrtune.app.dashboard.ClientSession`."""

    @guarded("Joint")
    def _on_joint(self, _event: Any) -> None:
        if self._loading:
            return
        self.state.select_joint(int(self.joint_dd.value))
        self._after_data_change()

    def _after_data_change(self) -> None:
        self._loading = True
        try:
            self.joint_dd.options = [str(j) for j in self.state.joints]
            self.joint_dd.value = str(self.state.joint)
            self.config_dd.options = self.state.names
            self.config_dd.value = self.state.config
            self.closed_cb.disabled = self.state.matrix_names is None or self.state.joint not in range(1, N_JOINTS + 1)
        finally:
            self._loading = False
        self._load_controls(self.state.settings[self.state.joint])
        self._draw_data()
        self._show_pose()
        if self.state.outcome is not None and self.state.outcome.request.frf is self.state.frf:
            self.draw()
        else:
            self.draw_data_only()
        self.request_design()
        self.request_coupled()

    @guarded("other joints closed")
    def _on_closed(self, _event: Any) -> None:
        """Design on the effective plant or on the joint's own FRF: the configurations change with it."""
        if self._loading:
            return
        self.request_design()
        self._loading = True
        try:
            self.closed_cb.value = self.state.settings[self.state.joint].closed  # refused: back to what it was
            self.config_dd.options = self.state.names
            self.config_dd.value = self.state.config
        finally:
            self._loading = False
        self._draw_data()
        self._show_pose()

    @guarded("Configuration")
    def _on_config(self, _event: Any) -> None:
        if self._loading:
            return
        self.state.select_config(self.config_dd.value)
        self._show_pose()

    def _show_pose(self) -> None:
        if self.scene is None:
            return
        if self.state.settings[self.state.joint].closed:
            # the effective plant's configurations are the matrix data's, at its poses
            arm = self.matrix if self.matrix is not None else bundled_matrix()
            q = matrix_pose(arm, self.state.config)
        else:
            q = config_pose(self.state.frf, self.state.config)
        if q is not None:
            self.scene.show(q)

    def _draw_data(self) -> None:
        frf, state = self.state.frf, self.state
        # <code>, not backticks: inside a code span the escaped name would show its references
        names = ", ".join(f"<code>{literal(n)}</code>" for n in state.names)
        if state.settings[state.joint].closed:
            source = self.matrix.source if self.matrix is not None else bundled_matrix().source
            self.data_md.content = (
                f"**Effective plant** of joint {state.joint} on {literal(source)}, other joints closed · "
                f"{len(state.names)} configurations: {names} · its own FRF {literal(frf.source or 'data')} not used"
            )
            return
        measured = " · designed as measured" if state.matrix_names else ""
        self.data_md.content = (
            f"**{literal(frf.source or 'FRF data')}** · joint {state.joint} · {len(state.names)} configurations: {names}{measured}"
        )

    @guarded("Upload FRF CSV")
    def _on_upload(self, _event: Any) -> None:
        file = self.upload_btn.value
        if is_matrix_csv(file.content):
            self._on_matrix_upload(file.name, file.content)
            return
        try:
            frf = export.read_frf_upload(file.name, file.content)
            joint = export.upload_joint(frf, list(range(1, N_JOINTS + 1)), fallback=self.state.joint)
        except ValueError as exc:
            self.notify_error(f"Upload refused: {file.name}", f"{exc}. The previous data stays active.")
            return
        self.state.replace_data(joint, frf)
        self.notify("FRF data loaded", f"'{file.name}': {len(frf.names)} configurations for joint {joint}")
        self._after_data_change()

    def _on_matrix_upload(self, name: str, content: bytes) -> None:
        """An FRF matrix CSV becomes the tab's matrix data for the whole-arm check."""
        try:
            matrix = read_matrix_upload(name, content)
        except ValueError as exc:
            self.notify_error(f"Upload refused: {name}", f"{exc}. The previous matrix data stays active.")
            return
        self.matrix = matrix
        self.state.set_matrix_names(matrix.names)
        self.notify("FRF matrix data loaded", f"'{name}': {len(matrix.configs)} configurations of the 7 x 7 matrix; "
                    "the whole-arm check and the designs with the other joints closed use it")
        # a joint designed with the other joints closed is redesigned on the new matrix data
        # (_after_data_change asks for both the design and the check)
        self._after_data_change()


def config_pose(frf: Any, name: str) -> np.ndarray | None:
    """The 7 joint angles (rad) a configuration was measured in, when the data says so
    (:func:`fjrtune.robot.configurations.pose`, the one pose parser); None when it does not, or
    when its ``pose.<name>`` entry is no pose of the arm (the 3D view then keeps its pose)."""
    try:
        return configurations.pose(frf, name)
    except ValueError:
        return None

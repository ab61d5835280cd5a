"""A tab's data: the joint and configuration shown, "other joints closed", and FRF uploads.

An upload is either one joint's FRF (it becomes that joint's data, designed as measured from the
margins alone) or the arm's FRF matrix (the tab's matrix data for the whole-arm check and the
effective plants). Refused files leave the previous data active and say why: in a notification
and in the Data panel until the next upload, and viser's own "File uploaded successfully" notice
of that file is taken down.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from viser._messages import FileTransferStartUpload, RemoveNotificationMessage  # viser's upload notice, by its id

from fjrtune.robot import configurations
from fjrtune.robot.params import N_JOINTS

from . import export
from .coupled import bundled_matrix, is_matrix_csv, read_matrix_upload
from .effective import matrix_pose
from .gui_notify import guarded
from .markup import literal


# The id viser's upload button gives the notification it shows for a file ("Uploading <file>",
# then "File uploaded successfully."): the page's client makes it from the transfer's uuid.
UPLOAD_NOTICE_PREFIX = "upload-"


def refusal(name: str, exc: BaseException | str, kept: str) -> tuple[str, str]:
    """The title and text (plain) saying that upload ``name`` was refused and ``kept`` stays."""
    return f"Upload refused: {name}", f"{exc}. The previous {kept} stays active."


def refusal_markdown(refused: tuple[str, str] | None) -> str:
    """The Data panel's lines for the last refused upload (empty for none), names escaped."""
    if refused is None:
        return ""
    title, text = refused
    return f"\n\n<span style='color:#b00020'>**{literal(title)}**: {literal(text)}</span>"


class DataMixin:
    """The data selectors and uploads of a :class:`~fjrtune.app.dashboard.ClientSession`."""

    refused: tuple[str, str] | None = None  # the last upload's refusal (title, text), until the next upload
    _upload_notice: str | None = None  # the id of viser's notification for the file being uploaded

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
        self._show_as_held()

    def _show_as_held(self) -> None:
        """After a request that changes the data designed on (other joints closed, the schedule):
        the controls that choose it as the server holds them now (the old ones when the request was
        refused), the tab's configurations, the data plots and the pose."""
        self._loading = True
        try:
            s = self.state.settings[self.state.joint]
            self.schedule_dd.value, self.closed_cb.value, self.method.value = s.schedule, s.closed, s.method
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
                + refusal_markdown(self.refused)
            )
            return
        measured = " · designed as measured" if state.matrix_names else ""
        self.data_md.content = (
            f"**{literal(frf.source or 'FRF data')}** · joint {state.joint} · {len(state.names)} configurations: {names}{measured}"
            + refusal_markdown(self.refused)
        )

    def _watch_upload_notices(self) -> None:
        """Learn the id of viser's notification for each file the page uploads (it is made from
        the transfer's uuid, which the upload callback does not get): a refusal takes it down."""
        self.client._websock_connection.register_handler(FileTransferStartUpload, self._upload_started)

    def _upload_started(self, _client_id: int, message: FileTransferStartUpload) -> None:
        # viser's event loop, before the file's parts (and so before the upload callback)
        if message.source_component_uuid == self.upload_btn._impl.uuid:
            self._upload_notice = UPLOAD_NOTICE_PREFIX + message.transfer_uuid

    def _refuse_upload(self, name: str, exc: BaseException | str, kept: str) -> None:
        """Say that upload ``name`` was refused and ``kept`` stays: viser's "uploaded successfully"
        notice taken down, a red notification, and the reason in the Data panel until the next upload."""
        notice, self._upload_notice = self._upload_notice, None
        if notice is not None:
            # the page hides it at once; viser's own update of it ("uploaded successfully") coming
            # later finds no notice of that id and does nothing (mantine's update)
            self.client._websock_connection.queue_message(RemoveNotificationMessage(notice))
        self.refused = refusal(name, exc, kept)
        self.notify_error(*self.refused)
        self._draw_data()

    @guarded("Upload FRF CSV")
    def _on_upload(self, _event: Any) -> None:
        file = self.upload_btn.value
        self.refused = None  # the next upload: the last refusal goes (a new one is said again)
        if self.load_saved_file(file.name, file.content):  # a saved tuning or gains file (JSON): gui_export
            self._draw_data()
            return
        if is_matrix_csv(file.content):
            self._on_matrix_upload(file.name, file.content)
            return
        try:
            frf = export.read_frf_upload(file.name, file.content)
            joint = export.upload_joint(frf, list(range(1, N_JOINTS + 1)), fallback=self.state.joint)
        except ValueError as exc:
            self._refuse_upload(file.name, exc, "data")
            return
        self._upload_notice = None
        self.state.replace_data(joint, frf)
        self.notify("FRF data loaded", f"'{file.name}': {len(frf.names)} configurations for joint {joint}; "
                                       "spec: the margins alone")
        self._after_data_change()

    def _on_matrix_upload(self, name: str, content: bytes) -> None:
        """An FRF matrix CSV becomes the tab's matrix data for the whole-arm check."""
        try:
            matrix = read_matrix_upload(name, content)
        except ValueError as exc:
            self._refuse_upload(name, exc, "matrix data")
            return
        self.refused = self._upload_notice = None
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

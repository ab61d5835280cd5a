"""A tab's files: the downloads for a drive and the saved tuning files it writes and loads.

The joint's gains, all joints' gains and the C header export the set on the tab's screen, the one
its whole-arm line checked (:func:`.export.checked_set`), without designing anything: a thread of
their own waits (off viser's callbacks) for the design and the check still running, then sends
the file through the tab's UI layer. ``Save tuning`` writes the joint's data, settings and design
as one file (:mod:`.tuning_file`). Uploaded through the Data folder's button (one file input on
the page), such a file shows its design on its data again, and a gains file shows its spec and
controller on the current joint (:meth:`ExportMixin.load_saved_file`). A refused file leaves the
tab as it was and says why.
"""

from __future__ import annotations

import dataclasses
import threading
from typing import Any, Callable

import viser

from fjrtune.robot.params import N_JOINTS
from fjrtune.solver.design import frf_digest
from fjrtune.solver.gains import read_gains_bytes

from . import design_service, export, tuning_file
from .coupled import defaults_ready
from .design_service import DesignOutcome, DesignRequest
from .gui_notify import guarded
from .gui_render import render_design

# How long an export waits for the design and the whole-arm check on screen to finish.
EXPORT_WAIT_S = 120.0
# How long the check of the designs on screen may take to be asked for once both workers are idle
# (the design's end asks for it through the UI layer).
_CHECK_START_S = 3.0
# What a refused tuning or gains file leaves as it was (the refusal says it stays).
KEPT = "data, settings and design"


class ExportMixin:
    """The Export folder of a :class:`~fjrtune.app.dashboard.ClientSession`."""

    def _build_tuning_buttons(self) -> None:
        """The Save tuning button (in the Export folder), bound here. Saved files come back through
        the Data folder's upload button (:meth:`load_saved_file`): one file input on the page."""
        self.save_tuning = self.gui.add_button(
            "Save tuning", icon=viser.Icon.DEVICE_FLOPPY,
            hint="this joint's data, settings and design as one fjrtune.tuning/1 JSON file; load it again with Upload")
        self.save_tuning.on_click(self._on_save_tuning)

    def load_saved_file(self, name: str, content: bytes) -> bool:
        """Load an uploaded JSON file: a saved tuning file into the tab, a gains file (or set) onto
        the current joint. False (nothing done) when ``content`` is no JSON, e.g. an FRF CSV.

        A refused file is reported and leaves the tab as it was.
        """
        if not tuning_file.is_json(content):
            return False
        try:
            kind = tuning_file.json_kind(content, name)
        except ValueError as exc:
            self._refuse_upload(name, exc, KEPT)
            return True
        if kind == "tuning":
            self._on_load_tuning(name, content)
        else:
            self._on_load_gains(name, content)
        return True

    def _current_outcome(self) -> DesignOutcome:
        outcome = self.state.outcome
        if outcome is None:
            raise ValueError(f"joint {self.state.joint} has no design yet; wait for the first design to finish")
        return outcome

    @guarded("Download gains")
    def _on_download_gains(self, _event: Any) -> None:
        self.worker.wait_idle(timeout=EXPORT_WAIT_S)  # the design of the values on the page, not the one before
        outcome = self._current_outcome()
        name = f"gains_joint{outcome.request.joint}.json"
        self.client.send_file_download(name, export.gains_json(export.outcome_gains(outcome)), save_immediately=True)

    def checked_set(self) -> export.CheckedSet:
        """The set on screen and its whole-arm verdict, once the design and check running are done.

        Raises
        ------
        ValueError
            When the check of the designs on screen does not come (it failed, or takes longer than
            ``EXPORT_WAIT_S``), or no joint has a design.
        """
        waited = 0.0
        idle_since = None
        while True:
            self.worker.wait_idle(timeout=EXPORT_WAIT_S)
            self.coupled_worker.wait_idle(timeout=EXPORT_WAIT_S)
            state = self.state
            datasets = dict(state.datasets)
            # the designs request_coupled checks: the last good design of each joint's current data
            outcomes = {j: o for j, o in dict(state.outcomes).items() if datasets.get(j) is o.request.frf}
            verdict = self.coupled
            if verdict is None and self.coupled_note is not None:  # no matrix data: the designs alone
                return export.checked_set(outcomes, None, {})
            if verdict is not None and verdict.request.matrix is self.matrix:
                method = verdict.request.method
                defaults = {}
                if defaults_ready(method):
                    from fjrtune.robot.controllers import design_arm

                    defaults = design_arm(method).designs
                try:
                    return export.checked_set(outcomes, verdict, defaults)
                except ValueError:
                    pass
            if self.worker.busy or self.coupled_worker.busy:
                idle_since = None
            elif idle_since is None:
                idle_since = waited
            elif waited - idle_since > _CHECK_START_S:
                raise ValueError("the whole-arm check of the designs on screen did not run or failed (see the whole-arm "
                                 "line); change a setting to design and check again, then export")
            if waited > EXPORT_WAIT_S or self.closing.wait(0.1):
                raise ValueError(f"the designs on screen were not checked within {EXPORT_WAIT_S:g} s; try again")
            waited += 0.1

    @guarded("Download all joints")
    def _on_download_all(self, _event: Any) -> None:
        self._export_all("gains_all_joints.json", lambda cs: export.gains_set_json(cs.gains, cs.coupled))

    @guarded("Download C header")
    def _on_download_header(self, _event: Any) -> None:
        # a scheduled joint's drive schedule is in the set beside its fixed biquads (export._drive_of)
        self._export_all("fjrtune_gains.h", lambda cs: export.c_header(cs.drive, cs.coupled_line).encode("utf-8"))

    def _export_all(self, filename: str, render: Callable[[export.CheckedSet], bytes]) -> None:
        """Wait for the set on screen off the callback thread, then send the file."""
        ui, client = self.ui, self.client

        def job() -> None:
            note = ui.call(lambda: client.add_notification("Export", f"preparing {filename}…", loading=True, with_close_button=False))
            try:
                checked = self.checked_set()
                content = render(checked)
                ui.call(lambda: client.send_file_download(filename, content, save_immediately=True))
                left = [j for j in self.state.joints if j not in checked.gains]
                if left:
                    ui.call(self.notify, "Export", f"{filename}: joint(s) {', '.join(map(str, left))} have no design in this "
                            "tab and no matrix data closes them: not in the file")
            except Exception as exc:  # noqa: BLE001 - shown to the user
                ui.call(self.notify_error, f"Export of {filename} failed", exc)
            finally:
                if note is not None:
                    ui.call(note.remove)

        threading.Thread(target=job, name=f"fjrtune-export-{client.client_id}", daemon=True).start()

    # --- saved tuning files ----------------------------------------------------------------------

    @guarded("Save tuning")
    def _on_save_tuning(self, _event: Any) -> None:
        self.worker.wait_idle(timeout=EXPORT_WAIT_S)
        outcome = self._current_outcome()
        req = outcome.request
        content = tuning_file.tuning_json(req.joint, self.state.config, req.settings, req.frf, export.outcome_gains(outcome))
        self.client.send_file_download(f"tuning_joint{req.joint}.json", content, save_immediately=True)

    @guarded("Load tuning")
    def _on_load_tuning(self, name: str, content: bytes) -> None:
        try:
            loaded = tuning_file.read_tuning(content, name)
            if loaded.joint not in self.state.joints and loaded.joint not in range(1, N_JOINTS + 1):
                raise ValueError(f"tuning file '{name}' is for joint {loaded.joint}, which this robot does not have "
                                 f"(joints {', '.join(map(str, self.state.joints))})")
        except ValueError as exc:
            self._refuse_upload(name, exc, KEPT)
            return
        settings = loaded.settings
        note = ""
        if settings.closed and self.state.matrix_names is None:
            settings = dataclasses.replace(settings, closed=False)
            note = "; no matrix data here, so it is shown on the joint's own FRF"
        frf = loaded.frf
        held = self.state.datasets.get(loaded.joint)
        if held is not None and frf_digest(held) == frf_digest(frf):
            # the tab's own data (the bundled arm's, say): kept, with what it is (bundled, cached designs)
            frf = held
        request = DesignRequest(loaded.joint, frf, settings)
        self._load_design(request, loaded.gains, loaded.config, name,
                          f"'{name}': joint {loaded.joint}, its data, settings and design{note}")

    @guarded("Load gains")
    def _on_load_gains(self, name: str, content: bytes) -> None:
        joint = self.state.joint
        try:
            found = read_gains_bytes(content, name)
            gains = found.get(joint) if joint in found else found.get(None) if len(found) == 1 else None
            if gains is None:
                have = ", ".join(str(j) for j in found if j is not None) or "none"
                raise ValueError(f"gains file '{name}' is for joint(s) {have}, not joint {joint} shown here; "
                                 f"select joint {have.split(',')[0]} first, or load the file of joint {joint}")
            settings = tuning_file.gains_settings(gains, self.state.settings[joint], f"gains file '{name}'")
        except ValueError as exc:
            self._refuse_upload(name, exc, KEPT)
            return
        request = DesignRequest(joint, self.state.datasets[joint], settings)
        self._load_design(request, gains, self.state.config, name,
                          f"'{name}': its spec and controller on joint {joint}'s data")

    def _load_design(self, request: DesignRequest, gains: Any, config: str, name: str, message: str) -> None:
        """Analyse the saved controller on the request's design data off the callback thread (the
        effective plant may wait for the other joints' defaults), then show it."""
        ui = self.ui

        def job() -> None:
            try:
                closed = self._closed_request(request)
                data = design_service.design_data(closed, cancel=self.closing)
                floor = design_service.zero_floor_hz(request.frf, request.settings)
                where = f"'{name}'"
                if request.settings.schedule != "off":
                    # the page's schedule plots need the whole scheduled design (its per-configuration
                    # analyses and zetas), which the file does not hold: designed again from its settings
                    try:
                        outcome = design_service.run_design(request, cancel=self.closing)
                    except ValueError as exc:
                        raise ValueError(f"{where}: its {request.settings.schedule} schedule: {exc}") from None
                    outcome = dataclasses.replace(outcome, choice=f"loaded from {name}, its schedule designed again")
                else:
                    try:
                        design = tuning_file.loaded_design(gains, data if data is not None else request.frf, request.settings,
                                                           floor, f"loaded from {name}")
                    except ValueError as exc:
                        raise ValueError(f"{where}: {exc}") from None
                    outcome = DesignOutcome(request, design, design_frf=data, choice=f"loaded from {name}, not redesigned")
                view = render_design(outcome)
            except ValueError as exc:  # the tab is unchanged
                ui.call(self._refuse_upload, name, exc, KEPT)
                return
            except Exception as exc:  # noqa: BLE001 - shown to the user; the tab is unchanged
                ui.call(self.notify_error, f"Upload refused: {name}", exc)
                return
            ui.call(self._show_loaded, outcome, view, config, message)

        threading.Thread(target=job, name=f"fjrtune-load-{self.client.client_id}", daemon=True).start()

    @guarded("Load")
    def _show_loaded(self, outcome: DesignOutcome, view: Any, config: str, message: str) -> None:
        """The UI layer's side of a load: the data, settings and design become the tab's, as one change."""
        if self._closed:
            return
        req, state = outcome.request, self.state
        self.worker.withdraw()  # a design still running is of the settings before the load
        if state.datasets.get(req.joint) is not req.frf:
            state.replace_data(req.joint, req.frf)
        else:
            state.select_joint(req.joint)
        state.update_settings(req.settings)
        if config in state.names:
            state.select_config(config)
        self._loading = True
        try:
            self.joint_dd.options = [str(j) for j in state.joints]
            self.joint_dd.value = str(state.joint)
            self.config_dd.options = state.names
            self.config_dd.value = state.config
            self.closed_cb.disabled = state.matrix_names is None or state.joint not in range(1, N_JOINTS + 1)
        finally:
            self._loading = False
        self._load_controls(req.settings)
        self.refused = None  # the Data panel's last refusal goes with the next upload that is taken
        self._draw_data()
        self._show_pose()
        self._design_done(outcome, view, True)  # drawn as a finished design; the whole-arm check follows
        self.notify("Loaded", message)

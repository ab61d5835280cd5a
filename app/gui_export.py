"""A tab's downloads: the joint's gains, all joints' gains, the C header for the drive.

The all-joints files design what is missing in a thread of their own (not a viser callback); the
files and the progress notes go to the page through the tab's UI layer.
"""

from __future__ import annotations

import dataclasses
import threading
from typing import Any, Callable

from . import design_service, export
from .design_service import DesignOutcome, DesignRequest
from .gui_notify import guarded


class ExportMixin:
    """The Export folder of a :class:`~fjrtune.app.dashboard.ClientSession`."""

    def _current_outcome(self) -> DesignOutcome:
        outcome = self.state.outcome
        if outcome is None:
            raise ValueError(f"joint {self.state.joint} has no design yet; wait for the first design to finish")
        return outcome

    @guarded("Download gains")
    def _on_download_gains(self, _event: Any) -> None:
        self.worker.wait_idle(timeout=120.0)  # the design of the values on the page, not the one before
        outcome = self._current_outcome()
        name = f"gains_joint{outcome.request.joint}.json"
        self.client.send_file_download(name, export.gains_json(outcome.gains()), save_immediately=True)

    def all_outcomes(self, progress: Callable[[str], None] | None = None) -> dict[int, DesignOutcome]:
        """A design for every joint with its current settings (designs the missing ones here)."""
        out = {}
        for joint in self.state.joints:
            current = self.state.outcomes.get(joint)
            req = self.state.request(joint)
            if current is not None and current.request.frf is req.frf and current.request.settings == req.settings:
                out[joint] = current
                continue
            if progress is not None:
                progress(f"designing joint {joint}…")
            base = dataclasses.replace(req.settings, compare=False)
            # with the other joints closed as the tab has them (its designs, else the defaults)
            one = self._closed_request(DesignRequest(joint, req.frf, base))
            out[joint] = design_service.run_design(one, cancel=self.closing)
        return out

    @guarded("Download all joints")
    def _on_download_all(self, _event: Any) -> None:
        self._export_all("gains_all_joints.json", lambda outs: export.gains_set_json({j: o.gains() for j, o in outs.items()}))

    @guarded("Download C header")
    def _on_download_header(self, _event: Any) -> None:
        def header(outs: dict[int, DesignOutcome]) -> bytes:
            ctrls = {j: o.design.discrete for j, o in outs.items()}
            sources = ", ".join(f"joint {j}: {o.request.frf.source} ({o.request.settings.method})" for j, o in outs.items())
            return export.c_header(ctrls, source=sources).encode("utf-8")

        self._export_all("fjrtune_gains.h", header)

    def _export_all(self, filename: str, render: Callable[[dict[int, DesignOutcome]], bytes]) -> None:
        """Design what is missing off the callback thread, then send the file."""
        ui, client = self.ui, self.client

        def job() -> None:
            note = ui.call(lambda: client.add_notification("Export", f"preparing {filename}…", loading=True, with_close_button=False))
            try:
                outs = self.all_outcomes(lambda text: ui.call(setattr, note, "body", f"{filename}: {text}"))
                content = render(outs)
                ui.call(lambda: client.send_file_download(filename, content, save_immediately=True))
            except Exception as exc:  # noqa: BLE001 - shown to the user
                ui.call(self.notify_error, f"Export of {filename} failed", exc)
            finally:
                if note is not None:
                    ui.call(note.remove)

        threading.Thread(target=job, name=f"fjrtune-export-{client.client_id}", daemon=True).start()

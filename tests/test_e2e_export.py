"""End-to-end: saved tuning files, gains files loaded back, and the exports of what is on screen.

The dashboard runs in this process (``--no-robot``) and real headless Chromium uses it like a
user (issue 20: item 5 and the saved tuning files). Waits are for elements and server states,
never fixed times; sliders move by clicks on their track (the helpers in e2e.py, the fixtures in conftest.py).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("playwright.sync_api")

from playwright.sync_api import expect  # noqa: E402

from e2e import (clear_notifications, click_slider, js_number, needs_chromium, slider, upload,  # noqa: E402 - the browser tests' helpers
                 wait_until)

pytestmark = needs_chromium


def download(pg, button: str, path: Path) -> Path:
    with pg.expect_download(timeout=120_000) as info:
        pg.get_by_role("button", name=button).click()
    info.value.save_as(path)
    return path


def idle(session) -> bool:
    return not session.worker.busy and session.state.outcome is not None


def test_save_move_a_slider_load_and_the_saved_tuning_is_back(page, tmp_path):
    session = page.session
    joint = session.state.joint
    wait_until(lambda: idle(session), 180, "the first design")
    saved = session.state.outcome
    saved_gm = float(session.gm.value)
    doc = json.loads(download(page, "Save tuning", tmp_path / "tuning.json").read_text(encoding="utf-8"))
    assert doc["format"] == "fjrtune.tuning/1" and doc["joint"] == joint
    assert doc["settings"]["gm"] == pytest.approx(saved_gm) and "freq_hz" in doc["frf"]["csv"]

    moved = 2.4 if abs(saved_gm - 2.4) > 0.1 else 2.0
    click_slider(page, "g_m", moved)
    wait_until(lambda: idle(session) and session.state.outcome.request.settings.gm == pytest.approx(moved), 300,
               f"the design for g_m = {moved}")
    expect(slider(page, "g_m")[0]).to_have_attribute("aria-valuenow", js_number(moved), timeout=20_000)

    upload(page, "tuning.json", (tmp_path / "tuning.json").read_bytes(), "application/json")
    # the page shows the saved value again, and the server the saved design (not a redesign)
    expect(slider(page, "g_m")[0]).to_have_attribute("aria-valuenow", js_number(saved_gm), timeout=120_000)
    wait_until(lambda: session.state.outcome.choice.startswith("loaded from tuning.json"), 120, "the loaded design")
    loaded = session.state.outcome
    assert loaded.request.settings == saved.request.settings
    np.testing.assert_array_equal(loaded.design.discrete.num, saved.design.discrete.num)
    np.testing.assert_allclose(loaded.design.zeta_rad_s, saved.design.zeta_rad_s, rtol=1e-9)
    assert session.gm.value == pytest.approx(saved_gm)


def test_a_gains_file_for_another_joint_or_a_foreign_file_is_refused_and_the_tab_stays(page):
    from fjrtune.app import export

    session = page.session
    wait_until(lambda: idle(session), 300, "the tab to be idle")
    before = session.state.outcome
    joint = session.state.joint
    other = next(j for j in session.state.joints if j != joint)
    gains = export.outcome_gains(before)
    content = export.gains_json(dataclasses.replace(gains, frf={**gains.frf, "joint": other}))
    upload(page, "other_joint.json", content, "application/json")
    expect(page.get_by_text(f"is for joint(s) {other}, not joint {joint} shown here").first).to_be_visible(timeout=30_000)
    upload(page, "foreign.json", b'{"format": "someone-else/1"}', "application/json")
    expect(page.get_by_text("is JSON but neither a saved tuning file").first).to_be_visible(timeout=30_000)
    assert session.state.outcome is before and session.state.joint == joint


def test_an_exported_gains_file_loads_its_spec_and_controller_onto_the_joint(page, tmp_path):
    session = page.session
    wait_until(lambda: idle(session), 300, "the tab to be idle")
    exported = session.state.outcome
    gm = float(session.gm.value)
    path = download(page, "Download gains", tmp_path / "gains.json")
    moved = 2.4 if abs(gm - 2.4) > 0.1 else 2.0
    click_slider(page, "g_m", moved)
    wait_until(lambda: idle(session) and session.state.outcome.request.settings.gm == pytest.approx(moved), 300,
               f"the design for g_m = {moved}")
    upload(page, "gains.json", path.read_bytes(), "application/json")
    expect(slider(page, "g_m")[0]).to_have_attribute("aria-valuenow", js_number(gm), timeout=120_000)
    wait_until(lambda: session.state.outcome.choice.startswith("loaded from gains.json"), 120, "the loaded gains")
    loaded = session.state.outcome
    assert loaded.request.settings.spec() == exported.request.settings.spec()
    np.testing.assert_array_equal(loaded.design.discrete.den, exported.design.discrete.den)
    np.testing.assert_allclose(loaded.design.zeta_rad_s, exported.design.zeta_rad_s, rtol=1e-9)


def test_download_all_joints_and_the_header_are_the_designs_and_verdict_on_screen(page, tmp_path):
    session = page.session
    wait_until(lambda: idle(session) and session.coupled is not None and not session.coupled_worker.busy, 300,
               "the whole-arm verdict of the designs on screen")
    joint = session.state.joint
    shown = session.state.outcome
    verdict = session.coupled
    doc = json.loads(download(page, "Download all joints", tmp_path / "all.json").read_text(encoding="utf-8"))
    assert sorted(doc["joints"], key=int) == [str(j) for j in range(1, 8)]
    mine = doc["joints"][str(joint)]
    # what is on screen, not a redesign: the same coefficients and zeta, and the verdict shown
    assert mine["discrete"]["num"] == [float(v) for v in shown.design.discrete.num]
    assert mine["achieved"]["zeta_rad_s"] == shown.design.zeta_rad_s
    assert (mine["signals"]["e"], mine["signals"]["u"]) == ("rad", "Nm")
    assert doc["coupled"]["stable"] == verdict.stable and doc["coupled"]["source"] == verdict.matrix.source
    assert session.state.outcome is shown  # nothing was designed for the export
    header = download(page, "Download C header", tmp_path / "fjrtune_gains.h").read_text(encoding="utf-8")
    assert "Signs: e = r - y" in header and f"Joint {joint}: u [Nm] = C(z) e [rad]." in header
    line = next(x for x in header.splitlines() if x.startswith(" * Design:") and "in the dashboard" in x)
    if shown.design_frf is not None:  # designed with the other joints closed: it says so
        assert "effective plant" in line and "other joints closed" in line
    assert " * Checked: whole arm " in header


# The whole-arm line under the status (the Coupled tab repeats it inside #fjrtune-coupled).
STATUS_LINE = "xpath=//p[contains(., 'Whole arm:') and not(ancestor::*[@id='fjrtune-coupled'])]"


def test_a_scheduled_joint_is_checked_and_exported_with_its_schedule_frozen_at_each_configuration(page, tmp_path):
    # issue 21, item 4; last in this file: the tab's joint keeps its schedule
    session = page.session
    joint = session.state.joint
    wait_until(lambda: idle(session), 300, "the tab to be idle")
    clear_notifications(page)  # they may sit over the folders
    page.locator(f"[id='{session.schedule_dd._impl.uuid}']").click()
    page.get_by_role("option", name="affine", exact=True).click()
    wait_until(lambda: idle(session) and session.state.outcome.request.settings.schedule == "affine"
               and session.state.outcome.final, 300, "the affine scheduled design")
    outcome = session.state.outcome
    assert outcome.schedule is not None, outcome.scheduled.result.diagnosis
    verdict = wait_until(lambda: session.coupled if session.coupled is not None and not session.coupled_worker.busy
                         and session.coupled.request.schedules.get(joint) is outcome.scheduled else None, 300,
                         "the whole-arm verdict of the schedule")
    assert verdict.controllers[joint] is outcome.scheduled.discrete and verdict.schedules[joint].frozen
    expect(page.locator(STATUS_LINE)).to_contain_text(f"joint {joint}: schedule frozen at each configuration's theta",
                                                       timeout=30_000)
    doc = json.loads(download(page, "Download all joints", tmp_path / "all.json").read_text(encoding="utf-8"))
    mine = doc["joints"][str(joint)]
    assert mine["scheduled"]["discrete"]["num"] == [[float(v) for v in t] for t in outcome.scheduled.discrete.num]
    checked = doc["coupled"]["scheduled"][str(joint)]
    assert checked["checked"] == "schedule frozen at each configuration's theta"
    assert sorted(checked["theta"]) == sorted(verdict.matrix.names)
    assert doc["coupled"]["stable"] == verdict.stable

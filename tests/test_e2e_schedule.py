"""End-to-end: the schedule control (issue 21, item 3) in real headless Chromium.

The dashboard runs in this process (``--no-robot``); the tab picks "affine" in the Controller
folder's schedule dropdown on a bundled joint, waits for the design, and reads the Schedule tab's
table and plot off the page; then data without a theta column is refused a schedule. Waits are
for elements and server states, never fixed times (the helpers in e2e.py, the fixtures in conftest.py).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

pytest.importorskip("playwright.sync_api")

from playwright.sync_api import expect  # noqa: E402

from e2e import clear_notifications, needs_chromium, shown_traces, small_upload, table_text, upload, wait_until  # noqa: E402

pytestmark = needs_chromium


def choose(page, handle, option: str) -> None:
    """Pick ``option`` in the dropdown ``handle`` as a user does: open it, click the option."""
    clear_notifications(page)  # they may sit over the folders
    page.locator(f"[id='{handle._impl.uuid}']").click()
    page.get_by_role("option", name=option, exact=True).click()


def idle(session) -> bool:
    return not session.worker.busy and session.state.outcome is not None


def test_an_affine_schedule_shows_each_configuration_s_zeta_the_schedule_plot_and_exports_it(page, tmp_path, monkeypatch):
    from fjrtune.app import design_service
    from fjrtune.solver import scheduled_design
    from fjrtune.solver.scheduled_design import design_scheduled

    session = page.session
    joint = session.state.joint
    wait_until(lambda: idle(session), 300, "the first design")
    assert session.state.settings[joint].closed  # the bundled joints start on their effective plant
    choose(page, session.schedule_dd, "affine")
    # a schedule is designed on the joint's own FRF: the control turns "other joints closed" off and
    # says so (in a note that goes by itself, so looked for before the design's seconds)
    expect(page.get_by_text("'other joints closed' off").first).to_be_visible(timeout=30_000)
    wait_until(lambda: idle(session) and session.state.outcome.request.settings.schedule == "affine"
               and session.state.outcome.final, 300, "the affine scheduled design")
    outcome = session.state.outcome
    settings = outcome.request.settings
    assert not settings.closed and not session.closed_cb.value
    assert outcome.schedule is not None, outcome.scheduled.result.diagnosis

    # the reference: the solver's scheduled design run directly on the tab's data and settings, from
    # the tab's own fixed design (a second multi-start may end elsewhere: which start wins depends
    # on the machine's load); the schedule's descent from a given fixed design is deterministic
    frf = session.state.datasets[joint]
    options = settings.options("fjrtune", design_service.zero_floor_hz(frf, settings))
    assert outcome.design.options == options  # the tab asked the solver for these options

    def same_fixed(data, opts, cancel=None):
        assert data is frf and opts == options
        return outcome.design

    with monkeypatch.context() as patch:  # only for this call: the tab designs in this process too
        patch.setattr(scheduled_design, "design", same_fixed)
        direct = design_scheduled(frf, options, 1)
    page.get_by_role("tab", name="Schedule").click()
    cells = page.locator("#fjrtune-schedule .fjrtune-zeta-scheduled")
    expect(cells).to_have_count(len(frf.configs), timeout=60_000)
    shown = [float(v) for v in cells.evaluate_all("els => els.map(e => e.dataset.zeta)")]
    np.testing.assert_allclose(shown, direct.result.zetas, rtol=1e-9)
    fixed = [float(v) for v in page.locator("#fjrtune-schedule .fjrtune-zeta-fixed").evaluate_all("els => els.map(e => e.dataset.zeta)")]
    np.testing.assert_allclose(fixed, direct.result.fixed_zetas, rtol=1e-9)
    lo, hi = direct.result.controller.theta_range
    expect(page.locator("#fjrtune-schedule .fjrtune-theta-lo")).to_have_text(f"{lo:.4g}")
    expect(page.locator("#fjrtune-schedule .fjrtune-theta-hi")).to_have_text(f"{hi:.4g}")

    # the Schedule plot has |C| curves over the verified range and the configurations marked at their theta
    traces = shown_traces(page, "Schedule")
    curves = [t for t in traces if t["name"].startswith("|C| at")]
    marks = [t for t in traces if t["name"] == "measured configurations"]
    assert curves and len(marks) == len(curves)  # one set of marks per frequency
    for t, m in zip(curves, marks):
        assert len(t["y"]) > 10 and np.all(np.isfinite(t["y"]))
        assert t["x"][0] == pytest.approx(lo, rel=1e-9) and t["x"][-1] == pytest.approx(hi, rel=1e-9)
        np.testing.assert_allclose(sorted(m["x"]), sorted(c.theta for c in frf.configs), rtol=1e-12)
        assert np.all(np.isfinite(m["y"]))

    # the Margins tab's rows are the configurations with their own frozen controllers
    text = table_text(page)
    assert "frozen controller" in text and all(name in text for name in frf.names)

    # Download gains: the scheduled block and each configuration's zeta
    with page.expect_download(timeout=120_000) as info:
        page.get_by_role("button", name="Download gains").click()
    path = tmp_path / "gains.json"
    info.value.save_as(path)
    doc = json.loads(path.read_text(encoding="utf-8"))
    assert doc["scheduled"]["degree"] == 1 and doc["scheduled"]["theta_range"] == pytest.approx([lo, hi], rel=1e-12)
    np.testing.assert_allclose([c["zeta_rad_s"] for c in doc["achieved"]["configs"]], direct.result.zetas, rtol=1e-9)

    # Download C header: the joint's drive schedule beside its fixed biquads (the header export's
    # own tests check what it writes for a schedule; here: that the page's export hands it over)
    with page.expect_download(timeout=180_000) as info:
        page.get_by_role("button", name="Download C header").click()
    header = tmp_path / "fjrtune_gains.h"
    info.value.save_as(header)
    text = header.read_text(encoding="utf-8")
    assert f"Joint {joint}, gain-scheduled on theta" in text
    assert text.count("gain-scheduled on theta") == 1  # the other joints are fixed designs

    # Save tuning keeps the schedule; loading the file designs the schedule again from its settings
    with page.expect_download(timeout=120_000) as info:
        page.get_by_role("button", name="Save tuning").click()
    saved = tmp_path / "tuning.json"
    info.value.save_as(saved)
    assert json.loads(saved.read_text(encoding="utf-8"))["settings"]["schedule"] == "affine"
    upload(page, "tuning.json", saved.read_bytes(), "application/json")
    wait_until(lambda: session.state.outcome.choice.startswith("loaded from tuning.json, its schedule designed again"), 300,
               "the loaded scheduled tuning")
    loaded = session.state.outcome
    assert loaded.request.settings == settings and loaded.schedule is not None
    # the same data object and settings: the tab's design again (the design cache's), not a new search
    np.testing.assert_allclose(loaded.scheduled.result.zetas, outcome.scheduled.result.zetas, rtol=1e-9)
    expect(page.locator(f"[id='{session.schedule_dd._impl.uuid}']")).to_have_value("affine", timeout=30_000)


def test_a_schedule_on_data_without_theta_is_refused_and_the_tab_stays(page):
    session = page.session
    joint = session.state.joint
    small = small_upload(joint)
    no_theta = dataclasses.replace(small, configs=tuple(dataclasses.replace(c, theta=None) for c in small.configs))
    assert "theta" not in no_theta.to_text()  # no theta column in the file uploaded
    upload(page, "no_theta.csv", no_theta.to_text().encode())
    wait_until(lambda: session.state.frf.source == "no_theta.csv" and idle(session)
               and session.state.outcome.request.frf is session.state.frf, 300, "the design of the uploaded data")
    assert session.state.settings[joint].schedule == "off"  # new data: the schedule off
    before = session.state.outcome
    choose(page, session.schedule_dd, "affine")
    expect(page.get_by_text("have no theta").first).to_be_visible(timeout=30_000)
    # the control is back at off, on the server and on the page, and the design is the one before
    expect(page.locator(f"[id='{session.schedule_dd._impl.uuid}']")).to_have_value("off", timeout=30_000)
    assert session.schedule_dd.value == "off" and session.state.settings[joint].schedule == "off"
    assert session.state.outcome is before and not session.worker.busy

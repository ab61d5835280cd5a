"""End-to-end, issue 20 item 6 and the time responses: the Drumming and Steps tabs in real headless Chromium.

The setting of tests/test_e2e_dashboard.py (the helpers of e2e.py; Debian's chromium driven by Playwright,
the server in this process on a free loopback port, real synthesis and simulation), one tab for
the module without the 3D arm (the preview runs without it, and software WebGL would redraw it on
every replay frame). The tests run in order: the empty state, one run, then an upload of the
user's own data. They wait for the element or the server state they check, never for a fixed time.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

playwright_sync = pytest.importorskip("playwright.sync_api")

from playwright.sync_api import expect  # noqa: E402
from e2e import click_slider, js_number, needs_chromium, notification, shown_traces, slider, upload, wait_until  # noqa: E402

from fjrtune.app.datasets import bundled_frf_paths  # noqa: E402
from fjrtune.solver.frf import FRFData  # noqa: E402

pytestmark = needs_chromium

# the plotly figures shown in the active tab
VISIBLE_PLOTS = "() => Array.from(document.querySelectorAll('.js-plotly-plot')).filter(gd => gd.offsetParent !== null)"


def test_before_a_run_the_tab_says_what_it_does_with_run_on_top_and_replay_disabled(page):
    # Issue 20, item 6: before a run an empty plot and a bare table; the Run button in a collapsed
    # folder at the bottom; Play and Download active before any run.
    page.get_by_role("tab", name="Drumming").click()
    intro = page.get_by_text("the simulated Panda plays its drumming task twice").first
    expect(intro).to_be_visible()
    run = page.get_by_role("button", name="Run drumming preview")
    expect(run).to_be_visible()  # no folder to open
    empty = page.get_by_text("No run yet.").first
    expect(empty).to_be_visible()
    assert run.bounding_box()["y"] < empty.bounding_box()["y"]  # Run above the (empty) results
    assert run.bounding_box()["y"] - intro.bounding_box()["y"] < 250  # right under the words at the top
    for name in ("Play", "Pause", "Download HTML replay"):
        expect(page.get_by_role("button", name=name, exact=True)).to_be_disabled()
    assert page.session.preview.time.disabled and page.session.preview.show.disabled
    assert page.evaluate(f"({VISIBLE_PLOTS})().length") == 0  # no empty axes
    assert page.locator("#fjrtune-rms table").count() == 0
    if os.environ.get("FJRTUNE_SCREENSHOT_DIR"):
        page.screenshot(path=str(Path(os.environ["FJRTUNE_SCREENSHOT_DIR"]) / "drumming_before_run.png"))


# The preview designs the arm's joints; cvxpy may warn "Solution may be inaccurate" on one of them
# (the solver then checks the result on the full grid itself). Not the dashboard's warning.
@pytest.mark.filterwarnings("ignore:Solution may be inaccurate:UserWarning")
def test_a_run_is_readable_marks_the_joint_says_which_is_better_and_has_a_cursor(page):
    session, preview = page.session, page.session.preview
    joint = session.state.joint
    page.get_by_role("tab", name="Drumming").click()
    page.get_by_role("button", name="Run drumming preview").click()
    wait_until(lambda: preview.result is not None, 400, "the drumming preview")
    for name in ("Play", "Pause", "Download HTML replay"):
        expect(page.get_by_role("button", name=name, exact=True)).to_be_enabled()
    # which result is better, in words, and the tab's joint named in the table
    verdict = page.locator("#fjrtune-drum-verdict")
    expect(verdict).to_contain_text("Arm RMS error (fjrtune vs heuristic)")
    assert any(w in verdict.inner_text() for w in ("tracks better", "Mixed", "about equally")), verdict.inner_text()
    expect(verdict).to_contain_text(f"Joint {joint} (designed in this tab)")
    expect(page.locator("#fjrtune-rms tbody tr")).to_have_count(7)
    expect(page.locator("#fjrtune-rms tbody tr").nth(joint - 1)).to_contain_text(f"{joint} (this tab)")
    # seven subplots with room each (the issue measured ~330 px for all seven) and no tick label
    # running into the next one's
    page.wait_for_function(f"() => ({VISIBLE_PLOTS})().some(gd => (gd._fullData || []).length === 14)", timeout=30_000)
    rows = page.evaluate(f"""() => {{
        const gd = ({VISIBLE_PLOTS})()[0];
        const lengths = [1, 2, 3, 4, 5, 6, 7].map(k => gd._fullLayout['yaxis' + (k === 1 ? '' : k)]._length);
        const boxes = Array.from(gd.querySelectorAll('.ytick text')).map(t => t.getBoundingClientRect())
            .filter(b => b.height > 0).sort((a, b) => a.top - b.top);
        const overlaps = boxes.slice(1).filter((b, i) => b.top < boxes[i].bottom - 0.5).length;
        const marks = (gd.layout.annotations || []).map(a => a.text);
        return {{lengths, overlaps, marks}};
    }}""")
    assert min(rows["lengths"]) >= 90, rows["lengths"]
    assert rows["overlaps"] == 0
    assert f"<b>joint {joint}: designed in this tab</b>" in rows["marks"]
    # the time cursor follows the replay slider
    t_end = preview.time.max
    expect(slider(page, "t [s]")[0]).to_have_attribute("aria-valuemax", js_number(t_end))
    click_slider(page, "t [s]", t_end / 2)
    wait_until(lambda: preview.time.value >= t_end / 4, 10, "the scrubbed time")
    cursor_at = f"""(t) => ({VISIBLE_PLOTS})().some(gd => (gd.layout.shapes || []).some(s =>
        s.type === 'line' && s.yref === 'paper' && Math.abs(s.x0 - t) < 1e-9))"""
    page.wait_for_function(cursor_at, arg=preview.time.value, timeout=10_000)
    page.get_by_role("button", name="Play", exact=True).click()
    t0 = preview.time.value
    wait_until(lambda: preview.time.value > t0 + 0.2, 10, "playback to advance")
    page.get_by_role("button", name="Pause", exact=True).click()
    wait_until(lambda: preview.paused.is_set(), 10, "the player to stop")
    page.wait_for_function(cursor_at, arg=preview.time.value, timeout=10_000)  # where the replay stopped
    if os.environ.get("FJRTUNE_SCREENSHOT_DIR"):  # to look at the tab after a run (not written by a plain run)
        page.screenshot(path=str(Path(os.environ["FJRTUNE_SCREENSHOT_DIR"]) / "drumming_after_run.png"))


def test_steps_tab_shows_the_reference_and_disturbance_step_of_each_configuration(page):
    session = page.session
    wait_until(lambda: session.time_tab.drawn is session.state.outcome, 60, "the steps of the design shown")
    traces = shown_traces(page, "Steps")
    names = [session.state.settings[session.state.joint].method + ": " + a.name for a in session.state.outcome.design.analysis
             if a.stable]
    assert [t["name"].split(" (θ")[0] for t in traces[::2]] == names
    expect(page.get_by_text("Step responses from the FRF data").first).to_be_visible()
    reference = [t["y"] for t in traces[::2]]
    assert all(0.5 < y[-1] < 1.5 for y in reference)  # the position follows the step (the plant integrates)
    if os.environ.get("FJRTUNE_SCREENSHOT_DIR"):
        page.screenshot(path=str(Path(os.environ["FJRTUNE_SCREENSHOT_DIR"]) / "steps.png"))


def test_own_data_is_said_to_run_the_simulated_panda_with_this_controller(page):
    # Issue 20, item 6: with a user's upload the preview still runs the bundled Panda; say so.
    session = page.session
    joint = session.state.joint
    path = next(p for p in bundled_frf_paths() if p.stem == f"joint{joint}")
    text = FRFData.from_csv(path).to_text()  # the same numbers, but a file of the user's
    upload(page, "my_joint.csv", text.encode())
    notification(page, "FRF data loaded")
    page.get_by_role("tab", name="Drumming").click()
    expect(page.get_by_text(f"The data of joint {joint} is your own").first).to_contain_text(
        f"the preview runs the simulated Panda with this controller on joint {joint}", timeout=180_000)
    expect(page.get_by_role("button", name="Run drumming preview")).to_be_visible()

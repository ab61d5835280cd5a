"""End-to-end: a plot of a tab opened before but not shown is not redrawn on each update; it
shows the newest design when its tab is opened again (gui_design.DEFER_HIDDEN_PLOTS_JS).

Without it viser's plot element redraws every hidden plot of a visited tab on every update, and
the plot being looked at waits behind them (docs/speed.md)."""

from __future__ import annotations

import pytest

pytest.importorskip("playwright.sync_api")

from e2e import click_slider, db, needs_chromium, shown_traces, wait_first_trace, wait_until  # noqa: E402

pytestmark = needs_chromium

# The first trace's y of the plot titled ``prefix``, shown or hidden (a tab's plot stays mounted
# once the tab has been opened).
FIRST_Y = """(prefix) => { const gd = Array.from(document.querySelectorAll('.js-plotly-plot'))
    .find(g => ((g.layout && g.layout.title && g.layout.title.text) || '').startsWith(prefix));
    const t = gd && gd._fullData && gd._fullData[0]; return t && t.y ? Array.from(t.y, Number) : null; }"""


def test_a_hidden_plot_waits_for_its_tab_and_then_shows_the_newest_design(page):
    session = page.session
    joint = session.state.joint
    wait_until(lambda: not session.worker.busy, 180, "the tab to be idle")
    method = session.state.outcome.request.settings.method
    shown_traces(page, "S T U")  # opened once: its plot stays mounted, hidden behind Bode L from now on
    shown_traces(page, "Bode L")
    before = page.evaluate(FIRST_Y, "S, T, U")
    assert before
    draws = session.draws
    click_slider(page, "g_m", 2.3)
    wait_until(lambda: session.draws > draws and not session.worker.busy, 180, "the redesign")
    outcome = session.state.outcome
    assert outcome.request.settings.gm != pytest.approx(2.0)
    a = outcome.curves[method][0]
    wait_first_trace(page, "Bode L", list(db(a.L)), same=True)  # the shown plot has the new design
    # the hidden one still holds the old figure: it was not redrawn while nobody could see it
    assert page.evaluate(FIRST_Y, "S, T, U") == before
    # opened again, it shows the newest design
    wait_first_trace(page, "S T U", list(db(a.S)), same=True)
    page.get_by_role("tab", name="Bode L").click()
    page.get_by_role("button", name="Reset spec").click()
    wait_until(lambda: session.state.settings[joint].gm == pytest.approx(2.0) and not session.worker.busy, 60, "the reset")

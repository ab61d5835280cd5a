"""End-to-end, issue 20 items 1-3: the dashboard with a user's own data, uploaded through the page.

The same setting as tests/test_e2e_dashboard.py (the helpers of e2e.py; headless Debian chromium driven by
Playwright, the server in this process on a free loopback port, real synthesis), each test in a
tab of its own: an upload changes the tab's data. Tests wait for the element or the server state
they check, never for a fixed time.
"""

from __future__ import annotations

import re

import pytest

playwright_sync = pytest.importorskip("playwright.sync_api")

from playwright.sync_api import expect  # noqa: E402
from e2e import clear_notifications, js_number, needs_chromium, notification, open_tab, page_errors, slider, small_upload, upload, wait_until  # noqa: E402

from fjrtune.app.settings import alpha_to_control, default_settings, stiffness_to_control  # noqa: E402
from fjrtune.solver.specs import Spec  # noqa: E402

pytestmark = needs_chromium

# The whole-arm line under the status (the Coupled tab repeats it inside #fjrtune-coupled).
STATUS_LINE = "xpath=//p[contains(., 'Whole arm:') and not(ancestor::*[@id='fjrtune-coupled'])]"
# A paragraph of the control panel's markdown, not a notification (those are divs).
DATA_REFUSAL = "xpath=//p[contains(., 'Upload refused:')]"
VIEWER_NOTICE = "File uploaded successfully"  # viser's upload button's own notification text


@pytest.fixture
def page(app, browser):
    """A new tab (its own data and uploads) after its first design."""
    pg = open_tab(app, browser)
    yield pg
    errors = page_errors(pg)
    pg.context.close()
    assert not errors, f"script errors on the page: {errors}"


def upload_own_joint(pg, name: str) -> int:
    """Upload two configurations of the generated benchmark joint for the tab's joint; wait for
    its final design. Returns the joint."""
    session = pg.session
    joint = session.state.joint
    upload(pg, name, small_upload(joint).to_text().encode())
    notification(pg, "FRF data loaded")
    wait_until(lambda: not session.worker.busy and session.state.outcome is not None
               and session.state.outcome.request.frf.source == name, 180, "the design on the uploaded data")
    return joint


def test_own_joint_data_is_not_given_the_panda_s_whole_arm_verdict(page):
    # Issue 20, item 1: after a single-joint upload the whole-arm line said "Whole arm: UNSTABLE
    # ... joint(s) 1-7 unstable", about the bundled Panda the user does not have.
    session = page.session
    status = page.locator(STATUS_LINE)
    # the bundled case as it was: a verdict on the bundled matrix
    expect(status).to_contain_text(re.compile(r"Whole arm: (stable|UNSTABLE) on matrix\.csv"), timeout=120_000)
    joint = upload_own_joint(page, "my_joint.csv")
    said = (f"Whole arm: not checked: your data for joint {joint} (my_joint.csv) is not the bundled Panda's; "
            "upload the matrix FRF of your arm to check all joints together")
    expect(status).to_have_text(said, timeout=60_000)
    page.get_by_role("tab", name="Coupled").click()
    expect(page.locator("#fjrtune-coupled")).to_have_text(said)
    assert session.coupled is None  # no verdict published
    # with the matrix data of their arm it is checked there, and the line says what with what
    from fjrtune.app.coupled import bundled_matrix
    from fjrtune.solver.frf_matrix import FRFMatrixData

    cfgs = bundled_matrix().configs[:2]
    matrix = FRFMatrixData.from_arrays([c.freq_hz for c in cfgs], [c.response for c in cfgs], names=["m1", "m2"])
    upload(page, "my_arm_matrix.csv", matrix.to_text().encode())
    notification(page, "FRF matrix data loaded")
    v = wait_until(lambda: session.coupled is not None and not session.coupled_worker.busy
                   and session.coupled.request.designs.get(joint) is session.state.outcome.design and session.coupled, 120,
                   "the verdict on the user's matrix")
    assert v.matrix.source == "my_arm_matrix.csv" and v.request.sources == {joint: "my_joint.csv"}
    expect(status).to_contain_text(re.compile(r"Whole arm: (stable|UNSTABLE) on my_arm_matrix\.csv \(2 configurations\)"))
    page.get_by_role("tab", name="Coupled").click()  # the whole line (the status keeps its details folded)
    expect(page.locator("#fjrtune-coupled")).to_contain_text(
        f"joint {joint} designed on your my_joint.csv, checked with my_arm_matrix.csv")


def test_an_upload_starts_from_the_margins_alone_and_the_bundled_joints_keep_the_robot_s_spec(page):
    # Issue 20, item 2: alpha (log10 alpha = -3.94), the 40 Hz roll-off and K stayed from the
    # Panda joint after an upload; only Reset spec cleared them.
    session = page.session
    joint = session.state.joint
    bundled = session.app.datasets
    robot = default_settings(joint, bundled[joint])
    assert robot.alpha > 0 and robot.tau_s > 0
    expect(slider(page, "log₁₀ α")[0]).to_have_attribute("aria-valuenow", js_number(alpha_to_control(robot.alpha)))
    upload_own_joint(page, "margins_only.csv")
    s = session.state.settings[joint]
    assert s.spec() == Spec() and (s.alpha, s.tau_s, s.stiffness) == (0.0, 0.0, 0.0)
    assert session.state.outcome.request.settings.spec() == Spec()  # and designed on it
    # the page's sliders show it: alpha and K at their leftmost (off) position, no roll-off
    expect(slider(page, "log₁₀ α")[0]).to_have_attribute("aria-valuenow", js_number(alpha_to_control(0.0)))
    expect(slider(page, "log₁₀ K [Nm/rad]")[0]).to_have_attribute("aria-valuenow", js_number(stiffness_to_control(0.0)))
    expect(slider(page, "τ")[0]).to_have_attribute("aria-valuenow", "0")
    # another joint, still the bundled arm's, keeps the robot's spec: chosen in the Joint dropdown
    other = next(j for j in session.state.joints if j != joint)
    clear_notifications(page)  # they sit over the Data folder's top
    page.locator(f"[id='{session.joint_dd._impl.uuid}']").click()
    page.get_by_role("option", name=str(other), exact=True).click()
    wait_until(lambda: session.state.joint == other, 10, "the joint change on the server")
    theirs = default_settings(other, bundled[other])
    assert session.state.settings[other].spec() == theirs.spec()
    expect(slider(page, "log₁₀ α")[0]).to_have_attribute("aria-valuenow", js_number(alpha_to_control(theirs.alpha)))
    expect(slider(page, "log₁₀ K [Nm/rad]")[0]).to_have_attribute(
        "aria-valuenow", js_number(stiffness_to_control(theirs.stiffness)))


def test_a_refused_upload_shows_no_success_and_stays_in_the_data_panel(page):
    # Issue 20, item 3: a refused upload showed viser's green "File uploaded successfully" next
    # to the red refusal, and the refusal went with its notification after 20 s.
    session = page.session
    good = small_upload(session.state.joint).to_text()
    # an accepted file: viser's notice is up (so the check below would see one)
    upload(page, "good.csv", good.encode())
    expect(page.get_by_text(VIEWER_NOTICE).first).to_be_visible(timeout=30_000)
    wait_until(lambda: session.state.frf.source == "good.csv", 10, "the upload to become active")
    clear_notifications(page)  # viser's notice stays until closed
    lines = good.splitlines()
    k = next(i for i, line in enumerate(lines) if line and not line.startswith("#")) + 2
    cells = lines[k].split(",")
    cells[1] = "not-a-number"
    lines[k] = ",".join(cells)
    upload(page, "broken.csv", ("\n".join(lines) + "\n").encode())
    refusal = notification(page, "Upload refused: broken.csv")
    expect(refusal).to_be_visible()
    # viser's notice of this file, which stays until closed, is taken down with the refusal
    expect(page.get_by_text(VIEWER_NOTICE)).to_have_count(0, timeout=2_000)
    # the refusal in the Data panel: the file, the line, the problem, what stays
    panel = page.locator(DATA_REFUSAL)
    expect(panel).to_contain_text(f"Upload refused: broken.csv: FRF file 'broken.csv', line {k + 1}")
    expect(panel).to_contain_text("The previous data stays active.")
    assert session.state.frf.source == "good.csv"
    # it stays when the notification is closed
    page.locator(".mantine-Notification-root").filter(has_text="Upload refused: broken.csv").locator("button").click()
    expect(page.locator(".mantine-Notification-root").filter(has_text="Upload refused")).to_have_count(0, timeout=10_000)
    expect(panel).to_contain_text("line")
    # and goes with the next upload that is taken
    upload(page, "good_again.csv", good.encode())
    wait_until(lambda: session.state.frf.source == "good_again.csv", 10, "the next upload to become active")
    expect(page.locator(DATA_REFUSAL)).to_have_count(0, timeout=10_000)
    expect(page.get_by_text(VIEWER_NOTICE).first).to_be_visible()  # an accepted file keeps viser's notice
    clear_notifications(page)
    # a refused matrix file the same way
    upload(page, "broken_matrix.csv", b"config,freq_hz,output,input,re,im\np1,1.0,1,1,oops,0\n")
    notification(page, "Upload refused: broken_matrix.csv")
    expect(page.get_by_text(VIEWER_NOTICE)).to_have_count(0, timeout=2_000)
    expect(page.locator(DATA_REFUSAL)).to_contain_text("The previous matrix data stays active.")

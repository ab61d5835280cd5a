"""The Steps tab's content: a design's step responses per configuration, drawn as the other plots."""

import html

import numpy as np
import pytest

from fjrtune.app.design_service import DesignOutcome, DesignRequest
from fjrtune.app.gui_time import design_steps, draw_steps, render_steps
from fjrtune.app.settings import TuneSettings
from fjrtune.solver.analysis import analyze
from fjrtune.solver.frf import FRFConfig, FRFData
from fjrtune.solver.plants import FlexibleJoint
from fjrtune.solver.time_response import default_duration_s, step_response

from test_time_response import FREQ_HZ, J_KGM2, PLANT, lead


def outcome_of(frf: FRFData, controller) -> DesignOutcome:
    """An outcome whose design is ``controller`` on ``frf`` (the tab needs its controller and analysis)."""
    from types import SimpleNamespace

    design = SimpleNamespace(controller=controller, analysis=analyze(controller, frf))
    return DesignOutcome(DesignRequest(3, frf, TuneSettings(method="heuristic")), design)


def two_configs() -> FRFData:
    heavy = FlexibleJoint(4 * J_KGM2, 0.02, PLANT.modes)
    return FRFData((FRFConfig("light", FREQ_HZ, PLANT.evaluate(2 * np.pi * FREQ_HZ), theta=J_KGM2),
                    FRFConfig("heavy", FREQ_HZ, heavy.evaluate(2 * np.pi * FREQ_HZ), theta=4 * J_KGM2)), source="two.csv")


def test_steps_of_every_stable_configuration_on_the_slowest_crossover_s_duration():
    frf = two_configs()
    outcome = outcome_of(frf, lead())
    curves, left_out = design_steps(outcome)
    assert left_out == [] and list(curves) == ["heuristic"]
    slowest = min(a.crossover_hz for a in outcome.design.analysis)
    steps = curves["heuristic"]
    assert [s.name for s in steps] == ["light", "heavy"]
    expected = step_response(lead(), frf.configs[1], default_duration_s(slowest))
    np.testing.assert_array_equal(steps[1].reference_rad_per_rad, expected.reference_rad_per_rad)


def test_an_unstable_configuration_is_left_out_and_said():
    frf = two_configs()
    unstable = lead().scaled(-1.0)  # positive feedback: both loops unstable
    outcome = outcome_of(frf, lead())
    bad = type(outcome.design)(controller=lead(), analysis=[outcome.design.analysis[0], analyze(unstable, frf)[1]])
    curves, left_out = design_steps(DesignOutcome(outcome.request, bad))
    assert [s.name for s in curves["heuristic"]] == ["light"] and left_out == ["heuristic: heavy"]
    view = render_steps(DesignOutcome(outcome.request, bad))
    # escaped: configuration names come from the file
    assert html.unescape(view.caption) == "Left out (closed loop unstable, no step response): heuristic: heavy."


def test_a_loop_that_never_crosses_over_has_no_time_scale():
    frf = two_configs()
    with pytest.raises(ValueError, match="crosses \\|L\\| = 1 on no configuration"):
        design_steps(outcome_of(frf, lead().scaled(1e-9)))


def test_figure_has_both_steps_per_configuration_with_units():
    view = render_steps(outcome_of(two_configs(), lead()))
    fig = view.figure
    assert [t["name"] for t in fig.data] == ["heuristic: light (θ = 0.1 kg m²)"] * 2 + ["heuristic: heavy (θ = 0.4 kg m²)"] * 2
    assert fig.layout["yaxis"]["title"]["text"] == "y / r [rad/rad]"
    assert fig.layout["yaxis2"]["title"]["text"] == "y per torque step [mrad/Nm]"
    assert "two.csv" in html.unescape(fig.layout["title"]["text"]) and view.caption == ""
    # the reference step settles at 1 (the plant integrates), the disturbance at 1 / kp (mrad per Nm)
    assert fig.data[0]["y"][-1] == pytest.approx(1.0, abs=0.01)
    kp = lead().num[-1] / lead().den[-1]
    assert fig.data[1]["y"][-1] == pytest.approx(1e3 / kp, rel=0.02)
    assert len(draw_steps({}).data) == 0


def test_figure_is_what_plotlys_make_subplots_gives():
    # The figure is built from plain dicts (speed, docs/speed.md); the reference is the same figure
    # built with plotly's own make_subplots and add_hline, as the tab drew it before. The only
    # difference allowed is the dashboard's ticklabeloverflow on every axis (plots._figure).
    import json

    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    from fjrtune.app import plots

    curves, _ = design_steps(outcome_of(two_configs(), lead()))
    ref = make_subplots(rows=2, cols=1, shared_xaxes=True, vertical_spacing=0.08)
    scale, dash = plots.METHOD_STYLE["heuristic"]
    for s, color in zip(curves["heuristic"], plots.shades([s.theta for s in curves["heuristic"]], scale)):
        common = dict(mode="lines", line=dict(color=color, dash=dash, width=1.5), legendgroup=f"heuristic/{s.name}",
                      name=f"heuristic: {s.name} (θ = {s.theta:.3g} kg m²)")
        ref.add_trace(go.Scatter(x=s.t_s, y=s.reference_rad_per_rad, **common), row=1, col=1)
        ref.add_trace(go.Scatter(x=s.t_s, y=1e3 * s.disturbance_rad_per_nm, showlegend=False, **common), row=2, col=1)
    ref.add_hline(y=1.0, line=dict(color="gray", width=1, dash="dot"), row=1, col=1)
    ref.update_yaxes(title_text="y / r [rad/rad]", row=1, col=1)
    ref.update_yaxes(title_text="y per torque step [mrad/Nm]", row=2, col=1)
    ref.update_xaxes(title_text="time after the step [s]", row=2, col=1)
    ref.update_layout(template="plotly_white", margin=dict(l=60, r=20, t=34, b=50), uirevision="keep", font=dict(size=12),
                      title=dict(text="T", x=0.01, font=dict(size=13)),
                      legend=dict(orientation="h", yanchor="top", y=-0.1, x=0, font=dict(size=10)))
    expected = json.loads(ref.to_json())
    got = json.loads(draw_steps(curves, "T").to_json())
    for key in ("xaxis", "xaxis2", "yaxis", "yaxis2"):
        assert got["layout"][key].pop("ticklabeloverflow") == "allow"
    assert got == expected

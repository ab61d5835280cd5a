"""The dashboard's figures: their JSON is plotly's own (the reference), written without plotly."""

import base64
import json

import numpy as np
import plotly.graph_objects as go
import pytest

from fjrtune.app import plots
from fjrtune.solver.analysis import analyze
from fjrtune.solver.controller import Structure
from fjrtune.solver.initial import find_initial
from fjrtune.solver._loop_data import LoopData
from fjrtune.solver.plants import benchmark_family
from fjrtune.solver.specs import Spec
from fjrtune.solver.result import IterationRecord


def _decoded(value):
    """JSON with plotly's base64 typed arrays read back as lists."""
    if isinstance(value, dict):
        if set(value) == {"dtype", "bdata"}:
            return np.frombuffer(base64.b64decode(value["bdata"]), dtype=value["dtype"]).tolist()
        return {k: _decoded(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_decoded(v) for v in value]
    return value


@pytest.fixture(scope="module")
def curves():
    _, frf = benchmark_family(n_freq=40)
    spec = Spec(gm=2.0, pm_deg=28.955, mt=1.3, alpha=1e-3)
    controller = find_initial(LoopData.build(frf, Structure()), spec).controller
    return {"fjrtune": analyze(controller, frf, spec)}, spec


def _figures(curves):
    data, spec = curves
    history = [IterationRecord(0, 1.5, 0.0, "initial", 0.0, 0), IterationRecord(1, 2.5, 0.01, "optimal", 1.0, 48)]
    return [plots.draw_loop_bode(data, "L <b>x</b>"), plots.draw_closed_loop(data, spec, 2.5, "S"),
            plots.draw_nyquist(data, spec, "N"), plots.draw_zeta_history(history, "ζ"), plots.draw_loop_bode({}),
            plots.draw_closed_loop({}, spec, None)]


def test_json_is_plotlys(curves):
    for fig in _figures(curves):
        ours = _decoded(json.loads(fig.to_json()))
        reference = _decoded(json.loads(go.Figure(fig.to_dict()).to_json()))
        assert ours == reference
        assert ours["data"] or fig.data == []


def test_arrays_go_as_typed_arrays_and_non_finite_as_null():
    fig = plots.Figure([{"type": "scatter", "x": np.array([1.0, 2.0]), "y": np.array([np.nan, np.inf]), "text": np.array(["a", "b"])}],
                       {"title": {"text": "t"}, "width": np.float64(3.5), "height": float("nan")})
    out = json.loads(fig.to_json())
    trace = out["data"][0]
    assert trace["x"]["dtype"] == "f8"
    assert _decoded(trace["x"]) == [1.0, 2.0]
    assert trace["text"] == ["a", "b"]
    assert out["layout"]["width"] == 3.5 and out["layout"]["height"] is None
    # a typed array keeps non-finite values (plotly.js reads NaN as a gap)
    np.testing.assert_array_equal(_decoded(trace["y"]), [np.nan, np.inf])


def test_margins_table_shows_the_dynamic_stiffness_and_where(curves):
    from types import SimpleNamespace

    data, _ = curves
    html = plots.margins_table_html(data)
    assert "K min &#91;Nm&#47;rad&#93;" in html and "K at &#91;Hz&#93;" in html  # the headers, escaped as all text
    for a in data["fjrtune"]:
        assert plots._fmt(a.min_stiffness) in html
    # 0 Hz is w -> 0 (C(0) of an integrating plant): DC; unbounded stiffness: ∞ and no frequency
    base = {attr: None for _, attr in plots.TABLE_COLUMNS[2:]}
    rows = {"fjrtune": [SimpleNamespace(**{**base, "name": "<b>dc</b>", "min_stiffness": 23.61, "stiffness_freq_hz": 0.0}),
                        SimpleNamespace(**{**base, "name": "inf", "min_stiffness": float("inf"), "stiffness_freq_hz": None}),
                        SimpleNamespace(**{**base, "name": "mid", "min_stiffness": 150.0, "stiffness_freq_hz": 1.84})]}
    html = plots.margins_table_html(rows)
    cells = [row.split("</td>") for row in html.split("<tbody>")[1].split("</tr>")[:3]]
    k = [c for c, _ in plots.TABLE_COLUMNS].index("K min [Nm/rad]")

    def cell(row: int, col: int) -> str:
        return cells[row][col].rsplit(">", 1)[1]

    assert [(cell(r, k), cell(r, k + 1)) for r in range(3)] == [("23.6", "DC"), ("∞", "–"), ("150", "1.84")]
    assert "<b>" not in html  # a configuration's name stays text

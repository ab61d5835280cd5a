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


def _two_crossing_loop():
    """A loop |L| = 1/f (crossover at 1 Hz, phase -135 deg there: PM 45) with a resonance at
    10 Hz that lifts |L| above 1 again where the phase is -190 deg (PM -10 at both of its
    crossings): the table's PM must be the crossover's 45, the -10 listed with its note."""
    from types import SimpleNamespace

    f = np.logspace(-1, 2, 2001)
    mag = (1 / f) * (1 + 20 * np.exp(-(np.log(f / 10) / 0.05) ** 2))
    phase_deg = np.interp(np.log(f), np.log([3.0, 5.0]), [-135.0, -190.0])
    L = mag * np.exp(1j * np.radians(phase_deg))
    base = {attr: None for _, attr in plots.TABLE_COLUMNS[2:]}
    return SimpleNamespace(**{**base, "name": "p<1>", "theta": 0.5, "freq_hz": f, "L": L, "crossover_hz": 1.0,
                              "phase_margin_deg": -10.0, "stable": True})


def test_the_pm_column_is_the_crossovers_and_other_crossings_are_explained():
    import html as html_module

    a = _two_crossing_loop()
    points = plots.crossovers(a)
    assert len(points) == 3
    np.testing.assert_allclose([p for _, p in points], [45.0, -10.0, -10.0], atol=1e-6)  # the phases set above
    np.testing.assert_allclose(points[0][0], 1.0, rtol=1e-3)  # |L| = 1/f: 1 Hz
    assert 9.0 < points[1][0] < 10.0 < points[2][0] < 11.0
    pm, others = plots.main_phase_margin(a)
    assert pm == pytest.approx(45.0, abs=1e-6) and len(others) == 2
    page = plots.margins_table_html({"fjrtune": [a]}, caption="The continuous design C(s)")
    text = html_module.unescape(page)
    assert "45<sup>1</sup>" in page  # the crossover's margin, marked
    assert "p<1>: |L| = 1 also at" in text and "(PM -10°)" in text  # the other crossings, named (escaped)
    assert plots.PM_NOTE in text and "The continuous design C(s)" in text
    assert "<1>" not in page  # the configuration's name stays text


def test_table_headers_carry_units_and_the_coupled_tab_names_its_controller():
    import html as html_module

    head = html_module.unescape(plots.margins_table_html({}))
    assert "θ [kg m²]" in head and "max|U| [Nm/rad]" in head
    a = _two_crossing_loop()
    coupled = html_module.unescape(plots.margins_table_html({plots.EFFECTIVE_LOOP: [a], plots.DESIGN_LOOP: [a]}))
    assert plots.COUPLED_CAPTION in coupled and "discrete controller C(z)" in coupled
    assert plots.COUPLED_CAPTION not in html_module.unescape(plots.margins_table_html({"fjrtune": [a]}))


def test_the_zeta_axis_does_not_zoom_into_noise():
    # iterations that differ in the fifth digit are a flat line: the range spans >= 4 % of zeta
    lo, hi = plots.zeta_axis_range([3.14110, 3.14115, 3.14120])
    assert lo < 3.1411 * 0.98 + 1e-9 and hi > 3.1412 * 1.02 - 1e-9
    # a real climb keeps its shape: the range is the values with 10 % margin
    lo, hi = plots.zeta_axis_range([1.0, 3.0])
    assert lo == pytest.approx(0.8) and hi == pytest.approx(3.2)
    assert plots.zeta_axis_range([]) is None and plots.zeta_axis_range([float("nan")]) is None
    fig = plots.draw_zeta_history([IterationRecord(0, 3.1411, 0.0, "initial", 0.0, 0), IterationRecord(1, 3.1412, 0.0, "optimal", 0.0, 1)])
    assert fig.layout["yaxis"]["range"] == plots.zeta_axis_range([3.1411, 3.1412])


def test_controller_bode_draws_c_and_the_drives_c(curves):
    from types import SimpleNamespace

    from fjrtune.solver.controller import Controller

    data, _ = curves
    _, frf = benchmark_family(n_freq=40)
    c = Controller(np.array([1.0, 2.0]), np.array([1.0, 10.0]))
    d = Controller(np.array([0.9, -0.8]), np.array([1.0, -0.99]), ts_s=0.001)
    design = SimpleNamespace(controller=c, discrete=d, discrete_method="tustin", discrete_gain_factor=0.97, frf=frf)
    fig = plots.draw_controller_bode(design, "C")
    names = [t["name"] for t in fig.data]
    assert names[0] == "C(s), as designed" and "tustin at 1000 Hz, gain × 0.97" in names[2]
    for k, controller in ((0, c), (2, d)):
        mag, phase = fig.data[k], fig.data[k + 1]
        np.testing.assert_allclose(mag["y"], 20 * np.log10(np.abs(controller.evaluate(2 * np.pi * mag["x"]))), rtol=1e-12)
        np.testing.assert_allclose(np.exp(1j * np.radians(phase["y"])), np.exp(1j * np.angle(controller.evaluate(2 * np.pi * phase["x"]))),
                                   atol=1e-9)
    assert fig.data[2]["x"][-1] < 500.0  # C(z) up to its Nyquist frequency
    assert fig.layout["yaxis"]["title"]["text"] == "|C| [dB re 1 Nm/rad]"
    ours = _decoded(json.loads(fig.to_json()))
    assert ours == _decoded(json.loads(go.Figure(fig.to_dict()).to_json()))
    assert plots.draw_controller_bode(None).data == []


def _outcome(final=True, choice="", warnings=()):
    from types import SimpleNamespace

    from fjrtune.app.design_service import DesignOutcome

    frf = SimpleNamespace(source="j<1>.csv", names=["a", "b"])
    request = SimpleNamespace(joint=3, settings=SimpleNamespace(method="fjrtune"), frf=frf)
    design = SimpleNamespace(zeta_rad_s=12.6912, synthesis=SimpleNamespace(warnings=list(warnings), history=[]),
                             discrete=SimpleNamespace(ts_s=0.001), discrete_method="tustin", discrete_gain_factor=0.97, seconds=1.0)
    return DesignOutcome(request, design, seconds=2.5, choice=choice, final=final,
                         redesign_zeta_rad_s=11.2 if choice else None)


def test_status_is_one_short_line_with_details_on_demand():
    from fjrtune.app.gui_render import status_markdown

    text = status_markdown(_outcome(choice="the coupled-aware default carried over (it beats the redesign on this plant)",
                                    warnings=["configuration <b>x</b>: rejected"]))
    import html as html_module

    head, rest = text.split("<details>", 1)
    rest = html_module.unescape(rest)
    assert head.splitlines()[0] == "**fjrtune** · joint 3 · ζ = 12.69 rad/s · coupled-aware default kept"
    assert "1 warning" in head and "<b>x</b>" not in text  # escaped
    assert head.count("12.69") == 1 and text.count("12.69") == 1  # no number twice
    assert "<summary>Details</summary>" in rest and "designed in 2.50 s" in rest and "11.2 rad/s" in rest
    assert "tustin at 1000 Hz, gain × 0.97" in rest and rest.rstrip().endswith("</details>")


def test_a_mid_search_status_says_it_is_not_final():
    from fjrtune.app.gui_render import status_markdown

    head = status_markdown(_outcome(final=False)).split("<details>")[0]
    assert "searching… best so far ζ = 12.69 rad/s" in head
    assert "searching" not in status_markdown(_outcome()).split("<details>")[0]


# --- drawn at screen resolution (plots.decimate) -----------------------------------------------


def _resonance(n: int, zeta: float = 0.01, f_n_hz: float = 10.0):
    """L = w_n^2 / (s^2 + 2 zeta w_n s + w_n^2) on ``n`` lines from 0.1 to 1000 Hz, as the analysis
    object the figures take. Closed form: |L| peaks at f_n sqrt(1 - 2 zeta^2) with
    1 / (2 zeta sqrt(1 - zeta^2)) (unit DC gain)."""
    from types import SimpleNamespace

    f = np.logspace(-1, 3, n)
    s, w_n = 2j * np.pi * f, 2 * np.pi * f_n_hz
    L = w_n**2 / (s**2 + 2 * zeta * w_n * s + w_n**2)
    return SimpleNamespace(name="resonant", theta=0.5, freq_hz=f, L=L, S=1 / (1 + L), T=L / (1 + L), U=L / (1 + L))


def test_a_dense_resonance_is_drawn_with_its_peak_where_it_is():
    zeta, f_n = 0.01, 10.0
    a = _resonance(20001, zeta, f_n)
    mag = plots.draw_loop_bode({"fjrtune": [a]}).data[0]
    full_db = 20 * np.log10(np.abs(a.L))
    assert len(mag["x"]) <= 4 * plots.SCREEN_COLUMNS < a.freq_hz.size  # decimated
    # the peak: the very sample of the full data, value and frequency, ...
    k = int(np.argmax(full_db))
    assert np.max(mag["y"]) == full_db[k] and mag["x"][int(np.argmax(mag["y"]))] == a.freq_hz[k]
    # ... which is the closed form's to the grid's resolution (lines 0.05 % apart)
    np.testing.assert_allclose(10 ** (np.max(mag["y"]) / 20), 1 / (2 * zeta * np.sqrt(1 - zeta**2)), rtol=1e-3)
    np.testing.assert_allclose(mag["x"][int(np.argmax(mag["y"]))], f_n * np.sqrt(1 - 2 * zeta**2), rtol=5e-4)
    # every screen column keeps its first, last, smallest and largest sample: the same pixels
    lo, hi = np.log10(a.freq_hz[0]), np.log10(a.freq_hz[-1])  # the columns as decimate makes them
    col = lambda x: np.clip(((np.log10(x) - lo) / (hi - lo) * plots.SCREEN_COLUMNS).astype(int), 0, plots.SCREEN_COLUMNS - 1)
    full_col, kept_col = col(a.freq_hz), col(mag["x"])
    for c in np.unique(full_col)[::37]:
        np.testing.assert_array_equal([mag["y"][kept_col == c].min(), mag["y"][kept_col == c].max()],
                                      [full_db[full_col == c].min(), full_db[full_col == c].max()])
    # the closed loop's peaks too: max |T| (the table's max|T|) and its frequency
    t_row = plots.draw_closed_loop({"fjrtune": [a]}, Spec(), None).data[1]
    full_t = 20 * np.log10(np.abs(a.T))
    assert np.max(t_row["y"]) == np.max(full_t) and t_row["x"][int(np.argmax(t_row["y"]))] == a.freq_hz[int(np.argmax(full_t))]


def test_the_nyquist_curve_keeps_its_point_nearest_minus_one_and_its_extent():
    a = _resonance(20001)
    spec = Spec()
    curve = plots.draw_nyquist({"fjrtune": [a]}, spec).data[1]
    x, y = np.asarray(curve["x"]), np.asarray(curve["y"])
    assert len(x) < a.freq_hz.size
    assert np.min(np.abs(1 + x + 1j * y)) == np.min(np.abs(1 + a.L))  # the modulus margin's point
    assert (x.min(), x.max(), y.min(), y.max()) == (a.L.real.min(), a.L.real.max(), a.L.imag.min(), a.L.imag.max())


def test_data_of_a_few_hundred_lines_goes_whole():
    # the bundled FRFs have 200 lines: the page plots the analysis's own numbers (the browser tests check them)
    a = _resonance(2 * plots.SCREEN_COLUMNS)
    fig = plots.draw_loop_bode({"fjrtune": [a]})
    np.testing.assert_array_equal(fig.data[0]["x"], a.freq_hz)
    np.testing.assert_array_equal(fig.data[0]["y"], 20 * np.log10(np.abs(a.L)))
    np.testing.assert_array_equal(plots.draw_nyquist({"fjrtune": [a]}, Spec()).data[1]["x"], a.L.real)


def test_decimation_keeps_gaps_and_given_samples():
    x = np.logspace(0, 2, 5000)
    y = np.sin(x)
    y[1234] = np.nan
    k = plots.decimate(x, [y], columns=100, keep=[4321])
    assert 1234 in k and 4321 in k and k[0] == 0 and k[-1] == x.size - 1
    assert np.all(np.diff(k) > 0) and k.size <= 4 * 100 + 2


def test_axes_draw_every_tick_label_without_measuring_it(curves):
    # ticklabeloverflow "allow": plotly.js then skips a box measurement per tick label and redraw
    data, spec = curves
    for fig in _figures(curves):
        axes = [k for k in fig.layout if k[1:5] == "axis"]
        assert axes and all(fig.layout[k]["ticklabeloverflow"] == "allow" for k in axes)


def _schedule_stub():
    """A scheduled design as the Schedule tab reads one: C(s; theta) = ((1 + x/2) s + 2) / (s + 10),
    x = (theta - 1) / 0.5, verified on theta in [0.5, 2], configurations at 0.5, 1 and 2."""
    from types import SimpleNamespace

    from fjrtune.solver.controller import Controller
    from fjrtune.solver.scheduled import ScheduledController

    c = ScheduledController(num=(np.array([1.0, 2.0]), np.array([0.5, 0.0])), den=(np.array([1.0, 10.0]), np.zeros(2)),
                            center=1.0, scale=0.5, theta_range=(0.5, 2.0))
    configs = [SimpleNamespace(name=f"p{k}", theta=t) for k, t in enumerate((0.5, 1.0, 2.0))]
    result = SimpleNamespace(controller=c, zetas=[30.0, 20.0, 10.0], fixed_zetas=[9.0, 9.5, 10.0],
                             alone_zetas=[40.0, 25.0, 10.0], ratio=0.75, diagnosis=None)
    fixed = SimpleNamespace(frf=SimpleNamespace(configs=configs), controller=Controller([1.0, 2.0], [1.0, 10.0]),
                            options=SimpleNamespace(method="fjrtune"))
    return SimpleNamespace(result=result, fixed=fixed)


def test_the_schedule_plot_is_c_against_theta_at_a_few_frequencies_with_the_configurations_marked():
    stub = _schedule_stub()
    fig = _decoded(json.loads(plots.draw_schedule(stub).to_json()))
    f_hz = plots.schedule_freqs_hz(stub.result.zetas)
    # from half the lowest zeta to twice the highest, log-spaced: 5 to 60 rad/s
    np.testing.assert_allclose(f_hz[[0, -1]], [5.0 / (2 * np.pi), 60.0 / (2 * np.pi)], rtol=2e-3)
    lines = [t for t in fig["data"] if t["name"].startswith("|C| at")]
    marks = [t for t in fig["data"] if t["mode"] == "markers"]
    assert len(lines) == len(marks) == plots.SCHEDULE_FREQS
    for line, mark, f in zip(lines, marks, f_hz):
        assert line["x"][0] == pytest.approx(0.5) and line["x"][-1] == pytest.approx(2.0)
        s = 2j * np.pi * f
        for theta, y in zip(mark["x"], mark["y"]):  # the closed form of the stub's C(s; theta)
            x = (theta - 1.0) / 0.5
            assert y == pytest.approx(20 * np.log10(abs(((1 + x / 2) * s + 2) / (s + 10))), abs=1e-9)
    empty = json.loads(plots.draw_schedule(None).to_json())
    assert all(not _decoded(t)["y"] for t in empty["data"]) and "Schedule: off" in empty["layout"]["title"]["text"]


def test_the_schedule_table_has_each_configuration_s_zetas_and_the_verified_range():
    html = plots.schedule_table_html(_schedule_stub())
    assert html.count("class='fjrtune-zeta-scheduled'") == 3 and "data-zeta='30.0'" in html
    assert "<span class='fjrtune-theta-lo'>0.5</span>" in html and "<span class='fjrtune-theta-hi'>2</span>" in html
    assert "Schedule off" in plots.schedule_table_html(None)

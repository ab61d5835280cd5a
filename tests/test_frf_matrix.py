"""FRF matrix CSV format: round trips, SISO views, known answers, bad files, fuzzing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fjrtune.solver.frf import MAX_FRF_BYTES, MIN_POINTS_PER_CONFIG, FRFData
from fjrtune.solver.frf_matrix import MAX_POSE_RAD, FRFMatrixConfig, FRFMatrixData

FREQ_A = np.array([0.5, 1.0, 2.0, 7.25, 31.0, 120.0])
FREQ_B = np.array([1.0, 3.0, 10.0, 30.0, 100.0])


def _sample() -> FRFMatrixData:
    """Two 3 x 3 configurations on different grids, odd labels, theta and pose on one, zeros, metadata."""
    rng = np.random.default_rng(5)
    freqs = [FREQ_A, FREQ_B]
    responses = [rng.standard_normal((f.size, 3, 3)) + 1j * rng.standard_normal((f.size, 3, 3)) for f in freqs]
    responses[1][:, 0, 2] = 0.0  # a decoupled pair is allowed
    responses[1][0, 1, 1] = complex(-0.0, 2.0)  # the sign of a zero survives the round trip
    return FRFMatrixData.from_arrays(
        freqs, responses, names=["p1", "elbow_up.2"], labels=["j1", 'two, "2"', "drei ü"],
        thetas=[np.array([0.5, 1e-300, 2.5e-7]), None], poses=[None, np.array([0.0, -1.5, 2.0, 1e-17, -12.5, 3.0, 0.25])],
        metadata={"units": "rad/Nm", "ts_s": "0.001", "closed_loops": "1..7: motor PD 5 Hz", "note": ""},
        source="m.csv")


def _assert_identical(a: FRFMatrixData, b: FRFMatrixData) -> None:
    """Same names, labels, metadata, and bit-identical arrays (also the sign of zeros)."""
    assert a.names == b.names and a.labels == b.labels
    assert dict(a.metadata) == dict(b.metadata)
    assert len(a.configs) == len(b.configs)
    for ca, cb in zip(a.configs, b.configs):
        assert ca.freq_hz.tobytes() == cb.freq_hz.tobytes()
        assert ca.response.tobytes() == cb.response.tobytes()
        for x, y in ((ca.theta, cb.theta), (ca.pose, cb.pose)):
            assert (x is None and y is None) or x.tobytes() == y.tobytes()


def _rows(name: str, freqs, labels=("1", "2"), value: str = "1.0,0.5") -> str:
    return "".join(f"{name},{f},{o},{i},{value}\n" for f in freqs for o in labels for i in labels)


GOOD = "config,freq_hz,output,input,re,im\n" + _rows("a", [1, 2, 3, 4, 5])  # rows 2..21, 4 per frequency


def _error(text: str | bytes, source: str = "m.csv") -> str:
    with pytest.raises(ValueError) as info:
        FRFMatrixData.from_text(text, source)
    return str(info.value)


# --- round trips, layout and views -----------------------------------------------------------


def test_round_trip_is_exact(tmp_path):
    data = _sample()
    path = tmp_path / "matrix.csv"
    data.to_csv(path)
    back = FRFMatrixData.from_csv(path)
    _assert_identical(data, back)
    assert back.source == "matrix.csv" and back.ts_s == 0.001
    _assert_identical(data, FRFMatrixData.from_text(data.to_text().encode("utf-8")))
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[:4] == ["# closed_loops: 1..7: motor PD 5 Hz", "# note:", "# ts_s: 0.001", "# units: rad/Nm"]
    assert lines[4] == "# theta.p1: 0.5 1e-300 2.5e-07"
    assert lines[5] == "# pose.elbow_up.2: 0.0 -1.5 2.0 1e-17 -12.5 3.0 0.25"
    assert lines[6] == "config,freq_hz,output,input,re,im"
    # first frequency, output j1, inputs in label order; labels quoted as the csv module reads them
    assert [ln.split(",")[:4] for ln in lines[7:9]] == [["p1", "0.5", "j1", "j1"], ["p1", "0.5", "j1", '"two']]
    assert len(lines) == 7 + 9 * (FREQ_A.size + FREQ_B.size)


def test_known_answers_layout_free_column_order_and_magnitude_phase():
    # Reference: the closed form H = 10**(mag_db / 20) exp(j pi phase_deg / 180) at convenient
    # points (20 dB = x10, -90 deg = -j, 180 deg = -1); element (out, in) = value set per row.
    rows = []
    for f in [1, 2, 3, 4, 5]:
        for o, i, db, ph in (("b", "b", 0.0, -90.0), ("b", "a", 20.0, 180.0), ("a", "b", -20.0, 0.0), ("a", "a", 0.0, 0.0)):
            rows.append(f"{ph},{i},{f},{db},{o}\n")
    data = FRFMatrixData.from_text("\ufeff# units: rad/Nm\r\nPHASE_DEG, Input ,freq_hz,mag_db,OUTPUT\n" + "".join(rows), "k.csv")
    assert data.labels == ("b", "a") and data.names == ["k"]  # labels: first appearance as output
    expected = np.array([[-1j, -10.0], [0.1, 1.0]])
    for k in range(5):
        np.testing.assert_allclose(data.configs[0].response[k], expected, rtol=1e-14, atol=1e-15)
    _assert_identical(data, FRFMatrixData.from_text(data.to_text(), "k.csv"))


def test_rows_may_come_in_any_order_between_elements():
    forward = "config,freq_hz,output,input,re,im\n" + _rows("a", [1, 2, 3, 4, 5])
    body = forward.splitlines()[1:]
    by_element = sorted(body, key=lambda r: (r.split(",")[2], r.split(",")[3]))  # frequency order kept per element
    a = FRFMatrixData.from_text(forward)
    b = FRFMatrixData.from_text("config,freq_hz,output,input,re,im\n" + "\n".join(by_element))
    _assert_identical(a, b)


def test_element_and_column_views():
    data = _sample()
    g = data.element("drei ü", 0)  # label or 0-based position
    assert isinstance(g, FRFData) and g.names == ["p1", "elbow_up.2"]
    np.testing.assert_array_equal(g.configs[1].response, data.configs[1].response[:, 2, 0])
    assert g.thetas == [0.5, None]  # theta of the input
    assert g.metadata["output"] == "drei ü" and g.metadata["input"] == "j1" and "joint" not in g.metadata
    assert g.metadata["pose.elbow_up.2"] == "0.0 -1.5 2.0 1e-17 -12.5 3.0 0.25"
    diag = data.element(1, 1)
    assert diag.joint == 'two, "2"' and diag.thetas == [1e-300, None]
    col = data.column("j1")
    assert col.names == ["p1/j1", 'p1/two, "2"', "p1/drei ü", "elbow_up.2/j1", 'elbow_up.2/two, "2"', "elbow_up.2/drei ü"]
    np.testing.assert_array_equal(col.configs[4].response, data.configs[1].response[:, 1, 0])
    with pytest.raises(ValueError, match="exactly zero"):
        data.element(0, 2)  # zero in the second configuration: FRFData refuses it
    with pytest.raises(IndexError, match="0-based"):
        data.element(3, 0)
    with pytest.raises(KeyError, match="in FRF matrix data, have: j1"):
        data.element("3", "j1")
    with pytest.raises(TypeError):
        data.column(1.0)


def test_constructor_checks():
    f = FREQ_B
    good = np.ones((5, 2, 2), dtype=complex)
    with pytest.raises(ValueError, match=r"shape \(5, 2, 3\).*square"):
        FRFMatrixConfig("a", f, np.ones((5, 2, 3)))
    with pytest.raises(ValueError, match="strictly increasing"):
        FRFMatrixConfig("a", f[::-1], good)
    with pytest.raises(ValueError, match="at least 5"):
        FRFMatrixConfig("a", f[:4], good[:4])
    with pytest.raises(ValueError, match="finite"):
        FRFMatrixConfig("a", f, good * np.nan)
    with pytest.raises(ValueError, match=r"theta has 3 value\(s\), expected 2"):
        FRFMatrixConfig("a", f, good, theta=[1, 2, 3])
    with pytest.raises(ValueError, match="2 labels"):
        FRFMatrixData.from_arrays(f, np.ones((5, 3, 3)), labels=["x", "y"])
    with pytest.raises(ValueError, match="labels must be unique"):
        FRFMatrixData.from_arrays(f, good, labels=["x", "x"])
    with pytest.raises(ValueError, match="reserved"):
        FRFMatrixData.from_arrays(f, good, metadata={"pose.c0": "1 2"})
    with pytest.raises(ValueError, match="names must be unique"):
        FRFMatrixData.from_arrays(f, [good, good], names=["a", "a"])
    assert FRFMatrixData.from_arrays(f, good).labels == ("1", "2")


def test_writer_refuses_what_would_not_read_back():
    f, good = FREQ_B, np.ones((5, 1, 1))
    with pytest.raises(ValueError, match="leading or trailing whitespace"):
        FRFMatrixData.from_arrays(f, good, labels=[" 1"]).to_text()
    with pytest.raises(ValueError, match="configuration name 'elbow up' .*keys the theta line"):
        FRFMatrixData.from_arrays(f, good, names=["elbow up"], thetas=[[1.0]]).to_text()
    assert FRFMatrixData.from_text(FRFMatrixData.from_arrays(f, good, names=["elbow up"]).to_text()).names == ["elbow up"]
    with pytest.raises(ValueError, match="line break"):
        FRFMatrixData.from_arrays(f, good, metadata={"note": "a\nb"}).to_text()


# --- bad files: one ValueError naming the file, the line and the problem ---------------------

HEAD = "config,freq_hz,output,input,re,im\n"
BAD = {
    "empty": ("", 1, "the file is empty; expected a header row such as 'config,freq_hz,output,input,re,im'"),
    "only_comments": ("# units: rad/Nm\n", 1, "only comments"),
    "header_only": (HEAD, 1, "not followed by any data rows"),
    "siso_file": ("config,freq_hz,re,im\n", 1, "missing column(s) 'output', 'input' (a single-joint FRF file?"),
    "theta_column": ("config,freq_hz,output,input,re,im,theta\n", 1, "theta goes into '# theta.<config>"),
    "unknown_column": ("config,freq_hz,output,input,re,im,gain\n", 1, "unknown column(s) 'gain'"),
    "mixed_sets": ("config,freq_hz,output,input,re,im,mag\n", 1, "mix response column sets"),
    "duplicate_column": ("config,freq_hz,output,input,re,im,re\n", 1, "appears twice"),
    "semicolons": ("config;freq_hz;output;input;re;im\n", 1, "expected comma-separated columns"),
    "no_header": ("a,1,1,1,1,1\n", 1, "expected a header row"),
    "field_count": (GOOD + "a,6,1,1,1\n", 22, "5 field(s) but the header has 6"),
    "comment_after_header": (GOOD + "# late\n", 22, "only before the header"),
    "non_numeric": (GOOD.replace("a,3,2,1,1.0", "a,3,2,1,x"), 12, "column 're': 'x' is not a number"),
    "nan": (GOOD.replace("a,2,1,1,1.0,0.5", "a,2,1,1,1.0,nan"), 6, "NaN and inf are not allowed"),
    "zero_freq": (GOOD.replace("a,1,2,2,", "a,0,2,2,"), 5, "frequency 0.0 Hz must be positive"),
    "empty_label": (GOOD.replace("a,4,1,2,", "a,4, ,2,"), 15, "empty output label in column 'output'"),
    "stray_input": (GOOD.replace("a,5,2,2,", "a,5,2,3,"), 21, "input '3' never appears as an output"),
    "duplicate_freq": (GOOD.replace("a,4,1,1,", "a,3,1,1,"), 14, "3.0 Hz appears twice for output '1', input '1' of configuration 'a' (also line 10)"),
    "decreasing_freq": (GOOD.replace("a,4,2,1,", "a,2.5,2,1,"), 16, "must be strictly increasing, 2.5 Hz follows 3.0 Hz (line 12)"),
    "missing_element": (GOOD.replace("a,3,2,1,1.0,0.5\n", ""), 10, "no row for output '2', input '1' at 3.0 Hz"),
    "too_few_points": (GOOD + _rows("b", [1, 2, 3]), 22, "'b' has 3 frequency point(s), at least 5"),
    "negative_mag": ("config,freq_hz,output,input,mag,phase_deg\n" + _rows("a", [1, 2, 3, 4, 5], value="-1,0"), 2, "must not be negative"),
    "nul_bytes": (GOOD.encode().replace(b"a,2,1,1,1.0", b"a,2,1,1,1\x00"), 6, "NUL"),
    "utf16": (GOOD.encode("utf-16"), 1, "the file is UTF-16 text, not UTF-8"),
    "not_utf8": (GOOD.encode().replace(b"a,3,1,1,", b"\xe9,3,1,1,"), 10, "is not UTF-8 text"),
    "repeated_metadata": ("# units: a\n# units: b\n" + GOOD, 2, "metadata key 'units' repeats line 1"),
    "theta_unknown_config": ("# theta.b: 1 2\n" + GOOD, 1, "metadata 'theta.b' names configuration 'b', which has no rows"),
    "theta_count": ("# theta.a: 1 2 3\n" + GOOD, 1, "has 3 value(s), expected 2, one per label (1, 2)"),
    "theta_not_number": ("# theta.a: 1 x\n" + GOOD, 1, "'x' is not a number"),
    "pose_nan": ("# pose.a: 1 nan\n" + GOOD, 1, "must hold finite numbers"),
    "pose_empty": ("# pose.a:\n" + GOOD, 1, "must hold finite numbers"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file_is_refused_with_file_line_and_reason(case):
    text, line, phrase = BAD[case]
    message = _error(text)
    assert message.startswith(f"FRF matrix file 'm.csv', line {line}: "), message
    assert phrase in message, message


def test_size_limit_and_unreadable_path(tmp_path):
    path = tmp_path / "big.csv"
    path.write_text(GOOD)
    assert FRFMatrixData.from_csv(path, max_bytes=len(GOOD)).names == ["a"]
    with pytest.raises(ValueError, match=r"FRF matrix file 'big.csv' is \d+ bytes, over the 50 bytes limit"):
        FRFMatrixData.from_csv(path, max_bytes=50)
    with pytest.raises(ValueError, match=r"FRF matrix file 'up.csv' is \d+ bytes, over the 50 bytes limit"):
        FRFMatrixData.from_text(GOOD.encode(), "up.csv", max_bytes=50)
    with pytest.raises(ValueError, match="FRF matrix file 'nope.csv': cannot read it"):
        FRFMatrixData.from_csv(tmp_path / "nope.csv")
    assert MAX_FRF_BYTES == 20 * 1024 * 1024


# --- property tests ------------------------------------------------------------------------

_finite = st.floats(allow_nan=False, allow_infinity=False)
_positive = st.floats(min_value=0.0, exclude_min=True, allow_infinity=False)  # theta: M(q)[j, j] > 0
_angles = st.floats(min_value=-MAX_POSE_RAD, max_value=MAX_POSE_RAD)  # a pose's joint angles, rad
_labels = st.text(min_size=1, max_size=6).filter(lambda s: s == s.strip() and "\x00" not in s)
_names = st.from_regex(r"[A-Za-z_][A-Za-z0-9_.\-]{0,8}", fullmatch=True)
_meta_values = st.text(max_size=20).filter(lambda s: s == s.strip() and not set(s) & {"\r", "\n", "\x00"})


@st.composite
def _datasets(draw) -> FRFMatrixData:
    labels = draw(st.lists(_labels, min_size=1, max_size=3, unique=True))
    n = len(labels)
    names = draw(st.lists(_names, min_size=1, max_size=3, unique=True))
    freqs, responses, thetas, poses = [], [], [], []
    for _ in names:
        f = np.sort(draw(st.lists(st.floats(min_value=1e-300, max_value=1e300), min_size=5, max_size=7, unique=True)))
        values = draw(st.lists(_finite, min_size=2 * f.size * n * n, max_size=2 * f.size * n * n))
        v = np.array(values).reshape(2, f.size, n, n)
        freqs.append(f)
        responses.append(v[0] + 1j * v[1])
        thetas.append(draw(st.none() | st.lists(_positive, min_size=n, max_size=n)))
        poses.append(draw(st.none() | st.lists(_angles, min_size=7, max_size=7)))
    metadata = draw(st.dictionaries(st.from_regex(r"[A-Za-z_][A-Za-z0-9_\-]{0,8}", fullmatch=True), _meta_values, max_size=3))
    return FRFMatrixData.from_arrays(freqs, responses, names, labels, thetas, poses, metadata)


@settings(max_examples=100, deadline=None)
@given(_datasets())
def test_property_any_valid_data_round_trips_exactly(data):
    _assert_identical(data, FRFMatrixData.from_text(data.to_text()))
    _assert_identical(data, FRFMatrixData.from_text(data.to_text().encode("utf-8")))


_tokens = st.sampled_from(
    ["config", "freq_hz", "output", "input", "re", "im", "mag", "phase_deg", "a", '"b,c"', "1", "2", "2.5",
     "-1", "0", "nan", "1e999", "", " ", ";", '"', "#", "# theta.a: 1", "# pose.a: x", "\x00", "\ufeff", "\r"]
)
_fuzz_lines = st.lists(st.lists(_tokens, max_size=7).map(",".join), max_size=12).map("\n".join)


@st.composite
def _mutated_files(draw) -> str:
    """A valid file with one stretch replaced by random text, to reach the deeper checks."""
    text = draw(_datasets()).to_text()
    start = draw(st.integers(0, len(text)))
    stop = draw(st.integers(start, min(len(text), start + 8)))
    return text[:start] + draw(st.text(max_size=4) | _tokens) + text[stop:]


@settings(max_examples=200, deadline=None)
@given(st.one_of(st.text(), st.binary(), _fuzz_lines, _fuzz_lines.map(lambda t: HEAD + t), _mutated_files()))
def test_property_arbitrary_input_parses_or_raises_value_error(blob):
    try:
        data = FRFMatrixData.from_text(blob, "fuzz.csv")
    except ValueError as err:
        assert str(err).startswith("FRF matrix file 'fuzz.csv'")
    else:
        for c in data.configs:
            assert c.freq_hz.size >= MIN_POINTS_PER_CONFIG and c.response.shape == (c.freq_hz.size, data.size, data.size)

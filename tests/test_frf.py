"""FRF CSV format: round trips, known answers for the magnitude/phase columns, bad files, fuzzing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fjrtune.solver.frf import MAX_FRF_BYTES, MIN_POINTS_PER_CONFIG, FRFData
from fjrtune.solver.frf_csv import size_text, too_large_message

FREQ_A = np.array([0.5, 1.0, 2.0, 7.25, 31.0, 120.0])
FREQ_B = np.array([1.0, 3.0, 10.0, 30.0, 100.0])


def _sample() -> FRFData:
    """Three configurations on different grids, odd names, one without theta, metadata."""
    rng = np.random.default_rng(3)
    freqs = [FREQ_A, FREQ_B, np.geomspace(0.1, 500.0, 17)]
    responses = [rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size) for f in freqs]
    names = ['pose, "elbow up"', "#2 ünïcode", "multi\nline"]
    metadata = {"joint": "3", "units": "rad/Nm", "ts_s": "0.001", "source": "bench: run 7, 2024-05-01"}
    return FRFData.from_arrays(freqs, responses, names, [0.1, None, -2.5e-7], metadata, "x.csv")


def _assert_identical(a: FRFData, b: FRFData) -> None:
    """Same names, thetas, metadata, and bit-identical arrays (also the sign of zeros)."""
    assert a.names == b.names
    assert a.thetas == b.thetas
    assert dict(a.metadata) == dict(b.metadata)
    for ca, cb in zip(a.configs, b.configs, strict=True):
        assert ca.freq_hz.tobytes() == cb.freq_hz.tobytes()
        assert ca.response.tobytes() == cb.response.tobytes()
    assert len(a.configs) == len(b.configs)


def _error(text: str | bytes, source: str = "j3.csv") -> str:
    with pytest.raises(ValueError) as info:
        FRFData.from_text(text, source)
    return str(info.value)


def _rows(name: str, freqs, first: float = 1.0) -> str:
    return "".join(f"{name},{f},{first},0.5\n" for f in freqs)


GOOD = "config,freq_hz,re,im\n" + _rows("a", [1, 2, 3, 4, 5])


# --- round trips and known answers ---------------------------------------------------------


def test_round_trip_re_im_is_exact(tmp_path):
    data = _sample()
    path = tmp_path / "j3_frf.csv"
    data.to_csv(path)
    back = FRFData.from_csv(path)
    _assert_identical(data, back)
    assert back.source == "j3_frf.csv"
    assert back.joint == "3" and back.ts_s == 0.001
    assert path.read_text(encoding="utf-8").splitlines()[4] == "config,freq_hz,re,im,theta"
    _assert_identical(data, FRFData.from_text(data.to_text().encode("utf-8")))


# Reference: the closed form H = 10**(mag_db / 20) * exp(1j * pi * phase_deg / 180), evaluated
# by hand at convenient points (6.020599913279624 dB = 20 log10(2)).
KNOWN = [
    # freq_hz, mag_db, mag, phase_deg, H
    (1.0, 0.0, 1.0, -90.0, -1j),
    (2.0, 20.0, 10.0, 45.0, 10 * (1 + 1j) / np.sqrt(2)),
    (5.0, 40.0, 100.0, -180.0, -100.0),
    (10.0, -20.0, 0.1, 30.0, 0.1 * (np.sqrt(3) / 2 + 0.5j)),
    (50.0, 6.020599913279624, 2.0, 0.0, 2.0),
    (100.0, -6.020599913279624, 0.5, 270.0, -0.5j),
]


@pytest.mark.parametrize("columns", ["mag_db,phase_deg", "mag,phase_deg"])
def test_magnitude_phase_columns_known_values_and_exact_round_trip(columns):
    mag_col = columns.split(",")[0]
    lines = [f"# joint: 2\nPHASE_DEG , Freq_Hz,{mag_col.upper()},theta, Config\n"]
    for cfg, theta in (("p1", 0.25), ("p2", 0.75)):
        for f, db, mag, ph, _ in KNOWN:
            value = db if mag_col == "mag_db" else mag
            lines.append(f"{ph},{f},{value!r},{theta},{cfg}\n")
    data = FRFData.from_text("".join(lines), "mp.csv")
    expected = np.array([h for *_, h in KNOWN], dtype=complex)
    assert data.names == ["p1", "p2"] and data.thetas == [0.25, 0.75]
    for c in data.configs:
        np.testing.assert_array_equal(c.freq_hz, [k[0] for k in KNOWN])
        np.testing.assert_allclose(c.response, expected, rtol=1e-14, atol=1e-14 * np.abs(expected).max())
    _assert_identical(data, FRFData.from_text(data.to_text()))


def test_lenient_layout_bom_crlf_blank_lines_interleaved_configs_no_config_column():
    text = (
        "\ufeff# joint: 4\r\n# a free comment: not read, key has spaces\r\n\r\n"
        " Freq_Hz , RE , IM \r\n" + "".join(f"{f},{f * 2},-1\r\n\r\n" for f in range(1, 6))
    )
    data = FRFData.from_text(text.encode("utf-8"), "link4.csv")
    assert data.names == ["link4"] and dict(data.metadata) == {"joint": "4"}
    np.testing.assert_array_equal(data.configs[0].response, np.arange(1, 6) * 2.0 - 1j)
    assert FRFData.from_text(text).names == ["c0"]
    mixed = "config,freq_hz,re,im\n" + "".join(f"a,{f},1,1\nb,{f / 2},2,2\n" for f in range(1, 6))
    data = FRFData.from_text(mixed)
    assert data.names == ["a", "b"]
    np.testing.assert_array_equal(data.config("b").freq_hz, np.arange(1, 6) / 2)


# --- bad files: one ValueError naming the file, the line and the problem ---------------------

BAD = {
    "empty": ("", 1, "empty"),
    "blank_only": ("\n  \n", 1, "empty"),
    "only_comments": ("# joint: 3\n# units: rad/Nm\n", 2, "only comments"),
    "header_only": ("# joint: 3\nconfig,freq_hz,re,im\n\n", 2, "not followed by any data rows"),
    "missing_column": ("config,freq_hz,re\n" + _rows("a", [1, 2, 3, 4, 5]), 1, "missing column(s) 'im'"),
    "missing_freq": ("config,mag_db,phase_deg\n", 1, "missing column(s) 'freq_hz'"),
    "unknown_column": ("config,freq_hz,re,im,gain\n", 1, "unknown column(s) 'gain'"),
    "mixed_sets": ("config,freq_hz,re,im,mag_db\n", 1, "mix response column sets"),
    "duplicate_column": ("config,freq_hz,re,im,re\n", 1, "appears twice"),
    "no_header": (_rows("a", [1, 2, 3, 4, 5]).replace("a,", ""), 1, "expected a header row"),
    "semicolons": ("config;freq_hz;re;im\na;1;1;1\n", 1, "expected comma-separated columns"),
    "tabs": ("# joint: 1\nconfig\tfreq_hz\tre\tim\n", 2, "expected comma-separated columns"),
    "tab_rows": ("config,freq_hz,re,im\na\t1\t1\t1\n", 2, "expected comma-separated columns"),
    "field_count": (GOOD + "a,6,1\n", 7, "3 field(s) but the header has 4"),
    "comment_after_header": (GOOD + "# late comment\n", 7, "only before the header"),
    "non_numeric": (GOOD.replace("a,3,1.0", "a,3,abc"), 4, "'abc' is not a number"),
    "nan": (GOOD.replace("a,4,1.0,0.5", "a,4,1.0,nan"), 5, "NaN and inf are not allowed"),
    "inf": (GOOD.replace("a,2,", "a,inf,"), 3, "not finite"),
    "overflow": (GOOD.replace("a,2,1.0", "a,2,1e999"), 3, "not finite"),
    "zero_freq": (GOOD.replace("a,1,", "a,0,"), 2, "frequency 0.0 Hz must be positive"),
    "negative_freq": (GOOD.replace("a,2,", "a,-1.0,"), 3, "frequency -1.0 Hz must be positive"),
    "duplicate_freq": (GOOD.replace("a,4,", "a,3,"), 5, "3.0 Hz appears twice in configuration 'a' (also line 4)"),
    "decreasing_freq": (GOOD.replace("a,4,", "a,2.5,"), 5, "must be strictly increasing, 2.5 Hz follows 3.0 Hz"),
    "too_few_points": (GOOD + _rows("short", [1, 2, 3]), 7, f"'short' has 3 frequency point(s), at least {MIN_POINTS_PER_CONFIG}"),
    "theta_varies": (
        "config,freq_hz,re,im,theta\n" + "".join(f"a,{f},1,1,{0.5 if f != 4 else 0.6}\n" for f in range(1, 6)),
        5,
        "theta 0.6 differs from theta 0.5 on line 2",
    ),
    "theta_partly_empty": (
        "config,freq_hz,re,im,theta\n" + "".join(f"a,{f},1,1,{'' if f == 3 else 2}\n" for f in range(1, 6)),
        4,
        "theta must be constant",
    ),
    "negative_mag": ("config,freq_hz,mag,phase_deg\n" + _rows("a", [1, 2, 3, 4, 5]).replace("a,5,1.0", "a,5,-1.0"), 6, "must not be negative"),
    "zero_response": (GOOD.replace("a,5,1.0,0.5", "a,5,0,0"), 6, "exactly zero"),
    "huge_db": ("config,freq_hz,mag_db,phase_deg\n" + _rows("a", [1, 2, 3, 4, 5]).replace("a,3,1.0", "a,3,1e300"), 4, "too large"),
    "empty_name": (GOOD.replace("a,5,", "  ,5,"), 6, "empty configuration name"),
    "nul_bytes": (b"config,freq_hz,re,im\na,1,1\x00\x00,1\n", 2, "NUL"),
    "nul_in_str": ("config,freq_hz,re,im\n\na,1,1\x00,1\n", 3, "NUL"),
    "not_utf8": (GOOD.encode("utf-8").replace(b"a,3,", b"\xe9,3,"), 4, "is not UTF-8 text"),
    "repeated_metadata": ("# joint: 1\n# joint: 2\n" + GOOD, 2, "metadata key 'joint' repeats line 1"),
    "unterminated_quote": ('config,freq_hz,re,im\n"a,1,1,1\n', 2, "field(s) but the header has 4"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file_is_refused_with_file_line_and_reason(case):
    text, line, phrase = BAD[case]
    message = _error(text)
    assert message.startswith(f"FRF file 'j3.csv', line {line}: "), message
    assert phrase in message, message


def test_missing_and_unknown_columns_list_the_accepted_sets():
    for text in ("freq_hz,re\n", "freq_hz,re,im,foo\n"):
        message = _error(text)
        assert "'config,freq_hz,re,im' or 'config,freq_hz,mag_db,phase_deg' or 'config,freq_hz,mag,phase_deg'" in message


def test_error_line_counts_physical_lines_with_multiline_names_and_cr_endings():
    text = 'config,freq_hz,re,im\n"two\nlines",1,1,1\n"two\nlines",2,1,1\nb,x,1,1\n'
    assert _error(text).startswith("FRF file 'j3.csv', line 6: column 'freq_hz': 'x' is not a number")
    assert _error("config,freq_hz,re,im\ra,1,1,1\ra,-3,1,1\r").startswith("FRF file 'j3.csv', line 3: frequency -3.0")


def test_size_limit_is_checked_before_reading(tmp_path):
    path = tmp_path / "big.csv"
    path.write_text(GOOD)
    assert FRFData.from_csv(path, max_bytes=len(GOOD)).names == ["a"]
    with pytest.raises(ValueError, match=r"FRF file 'big.csv' is \d+ bytes, over the 50 bytes limit"):
        FRFData.from_csv(path, max_bytes=50)
    with pytest.raises(ValueError, match=r"FRF file 'up.csv' is \d+ bytes, over the 50 bytes limit"):
        FRFData.from_text(GOOD.encode(), "up.csv", max_bytes=50)
    # One constant, one wording: 20 MiB as docs/formats.md says (issue 10: the dashboard said 21 MB).
    assert MAX_FRF_BYTES == 20 * 1024 * 1024 and size_text(MAX_FRF_BYTES) == "20 MiB"
    assert "over the 20 MiB limit" in too_large_message("x.csv", MAX_FRF_BYTES + 1)


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-le", "utf-16-be"])
def test_utf16_file_is_named_as_such_not_binary(tmp_path, encoding):
    # With or without a byte-order mark: say it is UTF-16 and how to save it (issue 10, item 6).
    path = tmp_path / "j16.csv"
    path.write_bytes(GOOD.encode(encoding))
    with pytest.raises(ValueError) as info:
        FRFData.from_csv(path)
    message = str(info.value)
    assert message.startswith("FRF file 'j16.csv', line 1: the file is UTF-16 text"), message
    assert "save it as UTF-8" in message and "binary" not in message


def test_unreadable_path_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="FRF file 'nope.csv': cannot read it"):
        FRFData.from_csv(tmp_path / "nope.csv")
    with pytest.raises(ValueError, match="cannot read it"):
        FRFData.from_csv(tmp_path)


def test_writer_refuses_what_would_not_read_back():
    base = _sample()
    with pytest.raises(ValueError, match="leading or trailing whitespace"):
        FRFData.from_arrays(FREQ_B, np.ones(5), names=[" padded"]).to_text()
    with pytest.raises(ValueError, match="metadata key 'has space'"):
        FRFData(base.configs, {"has space": "1"}).to_text()
    with pytest.raises(ValueError, match="line break"):
        FRFData(base.configs, {"note": "a\nb"}).to_text()


# --- property tests ------------------------------------------------------------------------

_finite = st.floats(allow_nan=False, allow_infinity=False)
_names = st.text(min_size=1, max_size=12).filter(lambda s: s == s.strip() and s and "\x00" not in s)
_meta_values = st.text(max_size=20).filter(lambda s: s == s.strip() and not set(s) & {"\r", "\n", "\x00"})


@st.composite
def _datasets(draw) -> FRFData:
    names = draw(st.lists(_names, min_size=1, max_size=4, unique=True))
    freqs, responses = [], []
    for _ in names:
        f = draw(st.lists(st.floats(min_value=1e-300, max_value=1e300), min_size=5, max_size=12, unique=True))
        re = np.array(draw(st.lists(_finite, min_size=len(f), max_size=len(f))))
        im = np.array(draw(st.lists(_finite, min_size=len(f), max_size=len(f))))
        im[(re == 0) & (im == 0)] = 1.0
        freqs.append(np.sort(f))
        responses.append(re + 1j * im)
    thetas = draw(st.lists(st.none() | _finite, min_size=len(names), max_size=len(names)))
    metadata = draw(st.dictionaries(st.from_regex(r"[A-Za-z_][A-Za-z0-9_.\-]{0,8}", fullmatch=True), _meta_values, max_size=4))
    return FRFData.from_arrays(freqs, responses, names, thetas, metadata)


@settings(max_examples=200, deadline=None)
@given(_datasets())
def test_property_any_valid_data_round_trips_exactly(data):
    _assert_identical(data, FRFData.from_text(data.to_text()))
    _assert_identical(data, FRFData.from_text(data.to_text().encode("utf-8")))


_tokens = st.sampled_from(
    ["config", "freq_hz", "re", "im", "mag", "mag_db", "phase_deg", "theta", "a", '"b,c"', "1", "2.5",
     "-1", "0", "nan", "inf", "1e999", "", " ", ";", "\t", '"', "#", "# k: v", "\x00", "\ufeff", "\r"]
)
_fuzz_lines = st.lists(st.lists(_tokens, max_size=6).map(",".join), max_size=12).map("\n".join)




@st.composite
def _mutated_files(draw) -> str:
    """A valid file with one stretch replaced by random text, to reach the deeper checks."""
    text = draw(_datasets()).to_text()
    start = draw(st.integers(0, len(text)))
    stop = draw(st.integers(start, min(len(text), start + 8)))
    return text[:start] + draw(st.text(max_size=4) | _tokens) + text[stop:]


@settings(max_examples=200, deadline=None)
@given(st.one_of(st.text(), st.binary(), _fuzz_lines, _fuzz_lines.map(lambda t: "freq_hz,re,im\n" + t), _mutated_files()))
def test_property_arbitrary_input_parses_or_raises_value_error(blob):
    try:
        data = FRFData.from_text(blob, "fuzz.csv")
    except ValueError as err:
        assert str(err).startswith("FRF file 'fuzz.csv'")
    else:
        assert data.configs and all(c.freq_hz.size >= MIN_POINTS_PER_CONFIG for c in data.configs)

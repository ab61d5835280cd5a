"""Gains files (fjrtune.gains/1 and fjrtune.gains-set/1): round trips and one test per bad-input class."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fjrtune.solver.controller import Controller
from fjrtune.solver.gains import (
    GAINS_FORMAT,
    GAINS_SET_FORMAT,
    MAX_GAINS_BYTES,
    Gains,
    gains_set_to_dict,
    read_gains,
    read_gains_any,
    write_gains,
)

TS = 0.001
# Awkward floats (not exactly representable in short decimal form) to test exactness.
CONT = Controller([1.0 / 3.0, 2.0 ** -40, 1.2345678901234567e12], [1.0, 9.87654321e11, 5.391e13])
DISC = Controller([111046.40212169, -206722.90554245, 95686.15454917], [1.0, 0.05263058, -0.94736941], TS)
SPEC = {"gm": 2.0, "pm_deg": 30.0, "mt": 1.3, "alpha": 0.0, "n": 2, "tau_s": 0.0, "order": 2, "integrator": False, "discrete": False}
ACHIEVED = {"zeta_rad_s": 17.1434, "bandwidth_hz": None, "iterations": 5, "configs": [{"name": "J0.60", "gain_margin": None}]}


def gains(controller: Controller, joint: str | None = None) -> Gains:
    discrete = controller if controller.ts_s is not None else controller.discretize(TS)
    frf = {"source": "x.csv", "sha256": "0" * 64, "configs": ["a", "b"]}
    if joint is not None:
        frf["joint"] = joint
    method = "direct" if controller.ts_s is not None else "tustin"
    return Gains(controller, discrete, method, "fjrtune", SPEC, ACHIEVED, frf)


def assert_same(a: Gains, b: Gains) -> None:
    for x, y in ((a.controller, b.controller), (a.discrete, b.discrete)):
        np.testing.assert_array_equal(x.num, y.num)
        np.testing.assert_array_equal(x.den, y.den)
        assert x.ts_s == y.ts_s
    assert (a.discrete_method, a.method, dict(a.spec), dict(a.achieved), dict(a.frf)) == (
        b.discrete_method,
        b.method,
        dict(b.spec),
        dict(b.achieved),
        dict(b.frf),
    )


@pytest.mark.parametrize("controller", [CONT, DISC], ids=["s", "z"])
def test_write_read_round_trip_exact(tmp_path, controller):
    g = gains(controller)
    path = tmp_path / "g.json"
    write_gains(path, g)
    back = read_gains(path)
    assert_same(g, back)
    doc = json.loads(path.read_text(encoding="utf-8"))
    assert doc["format"] == GAINS_FORMAT
    assert doc["controller"]["variable"] == controller.variable
    assert ("ts" in doc["controller"]) == (controller.ts_s is not None)
    assert doc["discrete"]["ts"] == TS
    # Writing what was read gives the same bytes.
    write_gains(tmp_path / "again.json", back)
    assert (tmp_path / "again.json").read_bytes() == path.read_bytes()


def good_doc() -> dict:
    return gains(DISC).to_dict()


def edit(doc: dict, dotted: str, value=None, delete: bool = False) -> dict:
    *parents, key = dotted.split(".")
    node = doc
    for p in parents:
        node = node[p]
    if delete:
        del node[key]
    else:
        node[key] = value
    return doc


BAD = {
    "missing format": (lambda d: edit(d, "format", delete=True), "'format'"),
    "wrong format": (lambda d: edit(d, "format", "fjrtune.gains/2"), "fjrtune.gains/1"),
    "missing controller": (lambda d: edit(d, "controller", delete=True), "missing 'controller'"),
    "missing discrete": (lambda d: edit(d, "discrete", delete=True), "missing 'discrete'"),
    "controller not object": (lambda d: edit(d, "controller", [1, 2]), "missing 'controller'"),
    "missing variable": (lambda d: edit(d, "controller.variable", delete=True), "controller.variable"),
    "bad variable": (lambda d: edit(d, "controller.variable", "w"), "controller.variable"),
    "missing num": (lambda d: edit(d, "controller.num", delete=True), "controller.num"),
    "empty den": (lambda d: edit(d, "controller.den", []), "controller.den"),
    "missing discrete num": (lambda d: edit(d, "discrete.num", delete=True), "discrete.num"),
    "string coefficient": (lambda d: edit(d, "controller.num", [1.0, "2.0"]), 'value "2.0"; coefficients must be finite numbers'),
    "bool coefficient": (lambda d: edit(d, "discrete.den", [1.0, True]), "value true; coefficients must be finite"),
    "null coefficient": (lambda d: edit(d, "discrete.num", [None]), "value null; coefficients must be finite"),
    "NaN coefficient": (lambda d: edit(d, "controller.den", [1.0, float("nan")]), "value nan; coefficients must be finite"),
    # Issue 10, items 5-6: each of these was a traceback or a message about Python's dict().
    "400-digit coefficient": (lambda d: edit(d, "discrete.num", [10**400]), "characters); coefficients must be finite"),
    "400-digit ts": (lambda d: edit(d, "discrete.ts", 10**400), "discrete.ts must be a positive sample time"),
    "overflowing normalization": (lambda d: edit(edit(d, "discrete.num", [1e308]), "discrete.den", [1e-300, 1.0]), "overflow when divided by den[0] = 1e-300"),
    "many coefficients": (lambda d: edit(d, "discrete.den", [1.0] * 1000), "1000 coefficients, at most 16"),
    "achieved number": (lambda d: edit(d, "achieved", 5), "'achieved' must be a JSON object {...}, got 5"),
    "spec list": (lambda d: edit(d, "spec", [1, 2]), "'spec' must be a JSON object {...}, got [1, 2]"),
    "spec string": (lambda d: edit(d, "spec", "abc"), "'spec' must be a JSON object {...}, got \"abc\""),
    "frf list": (lambda d: edit(d, "frf", []), "'frf' must be a JSON object"),
    "missing ts for z": (lambda d: edit(d, "controller.ts", delete=True), "controller.ts"),
    "zero ts": (lambda d: edit(d, "discrete.ts", 0), "discrete.ts must be a positive"),
    "negative ts": (lambda d: edit(d, "controller.ts", -0.001), "controller.ts must be a positive"),
    "string ts": (lambda d: edit(d, "discrete.ts", "0.001"), "discrete.ts"),
    "improper controller": (lambda d: edit(d, "controller.num", [1.0, 2.0, 3.0, 4.0]), "improper"),
    "not an object": (lambda d: [d], "expected a JSON object"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_read_gains_bad_content(tmp_path, case):
    change, words = BAD[case]
    path = tmp_path / "bad.json"
    # json.dumps writes a NaN as the token NaN, which json.loads accepts: the reader must refuse it.
    path.write_text(json.dumps(change(good_doc())), encoding="utf-8")
    with pytest.raises(ValueError) as info:
        read_gains(path)
    message = str(info.value)
    assert "bad.json" in message and words in message, message
    assert message.count("bad.json") == 1, message  # the prefix is not repeated (issue 10, item 6)


def test_read_gains_null_blocks_are_empty(tmp_path):
    path = tmp_path / "g.json"
    path.write_text(json.dumps(edit(edit(good_doc(), "spec", None), "achieved", delete=True)), encoding="utf-8")
    g = read_gains(path)
    assert g.spec == {} and g.achieved == {}


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"[" * 100000, "nested too deeply"),
        (b'{"format": ' + b"1" * 5000 + b"}", "invalid JSON"),  # past Python's int-string limit
        ('{"a": 1}'.encode("utf-16"), "not UTF-8 text; save it as UTF-8"),
    ],
)
def test_read_gains_hostile_json(tmp_path, content, words):
    path = tmp_path / "evil.json"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=words) as info:
        read_gains(path)
    assert len(str(info.value)) < 300


def test_read_gains_folder_is_named(tmp_path):
    (tmp_path / "sub.json").mkdir()
    with pytest.raises(ValueError, match="'.*sub.json' is a folder, not a file"):
        read_gains(tmp_path / "sub.json")


def test_read_gains_invalid_json_names_line(tmp_path):
    path = tmp_path / "broken.json"
    text = json.dumps(good_doc(), indent=2).splitlines()
    text[5] = text[5] + " oops"
    path.write_text("\n".join(text), encoding="utf-8")
    with pytest.raises(ValueError, match=r"broken\.json', line 6: invalid JSON"):
        read_gains(path)


def test_read_gains_not_utf8(tmp_path):
    path = tmp_path / "latin.json"
    path.write_bytes(b'{"format": "fjrtune.gains/1", "method": "caf\xe9"}')
    with pytest.raises(ValueError, match="not UTF-8"):
        read_gains(path)


def test_read_gains_missing_file(tmp_path):
    with pytest.raises(ValueError, match="cannot be read"):
        read_gains(tmp_path / "nope.json")


def test_read_gains_oversize(tmp_path):
    # A file one byte over the limit (spaces: valid JSON whitespace, cheap to write) is refused
    # before it is parsed.
    path = tmp_path / "big.json"
    body = json.dumps(good_doc()).encode("utf-8")
    path.write_bytes(body + b" " * (MAX_GAINS_BYTES + 1 - len(body)))
    with pytest.raises(ValueError, match="over the"):
        read_gains(path)
    # At the limit it reads.
    path.write_bytes(body + b" " * (MAX_GAINS_BYTES - len(body)))
    assert read_gains(path).controller.ts_s == TS


def test_read_gains_any_single(tmp_path):
    path = tmp_path / "j3.json"
    write_gains(path, gains(CONT, joint="3"))
    out = read_gains_any(path)
    assert list(out) == [3]
    assert_same(out[3], gains(CONT, joint="3"))
    write_gains(path, gains(CONT, joint="sample"))
    assert list(read_gains_any(path)) == [None]
    write_gains(path, gains(CONT))
    assert list(read_gains_any(path)) == [None]


def test_read_gains_any_set(tmp_path):
    joints = {2: gains(DISC), 1: gains(CONT)}
    doc = gains_set_to_dict(joints)
    assert doc["format"] == GAINS_SET_FORMAT and list(doc["joints"]) == ["1", "2"]
    path = tmp_path / "set.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    out = read_gains_any(path)
    assert sorted(out) == [1, 2]
    for j in (1, 2):
        assert_same(out[j], joints[j])


@pytest.mark.parametrize(
    ("joints", "words"),
    [
        ({}, "'joints' must be"),
        ([1], "'joints' must be"),
        ({"x": {}}, 'joint key "x" must be a joint number'),
        ({"\uff13": {}}, "must be a joint number"),  # a full-width 3: isdigit() but not a joint key
        ({"1" * 400: {}}, r"characters\) must be a joint number"),
        ({"1": {"format": "nope"}}, "joint 1"),
        # "3" and "03" both mean joint 3: refused instead of the second silently winning (issue 10, item 7).
        ({"3": good_doc(), "03": good_doc()}, 'joint keys "3" and "03" both mean joint 3; keep one'),
    ],
)
def test_read_gains_any_bad_set(tmp_path, joints, words):
    path = tmp_path / "set.json"
    path.write_text(json.dumps({"format": GAINS_SET_FORMAT, "joints": joints}), encoding="utf-8")
    with pytest.raises(ValueError, match=words):
        read_gains_any(path)


# --- the signals block: units of e and u, the sign convention (issue 20, item 5) ---------------


def test_a_gains_file_states_the_units_of_e_and_u_and_the_signs(tmp_path):
    path = tmp_path / "g.json"
    write_gains(path, gains(DISC))
    signals = json.loads(path.read_text(encoding="utf-8"))["signals"]
    # the FRF formats' units (docs/formats.md): link angle in rad per motor torque in Nm
    assert (signals["e"], signals["u"]) == ("rad", "Nm")
    assert "e = r - y" in signals["convention"] and "u = C e" in signals["convention"]
    assert dict(read_gains(path).signals) == signals


def test_the_signals_follow_the_data_s_units_and_an_old_file_gets_the_formats_units():
    from fjrtune.solver.gains import signals_block

    assert (signals_block("deg / Nm")["e"], signals_block("deg / Nm")["u"]) == ("deg", "Nm")
    assert (signals_block("dB")["e"], signals_block(None)["u"]) == ("rad", "Nm")  # not output/input: the formats'
    old = good_doc()
    del old["signals"]  # written before the block existed
    assert dict(Gains.from_dict(old).signals) == signals_block()


def test_a_bad_signals_entry_is_refused_with_its_key():
    with pytest.raises(ValueError, match=r"gains: signals\.u is 5; it must be a short text such as 'Nm'"):
        Gains.from_dict(edit(good_doc(), "signals.u", 5))


def test_gains_from_an_upload_s_bytes_read_like_a_file_and_refuse_like_one():
    from fjrtune.solver.gains import read_gains_bytes

    content = json.dumps(gains_set_to_dict({3: gains(DISC, "3")})).encode()
    [(joint, back)] = read_gains_bytes(content, "set.json").items()
    assert joint == 3
    assert_same(back, gains(DISC, "3"))
    with pytest.raises(ValueError, match=r"gains file 'bad.json', line 2: invalid JSON"):
        read_gains_bytes(b'{\n"format": }', "bad.json")
    with pytest.raises(ValueError, match=r"gains file 'big.json' is \d+ bytes, more than a gains file's"):
        read_gains_bytes(b" " * (MAX_GAINS_BYTES + 1), "big.json")

"""``fjrtune synth``: exit status 0 / 2 / 3 (issue 2 section 6), the summary, the gains file, and
one-line messages without a traceback."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from fjrtune.app.cli import main
from fjrtune.app.exit_codes import ExitCode
from fjrtune.solver.frf import FRFData
from fjrtune.solver.gains import read_gains

SAMPLE_CONFIGS = ["J0.60", "J0.87", "J1.86", "J5.50"]  # static_data/sample_frf.csv


def test_exit_codes_are_the_issue_s():
    assert (ExitCode.OK, ExitCode.BAD_INPUT, ExitCode.NOT_MET) == (0, 2, 3)


def test_synth_flags_are_spec_s_fields():
    # one flag per field of Spec, its default Spec's own (the CLI does not repeat them)
    from dataclasses import fields

    from fjrtune.app.cli import build_parser
    from fjrtune.solver.specs import Spec

    args = build_parser().parse_args(["synth"])
    assert Spec(**{f.name: getattr(args, f.name) for f in fields(Spec)}) == Spec()
    args = build_parser().parse_args(["synth", "--pm", "35", "--tau", "0.01", "--stiffness", "3"])
    assert (args.pm_deg, args.tau_s, args.stiffness) == (35.0, 0.01, 3.0)


def test_synth_on_bundled_sample_writes_gains(tmp_path, capsys):
    out_path = tmp_path / "gains.json"
    assert main(["synth", "-o", str(out_path)]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    assert "zeta =" in out and "rad/s" in out
    lines = out.splitlines()
    for name in SAMPLE_CONFIGS:
        rows = [line for line in lines if line.startswith(name)]
        assert len(rows) == 1, (name, out)
        assert rows[0].rstrip().endswith("yes")  # stable
    assert f"gains written to {out_path}" in out
    gains = read_gains(out_path)
    assert gains.controller.variable == "s" and gains.discrete.ts_s == 0.001
    doc = json.loads(out_path.read_text(encoding="utf-8"))
    assert doc["frf"]["configs"] == SAMPLE_CONFIGS and doc["frf"]["source"] == "sample_frf.csv"
    assert [c["name"] for c in doc["achieved"]["configs"]] == SAMPLE_CONFIGS
    # The printed zeta is the file's.
    assert f"zeta = {doc['achieved']['zeta_rad_s']:.4g} rad/s" in out


def bad_csv(tmp_path) -> str:
    path = tmp_path / "bad.csv"
    path.write_text("config,freq_hz,re,im\na,1.0,1.0,0.0\na,-2.0,1.0,0.0\n", encoding="utf-8")
    return str(path)


def binary_file(tmp_path) -> str:
    path = tmp_path / "blob.csv"
    path.write_bytes(bytes(range(256)) * 4)
    return str(path)


BAD_INPUTS = {
    "missing file": (lambda tmp: [str(tmp / "nope.csv")], "nope.csv"),
    "bad csv": (lambda tmp: [bad_csv(tmp)], "bad.csv"),
    "binary file": (lambda tmp: [binary_file(tmp)], "blob.csv"),
    "gm 0.5": (lambda tmp: ["--gm", "0.5"], "g_m"),
    "pm 95": (lambda tmp: ["--pm", "95"], "(0, 90)"),
    "gm cos pm": (lambda tmp: ["--gm", "1.1", "--pm", "40"], "g_m cos(phi_m) > 1"),
    "mt -1": (lambda tmp: ["--mt", "-1"], "M_t"),
    "alpha -1": (lambda tmp: ["--alpha", "-1"], "alpha"),
    "n -1": (lambda tmp: ["--n", "-1"], "roll-off order"),
    "tau -1": (lambda tmp: ["--tau", "-1"], "tau"),
    "order -1": (lambda tmp: ["--order", "-1"], "order"),
    "ts 0": (lambda tmp: ["--ts", "0"], "sample time"),
    "gm nan": (lambda tmp: ["--gm", "nan"], "finite"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, case):
    make, words = BAD_INPUTS[case]
    assert main(["synth", *make(tmp_path)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.startswith("fjrtune synth: ") and err.endswith("\n") and err.count("\n") == 1, err
    assert words in err and "Traceback" not in err


@pytest.mark.parametrize("args", [["--gm", "two"], ["--order", "2.5"], ["--method", "magic"], ["--bogus"]])
def test_unparsable_arguments_exit_2(capsys, args):
    with pytest.raises(SystemExit) as info:
        main(["synth", *args])
    assert info.value.code == 2
    err = capsys.readouterr().err
    # One line; argparse reports unknown options from the top-level parser ("fjrtune: error:").
    assert err.startswith(("fjrtune synth: error:", "fjrtune: error:")) and err.count("\n") == 1, err
    assert "--help'" in err and "Traceback" not in err


def test_unmeetable_spec_exits_3_with_diagnosis(capsys):
    # M_t = 0.9 < 1 cannot hold where |T| -> 1 (low frequencies): a spec that cannot be met.
    assert main(["synth", "--mt", "0.9"]) == 3
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert err.startswith("fjrtune synth: the spec cannot be met: ")
    assert "W_T" in err and "M_t" in err


def test_unwritable_output_exits_2(tmp_path, capsys):
    # -o into a directory that does not exist: refused before the design, in one line
    frf = FRFData.from_csv(_sample_path())
    small = tmp_path / "small.csv"
    FRFData.from_arrays(
        [c.freq_hz[::4] for c in frf.configs], [c.response[::4] for c in frf.configs], names=frf.names, thetas=frf.thetas
    ).to_csv(str(small))
    assert main(["synth", str(small), "-o", str(tmp_path / "no" / "such" / "dir" / "g.json")]) == 2
    err = capsys.readouterr().err
    assert "cannot write -o" in err and "does not exist" in err and err.count("\n") == 1


def _sample_path():
    from fjrtune.app.cli import SAMPLE_FRF, bundled_path

    return bundled_path(SAMPLE_FRF)


def test_real_subprocess(tmp_path):
    # The installed console script, as a user runs it: exit status and a clean stderr.
    exe = shutil.which("fjrtune")
    cmd = [exe] if exe else [sys.executable, "-m", "fjrtune.app.cli"]
    out_path = tmp_path / "g.json"
    proc = subprocess.run([*cmd, "synth", "-o", str(out_path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "Warning" not in proc.stderr, proc.stderr
    assert read_gains(out_path).discrete.ts_s == 0.001
    proc = subprocess.run([*cmd, "synth", "--pm", "95"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr


@pytest.mark.parametrize("extra", [[], ["--no-robot"]])
def test_serve_prints_its_url_and_serves_the_page(extra):
    # The README's main command, as a user starts it: it binds loopback, prints the URL and answers.
    import socket
    import urllib.request

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "fjrtune.app.cli", "serve", "--port", str(port), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        line = ""
        for _ in range(40):  # viser's own banner comes first
            line = proc.stdout.readline()
            if not line or line.startswith("fjrtune dashboard"):
                break
        assert f"fjrtune dashboard on http://127.0.0.1:{port}" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        assert "joints: 1 (joint1.csv)" in line and "7 (joint7.csv)" in line
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=30) as resp:
            assert resp.status == 200 and b"<html" in resp.read(2000).lower()
    finally:
        proc.terminate()
        proc.communicate(timeout=30)  # also closes the pipes


def test_serve_refuses_frf_too_large_to_design_before_starting(tmp_path, capsys):
    # The --frf files are checked against the design limits before the server starts (issue 10).
    import socket

    from fjrtune.solver.limits import MAX_CONFIGS

    path = tmp_path / "many.csv"
    path.write_text("config,freq_hz,re,im\n" + "".join(f"c{k},{f},1.0,0.5\n" for k in range(MAX_CONFIGS + 1) for f in range(1, 6)),
                    encoding="utf-8")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["serve", "--port", str(port), "--frf", str(path)]) == ExitCode.BAD_INPUT
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert f"fjrtune serve: FRF file 'many.csv': {MAX_CONFIGS + 1} configurations, at most {MAX_CONFIGS}" in err

"""The measure subcommand and argument errors (exit code 2, message on stderr)."""

import json

import numpy as np
import pytest

from fjrtune.app import robot_commands
from fjrtune.robot import configurations
from fjrtune.robot.controllers import load_controllers
from fjrtune.solver.controller import Controller
from fjrtune.solver.frf import FRFData
from fjrtune.solver.gains import Gains


def test_measure_writes_the_frf_csv(tmp_path, capsys):
    out = tmp_path / "j7.csv"
    assert robot_commands.run(["measure", "--joint", "7", "--configs", "1", "--seed", "2", "-o", str(out)]) == 0
    frf = FRFData.from_csv(out)
    assert frf.joint == "7" and frf.metadata["units"] == "rad/Nm" and frf.ts_s == 0.001
    c = frf.configs[0]
    assert 150 <= c.freq_hz.size <= 300 and c.freq_hz[0] == 0.1 and c.freq_hz[-1] == 100.0
    assert c.theta is not None and c.theta > 0
    q = configurations.pose(frf, c.name)
    assert q is not None and q.shape == (7,)
    assert "joint 7: 1 configurations" in capsys.readouterr().out


def test_argument_errors_exit_2(capsys):
    assert robot_commands.run(["measure", "--joint", "9", "-o", "x.csv"]) == 2
    assert "invalid choice" in capsys.readouterr().err
    assert robot_commands.run(["compare", "--transition", "abc"]) == 2
    assert "is not a number" in capsys.readouterr().err
    assert robot_commands.run(["simulate", "--method", "magic"]) == 2


def test_bundled_frfs_are_complete():
    from fjrtune.robot._bundled import load_frf

    for joint in range(1, 8):
        frf = load_frf(joint)
        assert frf.joint == str(joint) and 6 <= len(frf.configs) <= 10
        assert all(150 <= c.freq_hz.size <= 300 for c in frf.configs)
        th = np.array(frf.thetas, dtype=float)
        assert np.all(th > 0)
    assert max(load_frf(1).thetas) / min(load_frf(1).thetas) > 20


def test_gains_folder_joint_from_file_name_or_frf_joint(tmp_path):
    # joint<J>.json names the joint when frf.joint is no number (synth on the bundled sample writes
    # "sample"); a number that disagrees with the name is refused naming both (issue 10, item 7).
    c = Controller([1.0, -0.9], [1.0, -0.5], 0.001)
    for joint, frf_joint in ((2, "sample"), (5, "5"), (6, None)):
        frf = {} if frf_joint is None else {"joint": frf_joint}
        (tmp_path / f"joint{joint}.json").write_text(json.dumps(Gains(c, c, "direct", frf=frf).to_dict()), encoding="utf-8")
    assert sorted(load_controllers(tmp_path)) == [2, 5, 6]
    (tmp_path / "joint7.json").write_text(json.dumps(Gains(c, c, "direct", frf={"joint": "4"}).to_dict()), encoding="utf-8")
    with pytest.raises(ValueError, match="joint7.json' is named for joint 7 but holds the gains of joint 4"):
        load_controllers(tmp_path)
    single = tmp_path / "loose.json"
    single.write_text(json.dumps(Gains(c, c, "direct", frf={"joint": "sample"}).to_dict()), encoding="utf-8")
    with pytest.raises(ValueError, match="its frf.joint is 'sample', not a joint number, so the joint is unknown"):
        load_controllers(single)

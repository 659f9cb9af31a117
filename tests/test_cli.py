"""The ddpp command: place and derive (compare is in test_study.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from problems import A1, B1, random_closed_loop

from ddpp_opt.cli import main, parse_poles


def run_json(capsys, argv):
    code = main(argv + ["--json"])
    out = capsys.readouterr().out
    return code, json.loads(out)  # exactly one JSON object on stdout


def test_derive_json_is_the_3_31_model(capsys):
    code, d = run_json(capsys, ["derive", "robot-3d", "--preset", "chapter3", "--h", "0.1"])
    assert code == 0
    A, B = np.array(d["A"]), np.array(d["B"])
    assert A.shape == (6, 6) and B.shape == (6, 2) and d["h"] == 0.1
    assert d["states"] == ["theta_w", "theta_b", "dtheta_w", "dtheta_b", "phi", "dphi"]  # (3.25)
    assert np.abs(A[:4, :4] - A1).max() < 5e-5 and np.abs(B[:4, :1] - B1).max() < 5e-5
    assert np.allclose(A[:4, 4:], 0) and np.allclose(B[4:, 0], 0)  # decoupled (3.29)


def test_derive_text_and_errors(capsys):
    assert main(["derive", "robot-2d", "--preset", "chapter2-fit", "--h", "0.01"]) == 0
    assert "eig(A)" in capsys.readouterr().out
    code, d = run_json(capsys, ["derive", "robot-3d", "--preset", "nope", "--h", "0.1"])
    assert code == 2 and "chapter3" in d["error"]


def test_place_csv_text_and_json(tmp_path, capsys):
    A, B, _, traj = random_closed_loop(3, 1, seed=0)
    path = traj.save(tmp_path / "log.csv")
    code, d = run_json(capsys, ["place", str(path), "--poles", "0.1, 0.2, 0.3"])
    assert code == 0 and d["status"] == "optimal"
    assert np.allclose(np.array(d["A"]), A, atol=1e-8)
    assert main(["place", str(path), "--poles", "0.1,0.2,0.3", "--method", "tls"]) == 0
    assert "status: optimal" in capsys.readouterr().out


@pytest.mark.parametrize("argv,match", [
    (["--poles", "0.1,x"], "--poles: expected comma-separated numbers"),
    (["--poles", "0.1,0.2"], "poles: expected 3 poles"),
    (["--poles", "0.1,0.2,0.3", "--method", "magic"], "method: unknown formulation"),
    (["--poles", "0.1,0.2,0.3", "--option", "lam"], "--option: expected KEY=VALUE"),
    (["--poles", "0.1,0.2,0.3", "--prefilter", "two"], "invalid int value"),
])
def test_place_errors_exit_2_with_json_error(tmp_path, capsys, argv, match):
    _, _, _, traj = random_closed_loop(3, 1, seed=0)
    path = traj.save(tmp_path / "log.npz")
    code, d = run_json(capsys, ["place", str(path)] + argv)
    assert code == 2 and match in d["error"]


def test_parse_poles():
    assert parse_poles("0.9+0.05j, 0.9-0.05j,0.8") == [0.9 + 0.05j, 0.9 - 0.05j, 0.8]


def test_console_script_no_traceback(tmp_path):
    res = subprocess.run([sys.executable, "-m", "ddpp_opt.cli", "place", str(tmp_path / "x.csv"),
                          "--poles", "0.1"], capture_output=True, text=True)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.startswith("ddpp: error: path: cannot read CSV file")

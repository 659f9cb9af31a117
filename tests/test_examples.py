"""Every example runs (smoke tests with small sizes) and prints what it promises."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

CASES = {
    "table_3_1_linear.py": (["--seeds", "2"], "(d) TLS+PF"),
    "table_3_1.py": (["--seeds", "2"], "(e) TLS+PF chirp"),
    "chapter_2_intervals.py": (["--seeds", "1"], "LS noiseless     90"),
    "derive_robot.py": ([], "eig(A)"),
    "place_from_csv.py": (["{tmp}/log.csv"], "method: eiv (measurement noise found"),
    "compare_solvers.py": (["--seeds", "1"], "TLS casadi/IPOPT"),
    "codegen_robot.py": (["--out", "{tmp}/c", "--quick"], "generated ddpp_step.c"),
}


def test_every_example_is_covered():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_example_runs(name, tmp_path):
    args, expected = CASES[name]
    args = [a.format(tmp=tmp_path) for a in args]
    res = subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True,
                         text=True, cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr
    assert expected in res.stdout

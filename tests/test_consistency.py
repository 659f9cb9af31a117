"""Consistency of the package itself (issue 14, deliverable 6): doctests collected by pytest,
docstrings that point only at files that exist, statuses through the one Status enum, progress
bars from tqdm on stderr only."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from ddpp_opt import study
from ddpp_opt.result import Status

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "ddpp_opt"
SOURCES = sorted(PACKAGE.rglob("*.py"))


def test_doctests_are_collected(pytestconfig):
    """Every module with a docstring example (>>>) has its doctests collected by a plain
    ``python -m pytest`` from the repository root (also without MPLBACKEND)."""
    assert "ddpp_opt" in pytestconfig.getini("testpaths")
    with_examples = {str(f.relative_to(ROOT)) for f in SOURCES
                     if re.search(r"^\s*>>> ", f.read_text(), re.M)}
    assert len(with_examples) >= 3  # place, OnlineEstimator, derive (16 examples)
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    res = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q",
                          "-p", "no:cacheprovider", "ddpp_opt"],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    collected = {line.split("::")[0] for line in res.stdout.splitlines() if "::" in line}
    assert with_examples <= collected, with_examples - collected


# output files the code writes (not files of the repository)
_OUTPUTS = {"summary.md", "table.md", "bench.md"}
_PREFIXED = re.compile(r"(?<![\w/.-])((?:docs|formulations|tests|benchmarks|examples)/[\w.*/-]+)")
_MARKDOWN = re.compile(r"(?<![\w/.*-])([\w.-]+\.md)\b")


def _references() -> list[tuple[str, int, str]]:
    refs = []
    for f in SOURCES:
        for i, line in enumerate(f.read_text().splitlines(), 1):
            where = (str(f.relative_to(ROOT)), i)
            refs += [(*where, m.group(1).rstrip(".")) for m in _PREFIXED.finditer(line)]
            refs += [(*where, m.group(1)) for m in _MARKDOWN.finditer(line)
                     if "/" not in m.group(1) and m.group(1) not in _OUTPUTS]
    return refs


def test_file_references_exist():
    """Paths cited in ddpp_opt/ (docs/..., formulations/..., tests/..., benchmarks/...,
    examples/..., and bare *.md names, which must be at the root or in docs/) exist."""
    refs = _references()
    assert any(r[2] == "docs/reliability.md" for r in refs)  # the scan finds something
    missing = []
    for path, line, ref in refs:
        if "/" in ref:
            ok = any(ROOT.glob(ref.rstrip("/"))) if "*" in ref else (ROOT / ref).exists()
        else:
            ok = (ROOT / ref).exists() or (ROOT / "docs" / ref).exists()
        if not ok:
            missing.append(f"{path}:{line}: {ref}")
    assert not missing, "\n".join(missing)


SMALL = """
title = "small"
seeds = 1
[plant]
A = [[1.1, 0.1], [0.0, 0.9]]
B = [[0.0], [1.0]]
h = 0.1
[experiment]
steps = 40
gain = [[-0.5, -0.5]]
excitation = { kind = "uniform", low = -1.0, high = 1.0 }
[[subsystem]]
name = "1"
poles = [0.3, 0.4]
[[column]]
label = "LS"
method = "ls"
[[column]]
label = "TLS"
method = "tls"
"""


def small_spec(tmp_path: Path) -> study.Spec:
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return study.load_spec(path)


@pytest.mark.parametrize("progress", [True, False])
def test_study_progress_bar_on_stderr_only(tmp_path, capsys, progress):
    result = study.run_study(small_spec(tmp_path), progress=progress)
    assert result.computed == 2
    out, err = capsys.readouterr()
    assert out == ""
    if progress:  # tqdm: count, elapsed and rate
        assert "2/2" in err and "unit" in err and "100%" in err
    else:
        assert err == ""


@pytest.mark.parametrize("show", [True, False])
def test_bench_phase_bar(capsys, show):
    from ddpp_opt.cli import _bar

    with _bar(show, "phase", total=2) as progress:
        progress("first case")
        progress("second case")
    out, err = capsys.readouterr()
    assert out == ""
    if show:
        assert "phase" in err and "2/2" in err and "second case" in err
    else:
        assert err == ""


def test_summarize_counts_through_status(tmp_path):
    spec = small_spec(tmp_path)
    statuses = [s.value for s in Status] + ["no-such-status"]  # cached records hold strings
    sub = spec.subsystems[0].name
    records = [{"unit": [0, None, k],
                "subsystems": {sub: {"metrics": {"dA": 1.0}, "status": st, "message": ""}}}
               for k, st in enumerate(statuses)]
    result = study.StudyResult(spec, records, len(records), 0.0, len(records), 0)
    row = next(r for r in study.summarize(result) if r["subsystem"] == sub)
    assert row["suspect"] == 1
    # failed: everything but optimal, inaccurate and suspect, unknown strings included
    assert row["failed"] == len(statuses) - 3
    assert row["failed"] == sum(not (Status(s).ok or Status(s) is Status.SUSPECT)
                                for s in statuses[:-1]) + 1

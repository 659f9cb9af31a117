"""Comparison studies: spec validation, the Table 3.1 and chapter 2 reproductions, caching,
Dask, outputs."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ddpp_opt import study
from ddpp_opt.cli import main
from ddpp_opt.errors import SpecError

ROOT = Path(__file__).resolve().parent.parent
SPECS = ROOT / "formulations"

SMALL = """
title = "small"
seeds = 3
[plant]
A = [[1.1, 0.1], [0.0, 0.9]]
B = [[0.0], [1.0]]
h = 0.1
[experiment]
steps = 60
gain = [[-0.5, -0.5]]
noise_std = [1e-3, 1e-3]
excitation = { kind = "uniform", low = -1.0, high = 1.0 }
[window]
start = 5
length = 40
[[subsystem]]
name = "1"
poles = [0.3, 0.4]
[[column]]
label = "LS"
method = "ls"
[[column]]
label = "TLS+PF"
method = "tls"
prefilter = 3
"""


def numbers(records):
    """The records without the (run-dependent) solver times."""
    return [{**r, "subsystems": {k: {**v, "metrics": {m: x for m, x in v["metrics"].items()
                                                      if m != "solve_ms"}}
                                 for k, v in r["subsystems"].items()}} for r in records]


def small(tmp_path: Path, text: str = SMALL) -> Path:
    path = tmp_path / "small.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("edit,match", [
    (('method = "ls"', 'method = "lss"'), r"column\[0\]\.method: unknown formulation 'lss'"),
    (("steps = 60\n", ""), r"experiment\.steps: missing required key"),
    (("seeds = 3", 'seeds = "three"'), "seeds: expected int, got str"),
    (("prefilter = 3", "prefilter = 3\nfoo = 1"), r"column\[1\]: unknown key\(s\) \['foo'\]"),
    (('kind = "uniform"', 'kind = "sine"'), r"experiment\.excitation\.kind: unknown excitation"),
    (("h = 0.1", "h = 0.1\n[sweep]\nparameter = 'x'\nvalues = [1]"), "sweep.parameter"),
    (("poles = [0.3, 0.4]", "poles = [0.3, 'a']"), r"subsystem\[0\]\.poles"),
    (('method = "ls"', 'method = "ls"\noptions = { lam = 1 }'), r"column\[0\]: options"),
])
def test_bad_specs_name_the_key(tmp_path, edit, match):
    path = small(tmp_path, SMALL.replace(*edit, 1))
    with pytest.raises(SpecError, match=match):
        study.load_spec(path)


def test_bad_spec_cli_one_line_exit_2(tmp_path, capsys):
    path = small(tmp_path, SMALL.replace('method = "ls"', 'method = "lss"'))
    assert main(["compare", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "column[0].method" in err[0] and "Traceback" not in err[0]
    assert main(["compare", str(path), "--json"]) == 2
    out = capsys.readouterr().out
    assert "column[0].method" in json.loads(out)["error"]
    assert main(["compare", str(tmp_path / "missing.toml"), "--json"]) == 2
    assert "cannot read" in json.loads(capsys.readouterr().out)["error"]


def test_outputs_and_json(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["compare", str(small(tmp_path)), "--out", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["seeds"] == 3 and d["computed"] == 6 and len(d["columns"]) == 2
    col = d["columns"][0]
    assert set(col) >= {"label", "subsystem", "median", "q25", "q75", "printed"}
    assert set(col["median"]) >= {"dlambda_Ad", "dA", "dB", "dlambda_A", "dG"}
    assert col["q25"]["dA"] <= col["median"]["dA"] <= col["q75"]["dA"]
    rows = (out / "results.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * 2 * 1 * len(study.STUDY_METRICS)
    assert any(",solve_ms," in row for row in rows)
    assert re.search(r"\| TLS\+PF( \(\d+ suspect\))? \| 1 \|", (out / "table.md").read_text())
    for png in ("poles-1.png", "responses.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cache_resumes_without_recomputing(tmp_path):
    spec = study.load_spec(small(tmp_path))
    first = study.run_study(spec, seeds=2, out=tmp_path / "o")
    assert (first.computed, first.cached) == (4, 0)
    more = study.run_study(spec, seeds=3, out=tmp_path / "o")
    assert (more.computed, more.cached) == (2, 4)
    fresh = study.run_study(spec, seeds=3)
    assert numbers(more.records) == numbers(json.loads(json.dumps(fresh.records)))
    cache = sorted((tmp_path / "o" / "cache").rglob("*.json"))
    cache[0].write_text("{broken")  # a damaged entry is recomputed, not trusted
    assert study.run_study(spec, seeds=3, out=tmp_path / "o").computed == 1


def test_killed_run_resumes(tmp_path):
    spec = small(tmp_path, SMALL.replace("seeds = 3", "seeds = 400"))
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "ddpp_opt.cli", "compare", str(spec), "--out", str(out),
           "--json", "--no-figures"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and len(list(out.rglob("seed*.json"))) < 20:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list(out.rglob("seed*.json")))
    assert 20 <= done < 800
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    d = json.loads(res.stdout)
    assert d["cached"] >= done and d["computed"] + d["cached"] == 800


def test_workers_and_dask_give_the_same_numbers(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = study.load_spec(small(tmp_path))
    local = study.run_study(spec, seeds=3)
    pool = study.run_study(spec, seeds=3, workers=2)
    assert numbers(pool.records) == numbers(local.records)
    with (distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                   dashboard_address=None) as cluster,
          distributed.Client(cluster) as client):
        dask = study.run_study(spec, seeds=3, scheduler=client)
    assert numbers(dask.records) == numbers(local.records)


def rows_by(summary, label, sub="1", sweep=None):
    return next(r for r in summary if r["label"] == label and r["subsystem"] == sub
                and r["sweep"] == sweep)


@pytest.mark.slow
def test_table_3_1_reproduction_100_seeds():
    """Table 3.1 from the nonlinear 3D robot: (b)-(d) within 25% of the print (subsystem 1),
    (a) of the printed order, (e) chirp at least 3x worse than (d), initial within rounding."""
    spec = study.load_spec(SPECS / "table-3-1.toml")
    summary = study.summarize(study.run_study(spec, seeds=100, workers=2))
    for label in ("(b) LS", "(c) TLS", "(d) TLS+PF"):
        row = rows_by(summary, label)
        for metric in ("dlambda_Ad", "dA", "dB"):
            assert row["median"][metric] == pytest.approx(row["printed"][metric], rel=0.25), \
                (label, metric)
    a = rows_by(summary, "(a) LS noiseless")["median"]["dlambda_Ad"]
    assert 1e-4 < a < 1e-2
    e = rows_by(summary, "(e) TLS+PF chirp")["median"]["dlambda_Ad"]
    assert e >= 3 * rows_by(summary, "(d) TLS+PF")["median"]["dlambda_Ad"]
    init = rows_by(summary, "initial")
    for metric, tol in (("dA", 5e-5), ("dB", 2e-4), ("dlambda_A", 5e-4), ("dlambda_Ad", 2e-4)):
        assert init["median"][metric] == pytest.approx(init["printed"][metric], abs=tol)
    assert init["median"]["dG"] == pytest.approx(42.333, rel=0.03)


def test_chapter_2_intervals():
    """Fig. 2.6 noiseless: F_90 within 1e-3 of F_0, model errors falling with i; noise
    degrades the identification (section 2.3, Fig. 2.9)."""
    spec = study.load_spec(SPECS / "chapter-2-intervals.toml")
    summary = study.summarize(study.run_study(spec, seeds=2))
    clean = {i: rows_by(summary, "LS noiseless", "robot", i)["median"] for i in (10, 50, 90)}
    assert clean[90]["dF"] <= 1e-3
    for metric in ("dA", "dB"):
        assert clean[10][metric] > clean[50][metric] > clean[90][metric]
    assert clean[10]["dF"] > 0.1 and clean[10]["x_max"] > clean[90]["x_max"]
    noisy = rows_by(summary, "LS noisy", "robot", 90)["median"]
    assert noisy["dA"] > 1e3 * clean[90]["dA"] and noisy["dF"] > 1e2 * clean[90]["dF"]


@pytest.mark.parametrize("spec", sorted(SPECS.glob("*.toml")))
def test_shipped_specs_parse(spec):
    if spec.name.startswith("chapter-4"):  # an online-run spec (ddpp online)
        from ddpp_opt import online

        assert len(online.load_spec(spec)["runs"]) >= 3
        return
    if spec.name.startswith("real-plants"):  # a battery spec (ddpp battery)
        from ddpp_opt import battery

        assert len(battery.load_spec(spec).plants) >= 5
        return
    parsed = study.load_spec(spec)
    assert parsed.columns and parsed.subsystems


def test_backends_spec_agrees_across_backends():
    """formulations/backends.toml: every backend of a formulation gives the same numbers."""
    summary = study.summarize(study.run_study(study.load_spec(SPECS / "backends.toml"), seeds=2))
    med = {r["label"]: r["median"] for r in summary}
    for family, tol in (("LS", 1e-8), ("TLS", 1e-6), ("ridge", 1e-7)):
        cols = [k for k in med if k.startswith(family + " ")]
        assert len(cols) >= 2
        for k in cols:
            for metric in ("dA", "dB", "dlambda_Ad"):
                assert med[k][metric] == pytest.approx(med[cols[0]][metric], rel=tol), (k, metric)


def test_noise_sweep_orders_the_formulations():
    """formulations/noise-sweep.toml: errors grow with the noise; at the Table 3.1 level the
    errors-in-variables fit beats TLS + prefilter on the model (issue 4)."""
    spec = study.load_spec(SPECS / "noise-sweep.toml")
    summary = study.summarize(study.run_study(spec, seeds=3))

    def med(label, scale, metric="dA"):
        return rows_by(summary, label, "1", scale)["median"][metric]

    scales = spec.sweep.values
    tls = [med("TLS", s) for s in scales]  # (LS saturates: its bias dominates at high noise)
    assert all(a < b for a, b in zip(tls, tls[1:]))
    assert med("EIV", 1.0) < med("TLS+PF", 1.0) / 30
    assert med("EIV", 1.0, "dlambda_A") < med("TLS+PF", 1.0, "dlambda_A") / 10


# ------------------------------------------------------------------ typed specs, executors

@pytest.mark.parametrize("edit,recomputed", [
    (('label = "LS"', 'label = "least squares"'), 0),     # names do not change numbers
    (('title = "small"', 'title = "other"'), 0),
    (('method = "ls"', 'method = "ls"\nprinted."1" = { dA = 1.0 }'), 0),
    (('method = "ls"', 'method = "ridge"\noptions = { lam = 1e-3 }'), 1),
    (("prefilter = 3", "prefilter = 4"), 1),
    (('method = "ls"', 'method = "ls"\nplace = { normalize = false }'), 1),
    (("noise_std = [1e-3, 1e-3]", "noise_std = [2e-3, 1e-3]"), 2),
    (("B = [[0.0], [1.0]]", "B = [[0.0], [1.1]]"), 2),
    (("length = 40", "length = 41"), 2),
    (("poles = [0.3, 0.4]", "poles = [0.3, 0.45]"), 2),
    (('kind = "uniform", low = -1.0', 'kind = "uniform", low = -0.9'), 2),
])
def test_cache_key_follows_the_spec(tmp_path, edit, recomputed):
    """The on-disk cache keys on the canonical form of the spec's tables: a change of any
    number-making entry recomputes the columns it touches, a new label, title or printed value
    does not."""
    out = tmp_path / "o"
    study.run_study(study.load_spec(small(tmp_path)), seeds=1, out=out)
    edited = small(tmp_path, SMALL.replace(*edit, 1))
    assert edited.read_text() != SMALL
    res = study.run_study(study.load_spec(edited), seeds=1, out=out)
    assert (res.computed, res.cached) == (recomputed, 2 - recomputed)


def test_spec_tables_are_typed_and_hashable(tmp_path):
    from ddpp_opt.spec import ExcitationSpec, PlaceOptions, PlantSpec, canonical

    spec = study.load_spec(small(tmp_path))
    assert isinstance(spec.plant, PlantSpec) and spec.plant.sizes == (2, 1)
    assert isinstance(spec.experiment, study.ExperimentSpec) and spec.experiment.steps == 60
    assert spec.experiment.excitation == ExcitationSpec("uniform", (("high", 1.0),
                                                                    ("low", -1.0)))
    assert spec.window == study.WindowSpec(5, 40)
    assert spec.subsystems == (study.SubsystemSpec("1", (0.3 + 0j, 0.4 + 0j)),)
    assert spec.columns[1].prefilter == 3 and spec.columns[1].place == PlaceOptions()
    assert hash(spec) == hash(study.load_spec(small(tmp_path)))  # equal specs, equal keys
    assert canonical(spec.subsystems[0])["poles"] == [[0.3, 0.0], [0.4, 0.0]]
    study.simulate_experiment.cache_clear()
    study.run_study(spec, seeds=1)  # both columns share the experiment of seed 0
    info = study.simulate_experiment.cache_info()
    assert (info.misses, info.hits) == (1, 1)


def test_place_table_and_poles_name_the_key(tmp_path):
    from ddpp_opt.spec import PlaceOptions, spec_poles

    assert PlaceOptions.from_toml({"offset": "auto"}).merged(
        PlaceOptions(normalize=False)).kwargs() == {"offset": "auto", "normalize": False}
    with pytest.raises(SpecError, match=r'place.offset: expected true, false, "auto" or "trend"'):
        PlaceOptions.from_toml({"offset": "yes"})
    with pytest.raises(SpecError, match=r"column\[0\].place: unknown key"):
        study.load_spec(small(tmp_path, SMALL.replace('method = "ls"',
                                                      'method = "ls"\nplace = { foo = 1 }')))
    assert spec_poles([0.5, [0.1, 0.2]], "p") == (0.5 + 0j, 0.1 + 0.2j)
    with pytest.raises(SpecError, match=r"p\[1\]: expected a finite number"):
        spec_poles([0.5, float("nan")], "p")
    with pytest.raises(SpecError, match=r"p\[0\]: expected a number or \[re, im\]"):
        spec_poles([[1, 2, 3]], "p")


def _square(x: int) -> int:
    return x * x


def test_executors_give_the_same_results():
    from ddpp_opt.executors import (
        ProcessExecutor,
        SerialExecutor,
        make_executor,
    )

    got: dict[str, dict[int, int]] = {}
    for name, ex in (("serial", SerialExecutor()), ("processes", ProcessExecutor(2))):
        out: dict[int, int] = {}
        ex.run(_square, iter(range(7)), out.__setitem__)
        got[name] = out
    assert got["serial"] == got["processes"] == {k: k * k for k in range(7)}
    assert isinstance(make_executor(2, parallel=False), SerialExecutor)
    assert isinstance(make_executor(2), ProcessExecutor)
    assert make_executor(1).local and not make_executor(2).local

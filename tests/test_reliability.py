"""Reliability at the input boundaries (issue 12; the contract is docs/reliability.md).

Per boundary (CSV, NPZ, TOML specs, cache files, CLI flags, excitation signals, OS signals):
one regression test per defect of the issue (named ``test_dNN_...`` after its number), and a
hypothesis property whose generated bad inputs must give "a clean DDPPError / exit 2 with at
most one stderr line, or a correct result".
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import tomllib
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from problems import random_closed_loop

from ddpp_opt import Trajectory, place, signals, study
from ddpp_opt.cli import main
from ddpp_opt.data import load, load_csv, load_npz
from ddpp_opt.errors import DDPPError, InvalidParameterError, NonFiniteError, SpecError

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
EXAMPLES = int(os.environ.get("DDPP_EXAMPLES", "40"))  # e.g. 2000 for a deeper hunt
FAST = settings(max_examples=EXAMPLES, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

SPEC = """
title = "small"
seeds = 2
[plant]
A = [[1.1, 0.1], [0.0, 0.9]]
B = [[0.0], [1.0]]
h = 0.1
[experiment]
steps = 60
gain = [[-1.0, -0.5]]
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
"""

ONLINE = (ROOT / "formulations" / "chapter-4-online.toml").read_text()


def csv_text() -> str:
    """A 2-state log as written by Trajectory.save (header t,x:a,x:b,u:f)."""
    _, _, _, traj = random_closed_loop(2, 1, seed=0, K=30)
    t = Trajectory(traj.x, traj.u, h=0.1, state_names=("a", "b"), input_names=("f",))
    buf = io.StringIO()
    buf.write("t,x:a,x:b,u:f\n")
    for k in range(t.K + 1):
        u = repr(float(t.u[0, k])) if k < t.K else ""
        buf.write(f"{0.1 * k!r},{float(t.x[0, k])!r},{float(t.x[1, k])!r},{u}\n")
    return buf.getvalue()


def run_cli(capsys, argv):
    """``main(argv)`` in this process: (exit code, stdout, stderr lines)."""
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err.splitlines()


def one_json(out: str) -> dict:
    """stdout is exactly one JSON object."""
    obj, end = json.JSONDecoder().raw_decode(out)
    assert out[end:].strip() == "" and isinstance(obj, dict)
    return obj


# ------------------------------------------------------------------------------------ CSV

def test_csv_reference_reads_back(tmp_path):
    path = tmp_path / "ref.csv"
    path.write_text(csv_text())
    t = load_csv(path)
    assert t.n == 2 and t.m == 1 and t.state_names == ("a", "b") and abs(t.h - 0.1) < 1e-12


@pytest.mark.parametrize("header", ["t,x:a,X:b,u:f", "t,x:a,xb,u:f", "t,x:a,x:b,w:f",
                                    "time,x:a,x:b,u:f"])
def test_d02_csv_unknown_column_is_an_error(tmp_path, header):
    path = tmp_path / "log.csv"
    path.write_text(header + "\n" + csv_text().split("\n", 1)[1])
    with pytest.raises(InvalidParameterError, match="has an unknown column"):
        load_csv(path)


def test_d02_csv_utf8_bom_keeps_every_column_and_h(tmp_path):
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbf" + csv_text().encode())
    t = load_csv(path)
    assert t.n == 2 and abs(t.h - 0.1) < 1e-12


@pytest.mark.parametrize("content, match", [
    pytest.param("x:a,x:a,u:f\n1,2,3\n4,5,6\n7,8,\n", r"duplicate column\(s\) \['x:a'\]",
                 id="d02-duplicate-column"),
    pytest.param("t,x:a,u:f\n0,1,1\n0.1,2,2\n0.5,3,\n", "evenly spaced", id="uneven-time"),
    pytest.param("t,x:\xe4,u:f\n0,1,1\n1,2,\n0,0,0\n".encode("latin-1"), "is not UTF-8 text",
                 id="d05-not-utf8"),
    pytest.param("x:a,x:b,u:f\n1,2,3\n4,5\n7,8,\n", "rows of unequal length: line 3 has 2",
                 id="d21-ragged-rows"),
    pytest.param("x:a,u:f\n1,2\nabc,3\n4,\n", "'abc' at line 3, column 'x:a'",
                 id="non-numeric-cell-names-line-and-column"),
])
def test_bad_csv_is_a_clean_error(tmp_path, content, match):
    path = tmp_path / "bad.csv"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    with pytest.raises(InvalidParameterError, match=match):
        load_csv(path)


def _mutations():
    """A valid CSV, then a few edits: bytes replaced/inserted/deleted, lines dropped."""
    edit = st.one_of(
        st.tuples(st.just("replace"), st.integers(0, 10**6), st.binary(min_size=1, max_size=4)),
        st.tuples(st.just("insert"), st.integers(0, 10**6), st.sampled_from(
            [b",", b"\n", b"\xff", b"\xef\xbb\xbf", b"nan", b"inf", b"1e999", b"X", b":",
             b'"', b"\r", b"-", b" ", b"\x00"])),
        st.tuples(st.just("delete"), st.integers(0, 10**6), st.integers(1, 40)),
    )
    return st.lists(edit, min_size=1, max_size=4)


@FAST
@given(edits=_mutations())
def test_property_csv_bytes_clean_error_or_correct(tmp_path_factory, edits):
    data = bytearray(csv_text().encode())
    for kind, pos, arg in edits:
        pos %= len(data) + 1
        if kind == "replace":
            data[pos:pos + len(arg)] = arg
        elif kind == "insert":
            data[pos:pos] = arg
        else:
            del data[pos:pos + arg]
    path = tmp_path_factory.mktemp("csv") / "log.csv"
    path.write_bytes(bytes(data))
    try:
        t = load_csv(path)
    except DDPPError:
        return
    # a correct result: one state per x: column of the header, every value as written
    import csv

    rows = list(csv.reader(io.StringIO(bytes(data).decode("utf-8-sig"), newline="")))
    header = [c.strip() for c in rows[0]]
    xcols = [i for i, c in enumerate(header) if c.startswith("x:")]
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    assert t.n == len(xcols) and t.K + 1 == len(body)
    for j, i in enumerate(xcols):
        want = [float(r[i]) if r[i].strip() else np.nan for r in body]
        np.testing.assert_array_equal(t.x[j], want)


HEADER_TOKENS = ["x:a", "x:b", "u:f", "u:g", "v:f", "xtrue:a", "t", "X:b", "\ufeffx:c",
                 " x:d ", "y", "x:", "time", "u:f"]
BAD_CELLS = st.sampled_from(["", "nan", "inf", "1e999", "abc", "1e200", " 2 ", "-0"])


@st.composite
def csv_tables(draw):
    """Mostly well-formed tables (so that some are accepted) with a few bad headers, cells
    and row lengths."""
    header = draw(st.lists(st.sampled_from(HEADER_TOKENS[:7]), min_size=2, max_size=5,
                           unique=True))
    if draw(st.booleans()):
        header[draw(st.integers(0, len(header) - 1))] = draw(st.sampled_from(HEADER_TOKENS))
    n_rows = draw(st.integers(0, 8))
    rows = []
    for k in range(n_rows):
        row = [repr(0.1 * k) if c == "t" else repr(draw(st.floats(-1e3, 1e3)))
               for c in header]
        if draw(st.integers(0, 9)) == 0:
            row[draw(st.integers(0, len(row) - 1))] = draw(BAD_CELLS)
        if draw(st.integers(0, 19)) == 0:
            row = row[:-1]
        rows.append(row)
    return header, rows


@FAST
@given(table=csv_tables())
def test_property_csv_tables_clean_error_or_correct(tmp_path_factory, table):
    header, rows = table
    path = tmp_path_factory.mktemp("csvt") / "log.csv"
    path.write_text("\n".join(",".join(r) for r in [header] + rows) + "\n", encoding="utf-8")
    try:
        t = load_csv(path)
    except DDPPError:
        return
    event("accepted")
    names = [c.strip() for c in header]
    names[0] = names[0].removeprefix("\ufeff")  # a byte-order mark, not part of the name
    assert t.state_names == tuple(c[2:] for c in names if c.startswith("x:"))
    assert t.input_names == tuple(c[2:] for c in names if c.startswith("u:"))
    body = [r for r in rows if any(c.strip() for c in r)]
    for j, name in enumerate(t.input_names):
        i = names.index("u:" + name)
        np.testing.assert_array_equal(t.u[j], [float(r[i]) for r in body[:-1]])
    for j, name in enumerate(t.state_names):
        i = names.index("x:" + name)
        np.testing.assert_array_equal(t.x[j], [float(r[i]) if r[i].strip() else np.nan
                                               for r in body])
    if "t" in names:
        assert abs(t.h - 0.1) < 1e-9


# ------------------------------------------------------------------------------------ NPZ

def _npz(path: Path, **members) -> Path:
    with open(path, "wb") as fh:
        np.savez(fh, **members)
    return path


def _good_members():
    _, _, _, traj = random_closed_loop(2, 1, seed=0, K=20)
    return {"x": traj.x, "u": traj.u, "h": np.array(0.1), "meta": np.array("{}"),
            "state_names": np.array(["a", "b"]), "input_names": np.array(["f"])}


@pytest.mark.parametrize("edit,match", [
    ({"h": np.array("0.1")}, "h: NPZ file .* expected a real scalar"),
    ({"h": np.array([0.1, 0.2])}, "h: NPZ file .* expected a real scalar"),
    ({"h": np.array(-1.0)}, r"\[h\]: expected a number > 0"),
    ({"meta": np.array("{not json")}, "meta: NPZ file .* expected a JSON object"),
    ({"meta": np.array("[1, 2]")}, "meta: NPZ file .* expected a JSON object, got list"),
    ({"state_names": np.array([[1.0, 2.0]])}, "state_names: NPZ file .* 1-D string array"),
    ({"x": np.ones((2, 21)) * 1j}, r"\[x\]: expected a real numeric array"),
    ({"junk": np.ones(3)}, r"unknown member\(s\) \['junk'\]"),
])
def test_d06_npz_members_are_checked(tmp_path, edit, match):
    path = _npz(tmp_path / "t.npz", **{**_good_members(), **edit})
    with pytest.raises(DDPPError, match=match):
        load_npz(path)


def test_d06_npz_truncated_corrupted_and_npy(tmp_path):
    good = _npz(tmp_path / "good.npz", **_good_members()).read_bytes()
    assert load_npz(tmp_path / "good.npz").n == 2
    (tmp_path / "trunc.npz").write_bytes(good[: len(good) // 2])
    flipped = bytearray(good)
    flipped[len(good) // 3] ^= 0xFF  # inside a member: CRC or header damage
    (tmp_path / "crc.npz").write_bytes(bytes(flipped))
    np.save(tmp_path / "arr.npy", np.ones((2, 3)))
    os.replace(tmp_path / "arr.npy", tmp_path / "arr.npz")
    for name in ("trunc.npz", "crc.npz", "arr.npz"):
        with pytest.raises(InvalidParameterError, match="NPZ file"):
            load(tmp_path / name)


def test_d06_npz_huge_declared_shape(tmp_path):
    path = _npz(tmp_path / "t.npz", **_good_members())
    raw = path.read_bytes()
    # forge the header of x: shape (2, 21) -> (2000000000, 21), same header length
    with zipfile.ZipFile(path) as zf:
        members = {i.filename: zf.read(i) for i in zf.infolist()}
    members["x.npy"] = members["x.npy"].replace(b"(2, 21)", b"(2000000000, 21)", 1)
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    assert path.read_bytes() != raw
    with pytest.raises(InvalidParameterError, match="declares shape"):
        load_npz(path)


npz_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(np.array),
    st.text(max_size=8).map(np.array),
    st.lists(st.floats(-1e3, 1e3), max_size=6).map(np.array),
    st.tuples(st.integers(0, 3), st.integers(0, 25)).map(lambda s: np.ones(s)),
    st.tuples(st.integers(1, 3), st.integers(2, 25)).map(lambda s: np.ones(s) * (1 + 1j)),
    st.lists(st.text(max_size=3), max_size=3).map(lambda v: np.array(v, dtype=str)),
    st.just(np.array(True)),
)


@FAST
@given(edits=st.dictionaries(st.sampled_from(
    ["x", "u", "v", "x_true", "h", "state_names", "input_names", "meta", "other"]),
    npz_values, max_size=3), drop=st.sets(st.sampled_from(["x", "u", "h", "meta"])))
def test_property_npz_members_clean_error_or_correct(tmp_path_factory, edits, drop):
    members = {k: v for k, v in {**_good_members(), **edits}.items() if k not in drop}
    path = _npz(tmp_path_factory.mktemp("npz") / "t.npz", **members)
    try:
        t = load_npz(path)
    except DDPPError:
        return
    event("accepted")
    np.testing.assert_array_equal(t.x, np.asarray(members["x"], float))
    np.testing.assert_array_equal(t.u, np.asarray(members["u"], float).reshape(t.u.shape))
    assert (t.h is None) == ("h" not in members)


@FAST
@given(pos=st.integers(0, 10**6), byte=st.integers(0, 255), cut=st.booleans())
def test_property_npz_bytes_clean_error_or_correct(tmp_path_factory, pos, byte, cut):
    folder = tmp_path_factory.mktemp("npzb")
    data = bytearray(_npz(folder / "good.npz", **_good_members()).read_bytes())
    pos %= len(data)
    if cut:
        del data[pos:]
    else:
        data[pos] = byte
    (folder / "bad.npz").write_bytes(bytes(data))
    try:
        t = load_npz(folder / "bad.npz")
    except DDPPError:
        return
    np.testing.assert_array_equal(t.x, _good_members()["x"])


# ------------------------------------------------------------------------ arrays (the API)

def test_d04_complex_arrays_are_rejected():
    x = np.ones((2, 5)) + 1j
    with pytest.raises(InvalidParameterError, match="x: expected a real numeric array"):
        Trajectory(x, np.ones((1, 4)))
    with pytest.raises(InvalidParameterError, match="u: expected a real numeric array"):
        Trajectory(np.ones((2, 5)), np.ones((1, 4), complex))


def test_d20_huge_data_is_rejected_not_rank_deficient():
    _, _, _, traj = random_closed_loop(3, 1, seed=0)
    with pytest.raises(InvalidParameterError, match="x: values up to .* rescale the data"):
        Trajectory(traj.x * 1e154, traj.u)
    p = place(Trajectory(traj.x * 1e149, traj.u * 1e149), [0.5, 0.6, 0.7])  # still fine
    assert p.status.value == "optimal"


def test_d10_tls_casadi_tiny_data_gives_a_status():
    _, _, _, traj = random_closed_loop(3, 1, seed=1)
    p = place(Trajectory(traj.x * 1e-150, traj.u * 1e-150), [0.5, 0.6, 0.7], method="tls",
              backend="casadi")
    assert p.status.value in ("optimal", "inaccurate", "solver_error", "degenerate")


# ------------------------------------------------------------------------------- signals

def test_signals_overflow_and_size():
    with pytest.raises(NonFiniteError, match="low, high: the signal overflows"):
        signals.uniform(1, 5, -1e308, 1e308, rng=0)
    with pytest.raises(InvalidParameterError, match="K: expected m \\* K <= "):
        signals.gaussian(2, 10**12, rng=0)
    assert signals.prbs(1, 5, hold=10**18, rng=0).shape == (1, 5)


# ------------------------------------------------------------------------- TOML: studies

def spec(text: str = SPEC, **edits) -> dict:
    raw = tomllib.loads(text)
    for key, value in edits.items():
        node = raw
        *path, last = key.split("/")
        for p in path:
            node = node[int(p)] if p.isdigit() else node.setdefault(p, {})
        node[last] = value
    return raw


@pytest.mark.parametrize("edits,match", [
    ({"subsystem/0/states": [-1, 0]}, r"subsystem\[0\].states\[0\]: expected a value in \[0, 1\]"),
    ({"subsystem/0/states": [0, 5]}, r"subsystem\[0\].states\[1\]: expected a value in \[0, 1\]"),
    ({"subsystem/0/states": [0.0, 1.0]}, r"states\[0\]: expected an integer, got float"),
    ({"subsystem/0/states": [0, 0]}, r"states: expected distinct indices"),
    ({"subsystem/0/inputs": []}, r"subsystem\[0\].inputs: expected a non-empty list"),
    ({"subsystem/0/poles": [0.3]}, r"subsystem\[0\].poles: expected 2 poles"),
    ({"sweep": {"parameter": "window.start", "values": [5.7]}},
     r"sweep.values\[0\]: expected an integer, got float 5.7"),
    ({"sweep": {"parameter": "window.length", "values": [True]}},
     r"sweep.values\[0\]: expected an integer, got bool"),
    ({"sweep": {"parameter": "noise_scale", "values": [float("inf")]}},
     r"sweep.values\[0\]: expected a finite number"),
    ({"sweep": {"parameter": "noise_scale", "values": [float("nan")]}},
     r"sweep.values\[0\]: expected a finite number"),
    ({"sweep": {"parameter": "window.length", "values": [10, 500]}},
     r"sweep.values\[1\].length: expected a value in \[1, 55\]"),
    ({"window/start": 5.5}, r"window.start: expected an integer"),
    ({"column/0/window": {"start": True}}, r"column\[0\].window.start: expected an integer"),
    ({"column/0/prefilter": 0}, r"column\[0\].prefilter: expected a value in \[1, 60\]"),
    ({"experiment/steps": 10**9}, r"experiment.steps: expected a value in \[2, 1e\+06\]"),
    ({"experiment/x0": [0, 0, 0]}, r"experiment.x0: expected shape \(2,\)"),
    ({"experiment/noise_std": [-1, 0]}, r"experiment.noise_std: expected values >= 0"),
    ({"experiment/excitation": {"kind": "uniform", "low": 1.0, "high": -1.0}},
     r"experiment.excitation.low: expected low <= high"),
    ({"plant/h": float("nan")}, r"plant.h: expected a finite number"),
    ({"column/0/printed": {"9": {"dA": 1.0}}}, r"column\[0\].printed: unknown subsystem"),
])
def test_d03_d08_spec_values_are_checked(edits, match):
    with pytest.raises(SpecError, match=match):
        study.parse_spec(spec(**edits))


def test_d03_duplicate_subsystem_names():
    raw = spec()
    raw["subsystem"].append(dict(raw["subsystem"][0]))
    with pytest.raises(SpecError, match=r"subsystem\[1\].name: '1' is already the name"):
        study.parse_spec(raw)
    raw = spec()
    raw["column"].append(dict(raw["column"][0]))
    with pytest.raises(SpecError, match=r"column\[1\].label: 'LS' is already the label"):
        study.parse_spec(raw)


def test_d08_model_plant_preset_and_sizes_checked_before_running():
    raw = spec(**{"plant": {"model": "robot-3d", "preset": "nope", "h": 0.1},
                  "experiment/gain": [[0.0] * 6] * 2, "experiment/x0": [0.0] * 6,
                  "experiment/noise_std": 0.0,
                  "subsystem/0/states": [4, 5], "subsystem/0/inputs": [1]})
    with pytest.raises(SpecError, match="plant.preset: unknown preset 'nope' for robot-3d"):
        study.parse_spec(raw)
    raw["plant"]["preset"] = "chapter3"
    assert study.parse_spec(raw).subsystems[0].states == (4, 5)
    raw["subsystem"][0]["states"] = [5, 6]
    with pytest.raises(SpecError, match=r"states\[1\]: expected a value in \[0, 5\]"):
        study.parse_spec(raw)


def test_npz_with_csv_only_arguments(tmp_path):
    path = _npz(tmp_path / "t.npz", **_good_members())
    with pytest.raises(InvalidParameterError, match="apply to CSV files only"):
        load(path, states=["a"])


def test_d05_spec_not_utf8(tmp_path):
    path = tmp_path / "s.toml"
    path.write_bytes(SPEC.replace('"small"', '"sm\xe4ll"').encode("latin-1"))
    with pytest.raises(SpecError, match="is not UTF-8 text"):
        study.load_spec(path)
    with pytest.raises(SpecError, match="is not UTF-8 text"):
        from ddpp_opt import online

        online.load_spec(path)


EDGE_VALUES = [0, 1, 2, 3, 5, 40, 55, 59, 60, 61, 0.0, 0.5, 1.0, 1e-3, 0.01, [0], [0, 1], [1, 0],
               [0.3, 0.4], [[1.0, 0.0], [0.0, 1.0]], [[0.0], [1.0]], [[-1.0, -0.5]], [0.0, 0.0],
               "ls", "tls", "uniform", "window.start", "window.length", "noise_scale", "sorted",
               {"kind": "gaussian", "std": 0.1}, "window-tls", "forgetting-ls", 200, 1e6]
toml_values = st.sampled_from(EDGE_VALUES) | st.one_of(
    st.integers(-10**20, 10**20), st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(), st.text(max_size=5),
    st.lists(st.one_of(st.integers(-3, 70), st.floats(-2, 2), st.booleans()), max_size=4),
    st.dictionaries(st.sampled_from(["start", "length", "kind", "low"]),
                    st.integers(-2, 100), max_size=2),
)
SPEC_KEYS = ["seeds", "plant/h", "plant/A", "plant/B", "experiment/steps", "experiment/gain",
             "experiment/x0", "experiment/noise_std", "experiment/excitation/low",
             "experiment/excitation/high", "experiment/excitation/kind", "window/start",
             "window/length", "subsystem/0/states", "subsystem/0/inputs", "subsystem/0/poles",
             "subsystem/0/name", "column/0/method", "column/0/prefilter", "column/0/options",
             "column/0/window", "column/0/noise", "sweep/parameter", "sweep/values", "pairing"]


@pytest.mark.filterwarnings("ignore::ddpp_opt.errors.DDPPWarning")
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@FAST
@given(edits=st.dictionaries(st.sampled_from(SPEC_KEYS), toml_values, min_size=1,
                             max_size=3))
def test_property_study_spec_clean_error_or_runs(edits):
    try:
        parsed = study.parse_spec(spec(**edits))
    except SpecError:
        return
    event("parsed")
    if parsed.sweep is None or len(parsed.sweep.values) <= 3:
        try:  # a spec that parses runs (one seed) or fails cleanly
            res = study.run_study(parsed, seeds=1)
        except DDPPError:
            return
        assert len(res.records) == len(parsed.columns) * (
            len(parsed.sweep.values) if parsed.sweep else 1)


# -------------------------------------------------------------------------- TOML: online

@pytest.mark.parametrize("edits,match", [
    ({"experiment/duration": float("inf")}, "experiment.duration: expected a finite number"),
    ({"experiment/duration": 1e12}, "experiment.duration: expected 10 to 1000000 samples"),
    ({"run/0/options": {"window": 10**9}}, r"run\[0\].options.window: expected a value in"),
    ({"run/1/options": {"prefilter": 10**9}},
     r"run\[1\].options.prefilter: expected a value in"),
    ({"experiment/settle": float("nan")}, "experiment.settle: expected a finite number"),
    ({"experiment/last": float("nan")}, "experiment.last: expected a finite number"),
    ({"run/0/burst": {"start": float("nan"), "duration": 1.0, "std": 1e-3}},
     r"run\[0\].burst.start: expected a finite number"),
    ({"run/0/seed": -1}, r"run\[0\].seed: expected a value in \[0, inf\]"),
    ({"experiment/seed": -5}, r"experiment.seed: expected a value in \[0, inf\]"),
    ({"experiment/excitation": {"low": float("-inf"), "high": 1.0}},
     "experiment.excitation.low: expected a finite number"),
])
def test_d09_online_spec_values_are_checked(edits, match):
    from ddpp_opt import online

    raw = spec(ONLINE, **edits)
    with pytest.raises(SpecError, match=match):
        online.parse_spec(raw)


ONLINE_KEYS = ["plant/h", "experiment/duration", "experiment/x0", "experiment/poles",
               "experiment/seed", "experiment/settle", "experiment/last",
               "experiment/excitation/low", "run/0/variant", "run/0/noise_std",
               "run/0/options/window", "run/0/options/prefilter", "run/0/dropout",
               "run/0/burst/start", "run/0/seed", "run/0/options/forgetting"]


@pytest.mark.filterwarnings("ignore::ddpp_opt.errors.DDPPWarning")
@FAST
@given(edits=st.dictionaries(st.sampled_from(ONLINE_KEYS), toml_values, min_size=1,
                             max_size=3))
def test_property_online_spec_clean_error_or_valid(edits):
    from ddpp_opt import online

    try:
        parsed = online.parse_spec(spec(ONLINE, **edits))
    except SpecError:
        return
    event("accepted")
    ex = parsed["experiment"]
    assert all(np.isfinite([ex["duration"], ex["settle"], ex["last"]]))
    assert ex["duration"] / parsed["plant"]["h"] <= online.MAX_SAMPLES
    assert all(r["seed"] >= 0 for r in parsed["runs"])


# ---------------------------------------------------------------------------- cache files

@pytest.fixture(scope="module")
def cached_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("cache")
    s = study.parse_spec(spec())
    res = study.run_study(s, out=out)
    return s, out, res


def _cache_files(out: Path) -> list[Path]:
    return sorted((out / "cache").rglob("*.json"))


@pytest.mark.parametrize("content", [b"null", b"[]", b"{}", b'"x"', b"\xff\xfe",
                                     b'{"unit": [0, null, 0]}', b"[" * 100000])
def test_d07_damaged_cache_entry_is_recomputed(cached_study, content):
    s, out, res = cached_study
    path = _cache_files(out)[0]
    good = path.read_bytes()
    path.write_bytes(content)
    again = study.run_study(s, out=out)
    assert again.computed == 1 and again.cached == len(res.records) - 1
    assert _timeless(json.loads(path.read_bytes())) == _timeless(json.loads(good))


def _timeless(rec: dict) -> dict:
    """A record without its (run-dependent) solver time."""
    for sub in rec["subsystems"].values():
        sub["metrics"].pop("solve_ms")
    return rec


def _mutate_record(rec: dict, key: str, value) -> dict:
    rec = json.loads(json.dumps(rec))
    sub = rec["subsystems"]["1"]
    if key == "unit":
        rec["unit"] = value
    elif key == "metric":
        sub["metrics"]["dA"] = value
    elif key == "missing":
        del sub[value]
    else:
        sub[key] = value
    return rec


@pytest.mark.parametrize("key,value", [("unit", [0, None, 5]), ("unit", [7, None, 0]),
                                       ("metric", "0.1"), ("metric", [1]), ("missing", "F"),
                                       ("status", 3), ("F", [[1, "a"]]), ("F", [[1.0]]),
                                       ("poles", [[1.0]])])
def test_d07_wrong_shape_cache_entry_is_recomputed(cached_study, key, value):
    s, out, res = cached_study
    path = _cache_files(out)[0]
    unit = study.Unit(*json.loads(path.read_text())["unit"])
    bad = _mutate_record(json.loads(path.read_text()), key, value)
    path.write_text(json.dumps(bad))
    assert study.read_cached(path, s, unit) is None
    again = study.run_study(s, out=out)
    assert again.computed == 1


json_values = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=False) | st.integers() | st.text(max_size=4),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(
        st.sampled_from(["unit", "subsystems", "1", "metrics", "status", "F", "poles", "dA",
                         "message"]), inner, max_size=4),
    max_leaves=12)


@FAST
@given(value=json_values)
def test_property_cache_json_recomputed_or_valid(cached_study, value):
    s, out, _ = cached_study
    path = _cache_files(out)[1]
    unit = study.Unit(*json.loads(path.read_text())["unit"])
    good = path.read_text()
    path.write_text(json.dumps(value))
    try:
        rec = study.read_cached(path, s, unit)
        assert rec is None or rec == value  # only an entry of the right layout is used
        if rec is not None:
            study.summarize(study.StudyResult(s, [rec], 1, 0.0, 0, 1))
    finally:
        path.write_text(good)


# -------------------------------------------------------------------- study run: streaming

def test_d14_units_are_streamed(monkeypatch):
    s = study.parse_spec(spec())
    calls = []

    class Stop(Exception):
        pass

    def fake(spec_, unit):
        calls.append(unit)
        if len(calls) == 3:
            raise Stop
        return {}

    monkeypatch.setattr(study, "run_unit", fake)
    t0 = time.perf_counter()
    with pytest.raises(Stop):
        study.run_study(s, seeds=10**8)
    assert time.perf_counter() - t0 < 2.0  # no list of 1e8 units is built first
    assert [u.seed for u in calls] == [0, 1, 2]


def test_d08_scheduler_and_workers_are_checked():
    s = study.parse_spec(spec())
    with pytest.raises(InvalidParameterError, match="scheduler: expected a Dask scheduler"):
        study.run_study(s, scheduler="garbage")
    with pytest.raises(InvalidParameterError, match="workers: expected an integer in"):
        study.run_study(s, workers=10**6)


# ------------------------------------------------------------------------- mechanics: h

def test_d13_derive_any_h_is_bounded():
    from ddpp_opt.mechanics.robot import derive

    t0 = time.perf_counter()
    with pytest.raises(NonFiniteError, match="h: the zero-order hold overflows at h = 1000"):
        derive("robot-3d", "chapter3", 1000.0)
    m = derive("robot-3d", "chapter3", 50.0)  # was 16 s and 1 GB
    assert m.plant.substeps == 20000 and m.plant.step_function.n_nodes() < 100
    with pytest.raises(NonFiniteError, match="h: the zero-order hold overflows"):
        derive("robot-3d", "chapter3", 1e300)
    assert time.perf_counter() - t0 < 10
    from ddpp_opt.simulate import NonlinearPlant

    with pytest.raises(InvalidParameterError, match="needs more than 1000000000 RK4 steps"):
        NonlinearPlant(m.plant.f, 1e7)


def test_d13_folded_rk4_equals_the_unrolled_one():
    import casadi as ca

    from ddpp_opt.mechanics.robot import build
    from ddpp_opt.simulate import NonlinearPlant

    f = build("robot-3d", "chapter3").f
    h, steps = 0.33, 133  # 2 blocks of 64 and a rest of 5
    plant = NonlinearPlant(f, h, substeps=steps)
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    dt, xk = h / steps, x
    for _ in range(steps):  # the unrolled reference (the integrator before issue 12)
        k1 = f(xk, u)
        k2 = f(xk + dt / 2 * k1, u)
        k3 = f(xk + dt / 2 * k2, u)
        k4 = f(xk + dt * k3, u)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    ref = ca.Function("ref", [x, u], [xk])
    z = np.array([0.01, 0.05, 0.1, -0.2, 0.02, 0.3])
    for v in ([0.1, -0.05], [0.0, 0.0]):
        np.testing.assert_allclose(plant.step(z, np.array(v)),
                                   np.asarray(ref(z, v)).ravel(), rtol=0, atol=1e-12)


# -------------------------------------------------------------------------------- the CLI

@pytest.fixture(scope="module")
def log_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "log.csv"
    path.write_text(csv_text())
    return str(path)


@pytest.mark.parametrize("flag", ["--js", "--jso", "--jsn"])
def test_d15_abbreviated_flags_are_errors(capsys, log_csv, flag):
    code, out, err = run_cli(capsys, ["place", log_csv, "--poles", "0.5,0.6", flag])
    assert code == 2 and out == "" and len(err) == 1 and f"unrecognized arguments: {flag}" in err[0]
    code, out, err = run_cli(capsys, ["place", log_csv, "--pol", "0.5,0.6", "--json"])
    assert code == 2 and "--poles" in one_json(out)["error"]


def test_d16_help_under_json_is_one_object(capsys):
    code, out, err = run_cli(capsys, ["place", "--help", "--json"])
    assert code == 0 and "usage: ddpp place" in one_json(out)["help"] and err == []
    code, out, err = run_cli(capsys, ["--json"])
    assert code == 2 and "error" in one_json(out) and len(err) == 1


def test_d17_broken_pipe_is_quiet(tmp_path):
    r, w = os.pipe()
    os.close(r)  # the reader is gone before the first byte
    res = subprocess.run([sys.executable, "-m", "ddpp_opt.cli", "derive", "robot-2d",
                          "--preset", "chapter2", "--h", "0.01", "--json"], stdout=w,
                         stderr=subprocess.PIPE, text=True, env=ENV, timeout=60)
    os.close(w)
    assert res.returncode == 141 and res.stderr == ""


def test_d18_warnings_are_one_line(capsys, log_csv):
    code, out, err = run_cli(capsys, ["place", log_csv, "--poles", "1.5,0.5", "--json"])
    d = one_json(out)
    assert code in (0, 3) and "F" in d
    assert err and all(line.startswith("ddpp: warning: UnstablePoleWarning: ") for line in err)


def test_d19_failed_placement_exits_3(capsys, log_csv):
    code, out, _ = run_cli(capsys, ["place", log_csv, "--poles", "0.5,0.6", "--method", "ls",
                                    "--option", "f_max=1e-12", "--json"])
    assert code == 3 and one_json(out)["status"] == "infeasible"


@pytest.mark.parametrize("opt", ["method=tls", "start=3", "traj=1", "length=4", "backend=numpy",
                                 "method=tls"])
def test_d11_reserved_options(capsys, log_csv, opt):
    code, out, err = run_cli(capsys, ["place", log_csv, "--poles", "0.5,0.6", "--option", opt,
                                      "--json"])
    assert code == 2 and "is not a formulation option" in one_json(out)["error"]
    assert len(err) == 1


def test_d12_bench_repeats_0(capsys):
    code, out, err = run_cli(capsys, ["bench", "--quick", "--repeats", "0", "--json"])
    assert code == 2 and "--repeats: expected an integer in [1, inf]" in one_json(out)["error"]


def test_d12_bench_api_repeats_0():
    from ddpp_opt import bench

    with pytest.raises(InvalidParameterError, match="repeats: expected an integer in"):
        bench.run([(2, 1, 20)], repeats=0)
    with pytest.raises(InvalidParameterError, match="repeats: expected an integer in"):
        bench.grid([(2, 1, 20)], repeats=0)


def test_d08_cli_scheduler_garbage(capsys, tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SPEC)
    code, out, err = run_cli(capsys, ["compare", str(path), "--scheduler", "garbage",
                                      "--out", str(tmp_path / "o"), "--json"])
    assert code == 2 and "scheduler: expected a Dask scheduler" in one_json(out)["error"]


ARGV_TOKENS = ["place", "derive", "compare", "online", "bench", "--poles", "0.5,0.6",
               "0.5,nan", "1e999,0", "0.5+1j,0.5-1j", "", "--method", "ls", "tls", "two-step",
               "magic", "--backend", "cvxpy", "--prefilter", "3", "-1", "0", "x", "--start",
               "--length", "100000", "--option", "lam=1e-3", "f_max=[1]", "=", "method=ls",
               "--states", "a,b", "--inputs", "f", "robot-3d", "robot-2d", "--preset",
               "chapter3", "chapter2", "--h", "0.01", "inf", "-0.1", "1e300", "--seeds",
               "--workers", "--repeats", "--js", "--help", "-h", "--", "LOG", "SPEC", "NOFILE"]


@settings(max_examples=max(60, EXAMPLES), deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(argv=st.lists(st.sampled_from(ARGV_TOKENS), max_size=8), json_flag=st.booleans())
def test_property_cli_argv(capsys, log_csv, tmp_path_factory, argv, json_flag):
    argv = [a for a in argv if a != "bench"]  # slow; compare/online only see bad specs
    folder = tmp_path_factory.mktemp("argv")
    (folder / "spec.toml").write_text("title = 1")
    subs = {"LOG": log_csv, "SPEC": str(folder / "spec.toml"), "NOFILE": str(folder / "no")}
    argv = [subs.get(a, a) for a in argv] + (["--json"] if json_flag else [])
    code, out, err = run_cli(capsys, argv)
    event(f"exit {code}")
    assert code in (0, 2, 3), (argv, err)
    errors = [line for line in err if not line.startswith("ddpp: warning: ")]
    assert len(errors) <= 1 and not any("Traceback" in line for line in err)
    if json_flag and "--" not in argv:
        one_json(out)
    if code == 2 and errors:
        assert errors[0].startswith("ddpp: error: ")


# ---------------------------------------------------------------------------- OS signals

def _children(pid: int) -> list[int]:
    psutil = pytest.importorskip("psutil")
    try:
        return [c.pid for c in psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def _long_spec(tmp_path: Path) -> Path:
    path = tmp_path / "long.toml"
    path.write_text(SPEC.replace("steps = 60", "steps = 2000").replace("length = 40",
                                                                       "length = 1900"))
    return path


@pytest.mark.slow
def test_d22_sigkilled_parallel_study_leaves_no_worker(tmp_path):
    psutil = pytest.importorskip("psutil")
    proc = subprocess.Popen([sys.executable, "-m", "ddpp_opt.cli", "compare",
                             str(_long_spec(tmp_path)), "--seeds", "100000", "--workers", "2",
                             "--out", str(tmp_path / "out"), "--no-figures", "--json"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    deadline = time.time() + 60
    while time.time() < deadline and not list((tmp_path / "out").rglob("*.json")):
        time.sleep(0.2)  # the workers are up and computing
    kids = _children(proc.pid)
    assert len(kids) >= 2
    proc.kill()
    proc.wait()
    time.sleep(8)
    alive = [k for k in kids if psutil.pid_exists(k)
             and psutil.Process(k).status() != psutil.STATUS_ZOMBIE]
    for k in alive:  # clean up before failing
        os.kill(k, signal.SIGKILL)
    assert alive == []


@pytest.mark.slow
def test_d17_ctrl_c_exits_130_with_one_line(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "ddpp_opt.cli", "compare",
                             str(_long_spec(tmp_path)), "--seeds", "100000", "--workers", "2",
                             "--out", str(tmp_path / "out"), "--no-figures", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV,
                            start_new_session=True, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not list((tmp_path / "out").rglob("*.json")):
        time.sleep(0.2)
    kids = _children(proc.pid)
    os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C does: the whole process group
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and err.splitlines() == ["ddpp: interrupted"]
    assert one_json(out) == {"error": "interrupted"}
    time.sleep(2)
    assert not [k for k in kids if _alive(k)]


def _alive(pid: int) -> bool:
    psutil = pytest.importorskip("psutil")
    return psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE


@pytest.mark.slow
def test_d14_study_with_1e8_seeds_stays_small(tmp_path):
    psutil = pytest.importorskip("psutil")
    proc = subprocess.Popen([sys.executable, "-m", "ddpp_opt.cli", "compare",
                             str(tmp_path / "s.toml"), "--seeds", "100000000", "--out",
                             str(tmp_path / "out"), "--no-figures", "--json"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV) \
        if (tmp_path / "s.toml").write_text(SPEC) else None
    assert proc is not None
    peak = 0
    try:
        for _ in range(20):
            time.sleep(0.5)
            peak = max(peak, psutil.Process(proc.pid).memory_info().rss)
    finally:
        proc.kill()
        proc.wait()
    assert peak < 1.5e9 and list((tmp_path / "out").rglob("*.json"))  # computing, bounded


@pytest.mark.slow
def test_d18_worker_warnings_are_one_line_and_stdout_is_one_object(tmp_path):
    path = tmp_path / "unstable.toml"
    path.write_text(SPEC.replace("poles = [0.3, 0.4]", "poles = [1.5, 0.4]"))
    res = subprocess.run([sys.executable, "-m", "ddpp_opt.cli", "compare", str(path), "--seeds",
                          "4", "--workers", "2", "--out", str(tmp_path / "out"), "--no-figures",
                          "--json"], capture_output=True, text=True, env=ENV, timeout=120)
    assert res.returncode == 0 and "columns" in one_json(res.stdout)
    lines = res.stderr.splitlines()
    assert lines and all(line.startswith("ddpp: warning: UnstablePoleWarning: ")
                         for line in lines), lines

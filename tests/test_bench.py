"""ddpp bench --quick (the CI smoke run of the issue-7 benchmark): it runs, prints one JSON
object, and the structured paths reproduce the dense eta."""

from __future__ import annotations

import json

from ddpp_opt.cli import main


def test_bench_quick_json(capsys, tmp_path):
    assert main(["bench", "--quick", "--json", "--out", str(tmp_path)]) == 0
    d = json.loads(capsys.readouterr().out)
    cases = d["cases"]
    assert {c["path"] for c in cases} == {"dense", "structured", "normal"}
    for c in cases:
        if c["path"] == "structured":
            assert c["eta_rel"] <= 1e-10, c
        elif c["path"] == "normal":  # squares the condition number
            assert c["eta_rel"] <= 1e-7, c
    assert (tmp_path / "bench.csv").exists() and (tmp_path / "bench.md").exists()
    assert (tmp_path / "bench.png").read_bytes()[:4] == b"\x89PNG"
    from ddpp_opt.regression import REGISTRY

    grid = d["grid"]  # every formulation x backend at the quick sizes, the backends agreeing
    assert {(c["method"], c["backend"]) for c in grid} == {
        (name, b) for name, cls in REGISTRY.items() for b in cls.backends}
    for c in grid:
        assert c["status"] == "optimal", c
        if c["method"] in ("ls", "tls", "ridge"):  # same problem on every backend
            assert c["eta_rel"] <= 1e-7, c
    assert (tmp_path / "grid.csv").exists() and (tmp_path / "grid.png").exists()
    over = {(r["method"], r["backend"]): r for r in d["overhead"]}
    assert set(over) == {("ls", "cvxpy"), ("ridge", "cvxpy"), ("stable_t", "cvxpy"),
                         ("tls", "casadi"), ("eiv", "casadi")}
    assert over[("ls", "cvxpy")]["resolve_direct"] and over[("ridge", "cvxpy")]["resolve_direct"]
    for r in over.values():  # (the build-once caches are tested in test_cvxpy / test_casadi;
        # no timing is asserted here: this machine is shared and noisy)
        assert all(r[k] >= 0 for k in r if k.endswith("_ms")), r
    # the place() total against its kernel (issue 13) and eiv against N, both in the JSON
    front = d["front_door"]
    assert front and all(r["dF"] <= 1e-9 for r in front if "dF" in r and r["dF"] is not None)
    assert d["eiv"] and {r["backend"] for r in d["eiv"]} >= {"structured"}


def test_front_door_and_eiv_sweep_tables():
    """The issue-13 benchmarks run at a small size; the structured gain equals the dense lstsq
    one and the two eiv backends agree (no timing is asserted)."""
    from ddpp_opt import bench

    rows = bench.front_door(4, 1, 200, repeats=1)
    assert [r["target"] for r in rows] == ["poles", "Target"]
    for r in rows:
        assert r["status"] == "optimal" and r["dF"] <= 1e-9, r
        assert all(r[k] > 0 for k in r if k.endswith("_ms")), r
    assert "| poles |" in bench.front_door_markdown(rows)
    eiv = bench.eiv_sweep((120,), repeats=1)
    assert {(r["backend"], r["N"]) for r in eiv} == {("structured", 120), ("casadi", 120)}
    casadi = next(r for r in eiv if r["backend"] == "casadi")
    assert casadi["dF"] <= 1e-5, eiv
    assert "| structured | 120 |" in bench.eiv_markdown(eiv)


def test_verdict_cost_table():
    """bench.verdict_cost (issue 11, the verdict against the solve) at a small size: the
    verdict's own work is a part of the place() call that includes it."""
    from ddpp_opt import bench

    rows = bench.verdict_cost(((4, 1, 200),), windows=2, repeats=2)
    assert [(r["n"], r["m"], r["N"]) for r in rows] == [(4, 1, 200)]
    r = rows[0]
    assert 0 < r["own_ms"] < r["with_ms"] and 0 < r["solve_ms"] < r["with_ms"], r
    assert "| 4 | 1 | 200 |" in bench.verdict_markdown(rows)

"""Tests of the real-plant battery (ddpp_opt/battery/, issue 11 deliverable 7)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import scipy.linalg

from ddpp_opt import battery as bt
from ddpp_opt.errors import SpecError

CONTINUOUS = [name for name in bt.PLANTS if bt._CATALOGUE[name][1]]

# Plants where noiseless ls did NOT place the poles with the dissertation's canonical target
# (the refined realization of issue 11 fixed both; the canonical failures stay recorded):
KNOWN_CANONICAL_FAILURES = {
    # x3 is driven by u1 alone: controllability indices (1, 3), the block-companion target has
    # (2, 2), so the identity has no exact solution; ls returns status "degenerate".
    "scipy-car": "controllability indices (1, 3) differ from the target's (2, 2)",
    # n = 11, m = 10: pole error 5.3e-2 although dA = 1e-8 (cond X 2e8, cond T 9e4).
    "scipy-big-11x10": "noiseless ls misses a pole by 5.3e-2",
}


def _spec(**over: object) -> dict:
    spec = {"title": "tiny", "seeds": 2, "plants": ["batch-reactor", "light-modes"],
            "conditions": ["meas-1e-3", "bias-1e-2"],
            "methods": [{"label": "ls", "method": "ls"}, {"label": "tls", "method": "tls"}]}
    spec.update(over)
    return spec


@pytest.mark.parametrize("name", CONTINUOUS)
def test_discretization_matches_expm(name: str) -> None:
    # hand check: ZOH = expm([[A, B], [0, 0]] h); the continuous model is the catalogue's
    build, continuous, h, _ = bt._CATALOGUE[name]
    A, B = build()
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * h)
    p = bt.make_plant(name)
    assert p.h == h
    np.testing.assert_allclose(p.A, E[:n, :n], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(p.B, E[:n, n:], rtol=1e-9, atol=1e-12)


def test_batch_reactor_is_knv_example() -> None:
    A, B = bt._CATALOGUE["batch-reactor"][0]()
    assert A.shape == (4, 4) and B.shape == (4, 2)
    assert A[0, 0] == 1.380 and B[1, 0] == 5.679 and B[2, 1] == -3.146 and B[3, 0] == 1.136
    Bs = bt._CATALOGUE["scipy-real"][0]()[1]
    assert Bs[0, 1] == 5.679 and Bs[3, 0] == -3.146  # scipy's row-major reading
    assert bt.make_plant("batch-reactor-15").window == 15
    assert bt.make_plant("batch-reactor").window == 240


def test_random_plant_spectral_radius_and_seed() -> None:
    p = bt.make_plant("random-6x2")
    assert (p.n, p.m) == (6, 2)
    assert abs(np.max(np.abs(np.linalg.eigvals(p.A))) - 1.05) < 1e-12
    np.testing.assert_array_equal(p.A, bt.make_plant("random-6x2").A)
    assert not np.allclose(p.A, bt.make_plant("random-6x2", seed=1).A)


@pytest.mark.parametrize("name", bt.PLANTS)
def test_initial_gain_is_dlqr_and_stabilizes(name: str) -> None:
    import control

    p = bt.make_plant(name)
    K, _, _ = control.dlqr(p.A, p.B, np.eye(p.n), np.eye(p.m))
    np.testing.assert_allclose(p.F0, -K, rtol=1e-6, atol=1e-9)  # F = -K
    assert np.max(np.abs(np.linalg.eigvals(p.A + p.B @ p.F0))) < 1
    assert np.max(np.abs(p.poles)) < 1
    poles = np.sort_complex(p.poles)
    np.testing.assert_allclose(poles, np.sort_complex(np.conj(poles)), atol=1e-12)


@pytest.mark.parametrize("name", bt.PLANTS)
def test_noiseless_ls_places_true_poles(name: str) -> None:
    case = bt.make_case(bt.make_plant(name), bt.CONDITIONS["none"], 0)
    row = bt._place_row(case, "ls", {"method": "ls"}, 0.1, 0.02)
    assert row["status"] == "optimal", row["message"]
    assert row["pole_error"] < 1e-7


@pytest.mark.parametrize("name", sorted(KNOWN_CANONICAL_FAILURES))
def test_known_canonical_failures_still_fail(name: str) -> None:
    # the canonical target's limitation, which the refined realization (the default) removes
    case = bt.make_case(bt.make_plant(name), bt.CONDITIONS["none"], 0)
    row = bt._place_row(case, "ls", {"method": "ls", "realization": "canonical",
                                     "normalize": False, "verify": False}, 0.1, 0.02)
    assert not (row["status"] == "optimal" and row["pole_error"] < 1e-7)


def test_spread_separates_repeated_real_poles() -> None:
    p = bt._spread(np.array([0.5, 0.9, 0.9, 0.9 + 1e-5, 0.3 + 0.1j, 0.3 - 0.1j]))
    real = np.sort(p[p.imag == 0].real)
    np.testing.assert_allclose(real, [0.5, 0.89, 0.9, 0.91], atol=1e-5)
    assert np.sum(p.imag != 0) == 2
    np.testing.assert_array_equal(bt._spread(np.array([0.1, 0.2])), [0.1, 0.2])


def test_crash_is_a_row(monkeypatch: pytest.MonkeyPatch, capsys) -> None:  # noqa: ANN001
    import sys

    def broken(traj, poles, **kw):  # noqa: ANN001, ANN003, ANN202
        raise ZeroDivisionError("bug")

    monkeypatch.setattr(sys.modules["ddpp_opt.place"], "place", broken)
    case = bt.make_case(bt.make_plant("batch-reactor"), bt.CONDITIONS["none"], 0)
    row = bt._place_row(case, "ls", {"method": "ls"}, 0.1, 0.02)
    assert row["status"] == "crash" and "ZeroDivisionError" in row["message"] and row["bad"]
    assert "crashed" in capsys.readouterr().err


def test_units_condition_keeps_the_physics() -> None:
    plant = bt.make_plant("batch-reactor")
    phys = bt.make_case(plant, bt.CONDITIONS["none"], 4)
    rec = bt.make_case(plant, bt.CONDITIONS["units"], 4)
    S = np.diag([1e-6, 1, 1, 1e3])
    np.testing.assert_allclose(rec.traj.x, S @ phys.traj.x, rtol=1e-12, atol=0)
    np.testing.assert_allclose(rec.traj.u, phys.traj.u, rtol=1e-12, atol=1e-14)
    # the recorded-units truth has the same closed-loop poles for the same physical gain
    lam = np.linalg.eigvals(rec.A + rec.B @ rec.F0)
    err, _ = bt.evaluate_gain(plant.A, plant.B, plant.F0, lam)
    assert err < 1e-9
    np.testing.assert_allclose(rec.traj.x[:, 1:], rec.A @ rec.traj.x[:, :-1] + rec.B @ rec.traj.u,
                               rtol=1e-9, atol=1e-9 * np.abs(rec.traj.x).max())


def test_noiseless_case_obeys_the_model_and_feedback() -> None:
    case = bt.make_case(bt.make_plant("cartpole-fast"), bt.CONDITIONS["none"], 1)
    x, u, v = case.traj.x, case.traj.u, case.traj.v
    np.testing.assert_allclose(x[:, 1:], case.A @ x[:, :-1] + case.B @ u, atol=1e-12)
    np.testing.assert_allclose(u, case.F0 @ x[:, :-1] + v, atol=1e-12)
    assert case.traj.K == 240 and np.abs(v).max() <= 1.0


@pytest.mark.parametrize("level", [1e-3, 1e-2])
def test_measurement_noise_level(level: float) -> None:
    plant = bt.make_plant("two-mass-spring", window=4000)
    clean = bt.make_case(plant, bt.CONDITIONS["none"], 2)
    rms = np.sqrt(np.mean(clean.traj.x ** 2, axis=1))
    case = bt.make_case(plant, bt.Condition("m", meas=level), 2)
    e = case.traj.x - case.traj.x_true
    np.testing.assert_allclose(np.std(e, axis=1), level * rms, rtol=0.1)
    np.testing.assert_allclose(case.meas_std, level * rms, rtol=1e-2)
    assert case.true_noise_std == tuple(case.meas_std)
    # feedback from the MEASURED state
    np.testing.assert_allclose(case.traj.u, case.F0 @ case.traj.x[:, :-1] + case.traj.v,
                               atol=1e-12)


def test_process_noise_and_bias_levels() -> None:
    plant = bt.make_plant("light-modes", window=4000)
    clean = bt.make_case(plant, bt.CONDITIONS["none"], 0)
    rms = np.sqrt(np.mean(clean.traj.x ** 2, axis=1))
    proc = bt.make_case(plant, bt.CONDITIONS["proc-1e-3"], 0)
    xt = proc.traj.x_true
    w = xt[:, 1:] - proc.A @ xt[:, :-1] - proc.B @ proc.traj.u
    np.testing.assert_allclose(np.std(w, axis=1), 1e-3 * rms, rtol=0.1)
    np.testing.assert_array_equal(proc.traj.x, xt)  # no measurement noise
    assert proc.true_noise_std == tuple(proc.proc_std)
    bias = bt.make_case(plant, bt.CONDITIONS["bias-1e-2"], 0)
    d = bias.traj.x - bias.traj.x_true
    np.testing.assert_allclose(np.abs(d.mean(axis=1)), 1e-2 * rms, rtol=0.1)
    np.testing.assert_allclose(d.std(axis=1), 1e-4 * rms, rtol=0.1)


def test_sensor_drift_quantization_and_colour() -> None:
    """The sensor conditions of formulations/real-plants-sensors.toml, each against its
    definition (ddpp_opt.battery.Condition)."""
    plant = bt.make_plant("light-modes", window=4000)
    clean = bt.make_case(plant, bt.CONDITIONS["none"], 0)
    rms = np.sqrt(np.mean(clean.traj.x ** 2, axis=1))
    K = 100 + 4000
    drift = bt.make_case(plant, bt.Condition("d", drift=0.3), 0)
    d = drift.traj.x - drift.traj.x_true  # a ramp from 0 at the first simulated sample
    np.testing.assert_allclose(np.abs(d[:, -1]), 0.3 * rms, rtol=1e-9)
    np.testing.assert_allclose(np.diff(d, axis=1), np.diff(d, axis=1)[:, :1] * np.ones(4000),
                               rtol=1e-6)
    np.testing.assert_allclose(np.abs(d[:, 0]), 0.3 * rms * 100 / K, rtol=1e-9)
    assert drift.true_noise_std is None
    quant = bt.make_case(plant, bt.Condition("q", quant=0.1), 0)
    q = 0.1 * rms[:, None]
    steps = quant.traj.x / q
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    assert np.all(np.abs(quant.traj.x - quant.traj.x_true) <= q / 2 * (1 + 1e-12))
    np.testing.assert_allclose(quant.meas_std, 0.1 * rms / np.sqrt(12), rtol=1e-12)
    # feedback from the quantized reading
    np.testing.assert_allclose(quant.traj.u, quant.F0 @ quant.traj.x[:, :-1] + quant.traj.v,
                               atol=1e-12)
    colour = bt.make_case(plant, bt.Condition("c", meas=1e-2, color=0.8), 0)
    e = colour.traj.x - colour.traj.x_true
    rho = np.sum(e[:, 1:] * e[:, :-1], axis=1) / np.sum(e ** 2, axis=1)
    np.testing.assert_allclose(rho, 0.8, atol=0.05)
    np.testing.assert_allclose(np.std(e, axis=1), 1e-2 * rms, rtol=0.15)
    with pytest.raises(SpecError, match=r"c\.color"):
        bt.Condition.from_toml({"name": "x", "color": 1.0}, "c")
    with pytest.raises(SpecError, match=r"c\.quant"):
        bt.Condition.from_toml({"name": "x", "quant": -1.0}, "c")


def test_sensor_battery_spec() -> None:
    """formulations/real-plants-sensors.toml: the tuned and stress plants under the three new
    sensor faults, alone and with process noise; no condition without a fault."""
    spec = bt.load_spec("formulations/real-plants-sensors.toml")
    assert len(spec.plants) == 16 and len(spec.conditions) == 9
    assert all(c.drift or c.quant or c.color for c in spec.conditions)
    assert {c.name for c in spec.conditions if c.proc} == {"quant-proc", "color-proc"}


def test_pole_error_matches_brute_force() -> None:
    rng = np.random.default_rng(7)
    A = rng.standard_normal((4, 4))
    B = rng.standard_normal((4, 2))
    F = rng.standard_normal((2, 4))
    poles = np.array([0.5, 0.2 + 0.3j, 0.2 - 0.3j, -0.4])
    lam = np.linalg.eigvals(A + B @ F)
    brute = min(max(abs(lam[i] - poles[j]) for i, j in enumerate(perm))
                for perm in itertools.permutations(range(4)))
    err, rho = bt.evaluate_gain(A, B, F, poles)
    assert err == pytest.approx(brute, rel=1e-12)
    assert rho == pytest.approx(np.max(np.abs(lam)))
    assert bt.evaluate_gain(A, B, np.full((2, 4), np.nan), poles) == (np.inf, np.inf)


def test_rows_reproducible_and_flags() -> None:
    spec = _spec(seeds=1)
    a = bt.run_battery(spec, seeds=[3])
    b = bt.run_battery(spec, seeds=[3])
    c = bt.run_battery(spec, seeds=[4])
    drop = ("seconds",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in a] == \
           [{k: v for k, v in r.items() if k not in drop} for r in b]
    assert [r["pole_error"] for r in a] != [r["pole_error"] for r in c]
    assert len(a) == 2 * 2 * 2
    for r in a:
        assert r["bad"] == (not (r["rho"] < 1 and r["pole_error"] <= 0.1))
        assert r["good"] == (r["pole_error"] <= 0.02)


def test_workers_give_the_same_rows_in_the_same_order() -> None:
    spec = _spec(seeds=2)
    seen: list[int] = []
    serial = bt.run_battery(spec, progress=lambda i, tot, row: seen.append(i))
    pool = bt.run_battery(spec, workers=2)
    drop = ("seconds",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in pool] == \
           [{k: v for k, v in r.items() if k not in drop} for r in serial]
    assert seen == list(range(1, len(serial) + 1))  # one callback per placement, in order


def test_summarize_counts() -> None:
    rows = [
        {"plant": "p", "condition": "c", "seed": 0, "method": "ls", "status": "optimal",
         "pole_error": 0.5, "bad": True, "good": False},
        {"plant": "p", "condition": "c", "seed": 1, "method": "ls", "status": "suspect",
         "pole_error": 0.3, "bad": True, "good": False},
        {"plant": "p", "condition": "c", "seed": 0, "method": "tls", "status": "optimal",
         "pole_error": 0.01, "bad": False, "good": True},
        {"plant": "p", "condition": "c", "seed": 0, "method": "two-step", "status": "optimal",
         "pole_error": 0.004, "bad": False, "good": True},
        {"plant": "p", "condition": "c", "seed": 0, "method": "auto", "status": "optimal",
         "pole_error": 0.005, "bad": False, "good": True},
        {"plant": "p", "condition": "c", "seed": 0, "method": "eiv-true", "status": "optimal",
         "pole_error": 0.002, "bad": False, "good": True},
    ]
    s = bt.summarize(rows)
    v = s["verdict"]
    assert (v["bad"], v["bad_flagged"], v["bad_optimal"], v["good"], v["good_flagged"]) == \
           (2, 1, 1, 1, 0)
    assert v["hit_rate"] == 0.5 and v["false_alarm_rate"] == 0.0
    assert v["by_condition"]["c"]["bad_optimal"] == 1 and v["by_plant"]["p"]["good"] == 1
    cell = next(c for c in s["cells"] if c["method"] == "ls")
    assert cell["median_pole_error"] == pytest.approx(0.4) and cell["bad_optimal"] == 1
    a = s["auto"]["cells"][0]
    assert a["ratio_best"] == pytest.approx(0.005 / 0.004)
    assert a["ratio_eiv"] == pytest.approx(2.5)
    assert s["auto"]["within_1.25_best"] == 1 and s["auto"]["worse_2x_eiv"] == 1
    assert "| p | c |" in bt.markdown(s)
    # a noiseless cell: errors at the rounding level compare as equal, not as 2.5x worse
    exact = [dict(r, condition="none", pole_error=r["pole_error"] * 1e-11) for r in rows]
    a = bt.summarize(exact)["auto"]["cells"][0]
    assert a["ratio_best"] == 1.0 and a["ratio_eiv"] == 1.0


def test_summarize_counts_the_auto_criteria_per_block_of_seeds() -> None:
    """Ten seeds of one cell: auto at 2x ls in seeds 0-4 (its block median too), equal in
    5-9, eiv at 1/3 of auto in seeds 5-9 only; over all ten seeds auto's median is 1.36x, so
    the cell misses, and per block of five: 1 then 0 above 1.25x, 0 then 1 worse than 2x eiv.
    The per-cell best method over all seeds is ls (auto's median is 1.36x), which misses in
    no block. Nine seeds give no blocks."""
    rows = []
    for seed in range(10):
        ls = 0.01 * (1 + seed)
        auto = 2 * ls if seed < 5 else ls
        eiv = auto if seed < 5 else auto / 3
        for method, e in (("ls", ls), ("tls", 10 * ls), ("two-step", 10 * ls), ("iv", 10 * ls),
                          ("auto", auto), ("eiv-true", eiv)):
            rows.append({"plant": "p", "condition": "c", "seed": seed, "method": method,
                         "status": "optimal", "pole_error": e, "bad": False, "good": True})
    a = bt.summarize(rows)["auto"]
    assert a["within_1.25_best"] == 0
    assert a["blocks"] == [
        {"seeds": [0, 4], "above_1.25_best": 1, "oracle_above_1.25_best": 0, "worse_2x_eiv": 0},
        {"seeds": [5, 9], "above_1.25_best": 0, "oracle_above_1.25_best": 0, "worse_2x_eiv": 1}]
    assert ("per block of 5 seeds (0-4, 5-9): cells above 1.25x best 1, 0 (the per-cell best "
            "method of all seeds: 0, 0)") in bt.markdown(bt.summarize(rows))
    assert "blocks" not in bt.summarize([r for r in rows if r["seed"] < 9])["auto"]


def test_the_best_method_in_hindsight_misses_a_block_where_another_is_luckier() -> None:
    """Ten seeds, auto = ls seed for seed; tls is 10x ls in seeds 0-4 and half of it in 5-9.
    Over all seeds ls (and auto) have the smallest median, so ls is the oracle; in block 5-9
    tls's median is half of ls's: auto and the oracle both miss there (2x), neither in 0-4."""
    rows = []
    for seed in range(10):
        ls = 0.01 * (1 + seed)
        tls = 10 * ls if seed < 5 else ls / 2
        for method, e in (("ls", ls), ("tls", tls), ("two-step", 10 * ls), ("iv", 10 * ls),
                          ("auto", ls), ("eiv-true", ls)):
            rows.append({"plant": "p", "condition": "c", "seed": seed, "method": method,
                         "status": "optimal", "pole_error": e, "bad": False, "good": True})
    blocks = bt.summarize(rows)["auto"]["blocks"]
    assert [b["above_1.25_best"] for b in blocks] == [0, 1]
    assert [b["oracle_above_1.25_best"] for b in blocks] == [0, 1]


def test_noise_std_true_is_passed_to_eiv(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = []

    def fake_place(traj, poles, **kw):  # noqa: ANN001, ANN003, ANN202
        seen.append(kw)
        raise bt.DDPPError("boom")

    import sys

    monkeypatch.setattr(sys.modules["ddpp_opt.place"], "place", fake_place)
    case = bt.make_case(bt.make_plant("batch-reactor"), bt.CONDITIONS["meas-1e-3"], 0)
    row = bt._place_row(case, "eiv-true", {"method": "eiv", "noise_std": "true"}, 0.1, 0.02)
    assert seen[0]["noise_std"] == case.true_noise_std
    assert row["status"] == "error" and "boom" in row["message"] and row["bad"]
    clean = bt.make_case(bt.make_plant("batch-reactor"), bt.CONDITIONS["none"], 0)
    bt._place_row(clean, "eiv-true", {"method": "eiv", "noise_std": "true"}, 0.1, 0.02)
    assert "noise_std" not in seen[1]


def test_shipped_spec_loads() -> None:
    spec = bt.load_spec("formulations/real-plants.toml")
    assert len(spec.seeds) == 5
    assert {p.name for p in spec.plants} >= {"batch-reactor", "batch-reactor-15", "cartpole-fast",
                                            "two-mass-spring", "light-modes", "random-6x2"}
    assert spec.methods["eiv-true"] == {"method": "eiv", "noise_std": "true"}
    assert spec.verdict_labels == ("ls", "tls")
    n_rows = len(spec.plants) * len(spec.conditions) * len(spec.seeds)
    assert n_rows * len(spec.verdict_labels) >= 200


@pytest.mark.parametrize("over, key", [
    ({"colour": 1}, "colour"),
    ({"plants": ["nope"]}, "plants[0]"),
    ({"plants": [{"name": "batch-reactor", "hh": 1}]}, "plants[0]"),
    ({"conditions": ["meas-1e-9"]}, "conditions[0]"),
    ({"conditions": [{"name": "x", "meas": -1.0}]}, "conditions[0].meas"),
    ({"methods": [{"method": "ls"}]}, "methods[0].label"),
    ({"methods": [{"label": "a", "method": "eiv", "noise_std": "yes"}]}, "methods[0].noise_std"),
    ({"seeds": "five"}, "seeds"),
    ({"verdict": {"label": ["ls"]}}, "verdict"),
    ({"kind": "study"}, "kind"),
    ({"plants": [{"name": "batch-reactor", "poles": [0.1, [0.2], 0.3, 0.4]}]},
     "plants[0].poles[1]"),
    ({"plants": [{"name": "batch-reactor", "window": 1}]}, "plants[0].window"),
    ({"conditions": [{"name": "x", "units": [0.0]}]}, "conditions[0].units"),
    ({"conditions": [{"name": "x", "delay": 1.5}]}, "conditions[0].delay"),
    ({"conditions": [{"name": "x", "sat": -2.0}]}, "conditions[0].sat"),
])
def test_spec_errors_name_the_key(over: dict, key: str) -> None:
    with pytest.raises(SpecError, match=key.replace("[", r"\[").replace("]", r"\]")):
        bt.load_spec(_spec(**over))


def test_user_plant_from_matrices() -> None:
    """A plant entry with A and B: continuous with h (ZOH = expm([[A, B], [0, 0]] h), checked
    by hand), discrete without; LQR initial gain and 0.9 x its poles as for the catalogue."""
    A, B, h = np.array([[0.0, 1.0], [-2.0, -0.3]]), np.array([[0.0], [1.0]]), 0.1
    entry = bt.PlantEntry.from_toml({"name": "osc", "h": h, "A": A.tolist(), "B": [0.0, 1.0]},
                                    "plants[0]")
    p = entry.build()
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * h)
    np.testing.assert_allclose(p.A, E[:2, :2], rtol=1e-12)
    np.testing.assert_allclose(p.B, E[:2, 2:], rtol=1e-12)
    np.testing.assert_allclose(p.F0, bt.lqr_gain(p.A, p.B))
    np.testing.assert_allclose(np.sort_complex(p.poles),
                               np.sort_complex(0.9 * np.linalg.eigvals(p.A + p.B @ p.F0)))
    d = bt.PlantEntry.from_toml({"name": "d", "A": [[0.5, 1.0], [0.0, 1.2]], "B": [[0], [1]]},
                                "plants[0]").build()
    np.testing.assert_array_equal(d.A, [[0.5, 1.0], [0.0, 1.2]])
    assert d.h == 1.0 and d.window == 240


@pytest.mark.parametrize("entry, key", [
    ({"name": "x", "A": [[1.0, 0.0]], "B": [[1.0]]}, r"plants\[0\]\.A: expected a square"),
    ({"name": "x", "A": [[1.0]], "B": [[1.0], [2.0]]}, r"plants\[0\]\.B: expected 1 rows"),
    ({"name": "x", "A": [[1.0]]}, r"plants\[0\]: give both A and B"),
    ({"name": "x", "A": [[1.0, 2.0], [3.0]], "B": [1.0, 2.0]},
     r"plants\[0\]\.A: expected a matrix"),
    ({"name": "x", "A": [["a"]], "B": [[1.0]]}, r"plants\[0\]\.A: expected a matrix"),
    ({"name": "x", "A": [[1.0]], "B": [[1.0]], "h": -1.0}, r"plants\[0\]\.h: expected a finite"),
    ({"name": "x", "A": [[1.0, 0.0], [0.0, 2.0]], "B": [[1.0], [0.0]]}, "not controllable"),
    ({"name": "x", "A": [[0.5, 0.0], [0.0, 1.2]], "B": [[0.0], [1.0]]},
     r"plants\[0\]: \(A, B\): the pair is not controllable; the mode at 0.5"),
    ({"name": "x", "A": [[1.0, 0.0], [0.0, 1.0]], "B": [[1.0, 2.0], [2.0, 4.0]]},
     r"plants\[0\]\.B: expected full column rank"),
    ({"name": "batch-reactor", "A": [[0.5]], "B": [[1.0]]}, "is a catalogue plant"),
    ({"name": "batch-reactor", "h": float("inf")}, r"plants\[0\]\.h: expected a finite"),
    ({"name": "batch-reactor", "h": 0.0}, r"plants\[0\]\.h: expected a finite"),
])
def test_user_plant_errors_name_the_key(entry: dict, key: str) -> None:
    with pytest.raises(SpecError, match=key):
        bt.load_spec(_spec(plants=[entry]))


def test_delay_on_a_plant_without_a_continuous_model_fails_before_running() -> None:
    """A negative real eigenvalue has no real logarithm: no input delay can be simulated;
    the battery says so, naming both, before any placement."""
    spec = _spec(plants=[{"name": "neg", "A": [[-0.5, 0.0], [0.0, 0.9]], "B": [[1.0], [1.0]]}],
                 conditions=[{"name": "late", "delay": 0.02}])
    with pytest.raises(SpecError, match="condition 'late' on plant 'neg'.*logm"):
        bt.run_battery(spec, seeds=1, progress=lambda *a: pytest.fail("a placement ran"))


@pytest.mark.parametrize("kw, key", [({"plants": ["nope"]}, "plants"),
                                     ({"conditions": ["meas-1e-9"]}, "conditions"),
                                     ({"methods": ["eiv-true"]}, "methods")])
def test_run_filters_name_what_the_spec_lacks(kw: dict, key: str) -> None:
    with pytest.raises(SpecError, match=rf"^{key}: .*valid: "):
        bt.run_battery(_spec(), seeds=1, **kw)


@pytest.mark.parametrize("over, key", [
    ({"plants": [{"name": "batch-reactor", "amplitude": -1.0}]},
     r"plants\[0\]\.amplitude: expected a finite number > 0, got -1"),
    ({"plants": [{"name": "batch-reactor", "amplitude": 0}]}, r"plants\[0\]\.amplitude"),
    ({"plants": [{"name": "batch-reactor", "shrink": 1.5}]},
     r"plants\[0\]: plant batch-reactor: the target poles \(shrink = 1.5 x the LQR"),
    ({"plants": [{"name": "batch-reactor", "poles": [0.5, 0.4]}]},
     r"plants\[0\]: plant batch-reactor\.poles: expected 4 poles, got 2"),
    ({"conditions": ["meas-1e-3", {"name": "meas-1e-3", "meas": 1e-2}]},
     r"conditions\[1\]\.name: duplicate name 'meas-1e-3'"),
    ({"methods": [{"label": "ls", "method": "lss"}]},
     r"methods\[0\]: method: unknown formulation 'lss'"),
    ({"methods": [{"label": "ls", "method": "ls", "alpha": 1.0}]},
     r"methods\[0\]: options: unknown option\(s\) \['alpha'\] for method 'ls'"),
    ({"methods": [{"label": "ls", "method": "ls", "noise_std": "true"}]},
     r"methods\[0\]: options: unknown option\(s\) \['noise_std'\]"),
    ({"methods": [{"label": "ls", "method": "ls", "backend": "casadi"}]},
     r"methods\[0\]: backend: 'ls' does not support backend 'casadi'"),
    ({"methods": [{"label": "a", "method": "auto", "noise_std": [1.0]}]},
     r"methods\[0\]: options: method 'auto' chooses its own options"),
    ({"verdict": {"labels": ["ls", "lsq"]}},
     r"verdict\.labels: 'lsq' is not a method label; valid: ls, tls"),
    ({"auto": {"compare": ["ls", "iv"]}}, r"auto\.compare: 'iv' is not a method label"),
    ({"auto": {"label": "auto"}}, r"auto\.label: 'auto' is not a method label"),
    ({"auto": {"label": {"x": 1}}}, r"auto\.label: expected str"),
])
def test_spec_mistakes_fail_at_load_naming_the_key(over: dict, key: str) -> None:
    """Found by a hold-out run (session 11): each of these was accepted and then failed per
    row, merged cells, scored against nothing (ratio inf) or blamed the wrong key."""
    with pytest.raises(SpecError, match=key):
        bt.load_spec(_spec(**over))
    spec = _spec(methods=[{"label": "e", "method": "eiv", "noise_std": "true"},
                          {"label": "a", "method": "auto", "offset": True}],
                 verdict={"labels": ["e"]}, auto={"label": "a", "compare": ["e"], "eiv": "e"})
    assert bt.load_spec(spec).methods["e"] == {"method": "eiv", "noise_std": "true"}


def test_duplicate_plant_names_and_a_name_string_filter() -> None:
    with pytest.raises(SpecError, match=r"plants\[1\]\.name: duplicate name"):
        bt.load_spec(_spec(plants=["batch-reactor", {"name": "batch-reactor", "h": 0.2}]))
    rows = bt.run_battery(_spec(), seeds=1, plants="light-modes", conditions=["meas-1e-3"])
    assert {r["plant"] for r in rows} == {"light-modes"} and len(rows) == 2


def test_unseen_spec_declares_its_plants() -> None:
    """formulations/real-plants-unseen.toml: twelve plants by their matrices, none from the
    catalogue; the aircraft pitch model is CTMS' (A[0, 1] = 56.7) sampled at 0.05 s."""
    spec = bt.load_spec("formulations/real-plants-unseen.toml")
    assert len(spec.plants) == 12 and not {p.name for p in spec.plants} & set(bt.PLANTS)
    pitch = next(p for p in spec.plants if p.name == "aircraft-pitch")
    Ac = np.array([[-0.313, 56.7, 0], [-0.0139, -0.426, 0], [0, 56.7, 0]])
    np.testing.assert_allclose(pitch.A, scipy.linalg.expm(Ac * 0.05), rtol=1e-12)
    assert len(spec.conditions) == 12


def test_holdout3_spec_declares_its_plants() -> None:
    """formulations/real-plants-holdout3.toml (session 15): twelve plants by their matrices,
    none from the catalogue or the unseen battery, the five conditions of issue 11 among its
    nine; the distillation column is ten first-order lags in three decoupled single-input
    parts (the structure behind tests/test_realization.py), sampled at h = 1."""
    spec = bt.load_spec("formulations/real-plants-holdout3.toml")
    unseen = {p.name for p in bt.load_spec("formulations/real-plants-unseen.toml").plants}
    names = {p.name for p in spec.plants}
    assert len(names) == 12 and not names & (set(bt.PLANTS) | unseen)
    assert {"meas-1e-3", "meas-1e-2", "proc-1e-3", "bias-1e-2", "units"} <= {
        c.name for c in spec.conditions}
    col = next(p for p in spec.plants if p.name == "distillation-olmr-3x3")
    assert np.max(np.abs(col.A - np.diag(np.diag(col.A)))) < 1e-15  # expm: rounding only
    assert [int(np.argmax(np.abs(row))) for row in col.B] == [0] * 3 + [1] * 3 + [2] * 4
    assert np.sum(np.abs(col.B) > 1e-15 * np.abs(col.B).max()) == 10
    assert all(np.max(np.abs(p.poles)) < 1 for p in spec.plants)


def test_spec_tables_are_typed() -> None:
    entry = bt.PlantEntry.from_toml({"name": "batch-reactor", "poles": [0.1, [0.2, 0.1],
                                                                        [0.2, -0.1], 0.3]},
                                    "plants[0]")
    assert entry.poles == (0.1, 0.2 + 0.1j, 0.2 - 0.1j, 0.3) and entry.window is None
    assert bt.PlantEntry.from_toml("light-modes", "plants[0]") == bt.PlantEntry("light-modes")
    np.testing.assert_array_equal(entry.build().poles, [0.1, 0.2 + 0.1j, 0.2 - 0.1j, 0.3])
    assert bt.Condition.from_toml("meas-1e-3", "c") is bt.CONDITIONS["meas-1e-3"]
    assert bt.Condition.from_toml({"name": "u", "units": [2]}, "c") == bt.Condition(
        "u", units=(2.0,))
    method = bt.MethodSpec.from_toml({"label": "e", "method": "eiv", "noise_std": "true"}, "m")
    assert method == bt.MethodSpec("e", {"method": "eiv", "noise_std": "true"})


def test_main_json_and_outputs(tmp_path, capsys) -> None:  # noqa: ANN001
    spec = tmp_path / "tiny.toml"
    spec.write_text('title = "tiny"\nseeds = 1\nplants = ["batch-reactor"]\n'
                    'conditions = ["meas-1e-3"]\n[[methods]]\nlabel = "ls"\nmethod = "ls"\n')
    out = tmp_path / "out"
    assert bt.main([str(spec), "--json", "--out", str(out), "--seeds", "2"]) == 0
    captured = capsys.readouterr()
    obj = json.loads(captured.out)
    assert len(obj["rows"]) == 2 and obj["summary"]["verdict"]["placements"] == 2
    assert "[2/2]" in captured.err
    assert (out / "rows.csv").read_text().startswith("plant,condition,seed,method,status")
    assert "Median true pole error" in (out / "summary.md").read_text()
    assert bt.main([str(tmp_path / "missing.toml")]) == 2

"""The parts of the online estimator (ddpp_opt.online.data / solve / safeguards / compose):
each accumulator's factor against the batch computation, compositions by hand against the
named variants, reset, the shared closed loop and the typed spec."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ddpp_opt.errors import InvalidParameterError
from ddpp_opt.identity import kron_system
from ddpp_opt.metrics import matlab_sort
from ddpp_opt.online import (
    COMPOSITIONS,
    VARIANTS,
    OnlineEstimator,
    OnlineSpec,
    Pipeline,
    load_spec,
    run_online,
)
from ddpp_opt.online.data import (
    CentredForgetting,
    CentredSlidingWindow,
    Forgetting,
    Prefilter,
    RowMap,
    SlidingWindow,
    SquareWindow,
)
from ddpp_opt.online.safeguards import HistoryModel, InnovationGate, StabilityCheck
from ddpp_opt.online.solve import LSSolver, Recovery, SquareSolver, TLSSolver
from ddpp_opt.result import Status
from ddpp_opt.simulate import LinearPlant, closed_loop, simulate
from ddpp_opt.target import Target

TARGET = Target.from_poles([0.3, 0.5, 0.6, 0.7])
N_, M_ = 4, 1
Q = 2 * N_ + M_
SPEC = Path(__file__).parent.parent / "formulations" / "chapter-4-online.toml"


def transitions(K: int, seed: int = 0, c: float = 0.0) -> np.ndarray:
    """K transitions z_j = [x(j); u(j); x(j+1)] of a noisy linear plant (rows)."""
    rng = np.random.default_rng(seed)
    A, B = rng.standard_normal((4, 4)) / 2, rng.standard_normal((4, 1))
    x, rows = rng.standard_normal(4), []
    for _ in range(K):
        u = rng.uniform(-1, 1, 1)
        x1 = A @ x + B @ u + c + 1e-2 * rng.standard_normal(4)
        rows.append(np.concatenate([x, u, x1]))
        x = x1
    return np.array(rows)


def batch_XU(Z: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """[X U] of (1.17)-(1.18) for the transitions Z (rows), rows weighted by sqrt(w)."""
    Y0, U0, Y1 = Z[:, :N_].T, Z[:, N_: N_ + M_].T, Z[:, N_ + M_:].T
    X, U = kron_system(Y1, Y0, U0, TARGET.Ad, TARGET.Bd)
    XU = np.column_stack([X, U])
    if w is not None:
        XU = XU * np.sqrt(np.tile(w, N_))[:, None]
    return XU


def gram(R: np.ndarray) -> np.ndarray:
    R = np.triu(R[: R.shape[1]])
    return R.T @ R


def test_row_map_gives_the_kronecker_rows():
    Z = transitions(7)
    rows = RowMap(TARGET, 7).rows(Z)
    XU = batch_XU(Z)  # rows (i, j); the map gives (j, i): a permutation
    perm = np.arange(4 * 7).reshape(4, 7).T.ravel()
    assert np.array_equal(rows, XU[perm])


def test_square_window_is_the_square_system_of_the_last_n_plus_m_transitions():
    Z = transitions(9)
    acc = SquareWindow(TARGET, RowMap(TARGET, 5))
    for z in Z:
        acc.add(z)
    XU = acc.system(False)
    assert XU.shape == (20, 21) and acc.ready(False)
    assert np.allclose(XU.T @ XU, batch_XU(Z[-5:]).T @ batch_XU(Z[-5:]), rtol=1e-12)


@pytest.mark.parametrize("N", [6, 40])
def test_sliding_window_factor_equals_the_batch_gram(N):
    Z = transitions(70, seed=1)
    acc = SlidingWindow(TARGET, RowMap(TARGET, Q), N)
    for z in Z:
        acc.add(z)
    G = batch_XU(Z[-N:]).T @ batch_XU(Z[-N:])
    assert np.allclose(gram(acc.system(False)), G, rtol=1e-10, atol=1e-12 * np.abs(G).max())


def test_forgetting_factor_equals_the_weighted_batch_gram():
    Z, lam = transitions(60, seed=2), 0.9
    acc = Forgetting(TARGET, RowMap(TARGET, Q), lam)
    for z in Z:
        acc.add(z)
    XU = batch_XU(Z, lam ** np.arange(59, -1, -1.0))
    G = XU.T @ XU
    assert np.allclose(gram(acc.system(False)), G, rtol=1e-10, atol=1e-12 * np.abs(G).max())


@pytest.mark.parametrize("make", [
    lambda rows: CentredSlidingWindow(TARGET, rows, 30),
    lambda rows: CentredForgetting(TARGET, rows, 1.0),
])
def test_offset_accumulators_give_the_centred_gram_and_the_mean(make):
    Z = transitions(30, seed=3, c=0.5)
    acc = make(RowMap(TARGET, Q + 1))
    for z in Z:
        acc.add(z)
    R = acc.system(True)
    Zc = Z - Z.mean(axis=0)
    G = batch_XU(Zc).T @ batch_XU(Zc)
    assert np.allclose(gram(R), G, rtol=1e-9, atol=1e-11 * np.abs(G).max())
    assert np.allclose(acc.zbar, Z.mean(axis=0), rtol=1e-12)


def test_prefilter_is_the_moving_average():
    Z = transitions(8)
    pf = Prefilter(Q, 3)
    out = [pf.update(z) for z in Z]
    assert out[0] is None and out[1] is None
    assert np.allclose(out[-1], Z[-3:].mean(axis=0), rtol=1e-14)
    pf.reset()
    assert pf.update(Z[0]) is None


def test_ls_and_tls_solvers_equal_the_batch_solutions():
    Z = transitions(50, seed=4)
    XU = batch_XU(Z)
    R = np.linalg.qr(XU, mode="r")
    verdict, rcond, eta = LSSolver(20, 1e10).solve(R)
    assert verdict == "" and rcond > 0
    assert np.allclose(eta, np.linalg.lstsq(XU[:, :20], XU[:, 20], rcond=None)[0], rtol=1e-9)
    tls = TLSSolver(20, 1e10)
    eta_t = tls.solve(R)[2]
    v = np.linalg.svd(XU)[2][-1]
    assert np.allclose(eta_t, v[:20] / -v[20], rtol=1e-8)
    assert tls.w is not None
    tls.reset()
    assert tls.w is None
    sq = SquareSolver(20, 1e10).solve(batch_XU(Z[:5]))
    assert np.allclose(sq[2], np.linalg.solve(batch_XU(Z[:5])[:, :20], batch_XU(Z[:5])[:, 20]))
    assert SquareSolver(20, 1e10).solve(np.zeros((20, 21)))[0] == "singular"


def test_recovery_splits_eta_by_the_layout():
    T, F = np.eye(4) * 2.0, np.arange(4.0)[None]
    F_, A, B = Recovery(TARGET.layout, TARGET.Ad, TARGET.Bd, 1e12).recover(
        TARGET.layout.pack(T, F))
    assert np.array_equal(F_, F) and np.allclose(B, TARGET.Bd / 2)
    assert np.allclose(A, np.linalg.solve(T, TARGET.Ad @ T - TARGET.Bd @ F))
    assert Recovery(TARGET.layout, TARGET.Ad, TARGET.Bd, 1e12).recover(np.zeros(20)) is None


def test_history_model_is_the_least_squares_fit():
    Z = transitions(80, seed=5)
    h = HistoryModel(N_, M_, 0, 1.0)
    for z in Z:
        h.add(z)
    theta = np.linalg.lstsq(Z[:, : N_ + M_], Z[:, N_ + M_:], rcond=None)[0]
    assert h.theta is not None and np.allclose(h.theta, theta, rtol=1e-9)
    assert np.allclose(h.predict(Z[-1]), Z[-1, : N_ + M_] @ theta)
    h.reset()
    assert h.theta is None and h.predict(Z[-1]) is None


def test_gate_flags_a_jump_after_it_has_learned_the_scale():
    gate, rng = InnovationGate(2, 6.0), np.random.default_rng(0)
    assert not any(gate.outlier(rng.standard_normal(2), np.zeros(2)) for _ in range(40))
    assert gate.outlier(np.array([100.0, 0.0]), np.zeros(2))
    gate.reset()
    assert not gate.outlier(np.array([100.0, 0.0]), np.zeros(2))  # a fresh gate learns


def test_stability_check_against_the_previous_model():
    A, B = np.diag([0.5, 0.5]), np.eye(2)
    check = StabilityCheck(2, 0.98)
    assert check.stable(np.zeros((2, 2)), np.zeros((2, 2)), A, B, True)
    assert not check.stable(np.eye(2), np.zeros((2, 2)), A, B, True)  # rho = 1.5
    assert check.stable(np.eye(2), np.zeros((2, 2)), A, B, False)  # nothing to check against


def feed(est: OnlineEstimator, K: int = 300, seed: int = 6) -> list:
    rng = np.random.default_rng(seed)
    A, B = rng.standard_normal((4, 4)) / 2, rng.standard_normal((4, 1))
    x, u, steps = rng.standard_normal(4), None, []
    for k in range(K):
        xm = x + 1e-3 * rng.standard_normal(4)
        if k % 41 == 7:
            xm[0] = np.nan
        st = est.update(xm, u)
        steps.append(st)
        u = st.F @ st.x + rng.uniform(-1, 1, 1)
        x = A @ x + B @ u
    return steps


def same(a: list, b: list) -> bool:
    return all(np.array_equal(s.F, t.F) and np.array_equal(s.A, t.A) and s.reason == t.reason
               and (s.cond == t.cond or (np.isnan(s.cond) and np.isnan(t.cond)))
               for s, t in zip(a, b, strict=True))


def test_a_composition_built_by_hand_equals_the_named_variant():
    est = OnlineEstimator(TARGET, "window-tls", window=50, prefilter=2)
    rows = RowMap(TARGET, Q)
    history = HistoryModel(N_, M_, 0, 0.995)
    est.pipeline = Pipeline(
        data=SlidingWindow(TARGET, rows, 50), solver=TLSSolver(rows.p, 1e10),
        recovery=Recovery(TARGET.layout, TARGET.Ad, TARGET.Bd, 1e12),
        prefilter=Prefilter(Q, 2), gate=InnovationGate(N_, 6.0), history=history,
        check=StabilityCheck(N_, 0.98, history))
    est.reset()
    named = OnlineEstimator(TARGET, "window-tls", window=50, prefilter=2)
    assert same(feed(est), feed(named))


def test_a_pipeline_of_parts_that_do_not_fit_is_refused():
    rows = RowMap(TARGET, Q)
    rec = Recovery(TARGET.layout, TARGET.Ad, TARGET.Bd, 1e12)
    with pytest.raises(InvalidParameterError, match="solver: LSSolver takes the R factor"):
        Pipeline(SquareWindow(TARGET, rows), LSSolver(rows.p, 1e10), rec)
    with pytest.raises(InvalidParameterError, match="solver: SquareSolver takes the square"):
        Pipeline(SlidingWindow(TARGET, rows, 30), SquareSolver(rows.p, 1e10), rec)
    with pytest.raises(InvalidParameterError, match="check: its history model"):
        Pipeline(SlidingWindow(TARGET, rows, 30), LSSolver(rows.p, 1e10), rec,
                 check=StabilityCheck(N_, 0.98, HistoryModel(N_, M_, 0, 0.99)))


@pytest.mark.parametrize("variant", VARIANTS)
def test_each_variant_is_its_composition(variant):
    est = OnlineEstimator(TARGET, variant)
    comp = COMPOSITIONS[variant]
    data = {"square": SquareWindow, "window": SlidingWindow, "forgetting": Forgetting}
    assert type(est.pipeline.data) is data[comp.data]
    if comp.data == "forgetting":
        assert type(OnlineEstimator(TARGET, variant, offset=True).pipeline.data) is \
            CentredForgetting
    assert type(est.pipeline.solver) is comp.solver
    assert (est.pipeline.check is None) == (comp.check == "none")


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("offset", [False, True, "auto"])
def test_reset_returns_to_the_initial_state(variant, offset):
    est = OnlineEstimator(TARGET, variant, offset=offset)
    first = feed(est)
    assert est.updates > 0 and sum(est.hold_counts.values()) > 0
    est.reset()
    assert est.k == 0 and est.updates == 0 and not any(est.hold_counts.values())
    assert not est.F.any() and est.first_update_k is None
    assert same(feed(est), first)


def test_step_status_is_the_result_enum():
    steps = feed(OnlineEstimator(TARGET, "algorithm1"), 20)
    assert steps[0].status is Status.HELD and steps[0].held and not steps[0].accepted
    assert any(s.status is Status.UPDATED and s.accepted for s in steps)
    assert steps[0].status == "held"  # a str enum: old comparisons keep working


def test_matlab_sort_along_an_axis_sorts_each_row():
    rng = np.random.default_rng(0)
    E = np.linalg.eigvals(rng.standard_normal((30, 4, 4)))
    rows = matlab_sort(E, axis=-1)
    assert all(np.array_equal(rows[i], matlab_sort(E[i])) for i in range(30))


def test_simulate_and_run_online_share_the_loop_bit_for_bit():
    rng = np.random.default_rng(3)
    A, B = np.diag([0.9, 0.5, 0.2]), rng.standard_normal((3, 1))
    F, v, x0 = np.zeros((1, 3)), rng.uniform(-1, 1, (1, 40)), rng.standard_normal(3)
    ref = simulate(LinearPlant(A, B), F, v, x0)
    run = run_online(LinearPlant(A, B), None, v, x0, F=F)
    assert np.array_equal(run.x, ref.x_true) and np.array_equal(run.u, ref.u)
    xs, us, steps, diverged = closed_loop(LinearPlant(3 * np.eye(3), B), x0, 1000,
                                          lambda k, x: v[:, 0], x_max=1e3)
    assert diverged and steps < 1000 and np.isnan(xs[:, steps + 1:]).all()


def test_run_online_time_axis_is_last():
    rng = np.random.default_rng(4)
    A, B = rng.standard_normal((4, 4)) / 2, rng.standard_normal((4, 1))
    run = run_online(LinearPlant(A, B), OnlineEstimator(TARGET, "algorithm1"),
                     rng.uniform(-1, 1, (1, 30)), np.ones(4))
    assert run.F.shape == (1, 4, 30) and run.A.shape == (4, 4, 30) and run.B.shape == (4, 1, 30)
    assert run.x.shape == (4, 31) and run.u.shape == (1, 30) and run.accepted.shape == (30,)


def test_spec_is_typed_and_keeps_the_dict_view():
    spec = load_spec(SPEC)
    assert isinstance(spec, OnlineSpec) and spec.plant.model == "robot-2d"
    assert spec.runs[2].variant == "window-tls" and dict(spec.runs[2].options)["window"] == 200
    assert spec.runs[5].burst is not None and spec.runs[5].burst.samples(0.01, 2000)[:2] == (
        1000, 1050)
    assert spec["runs"][0] == spec.runs[0].to_dict()
    assert spec["plant"] == {"model": "robot-2d", "preset": "chapter2-fit", "h": 0.01}
    assert hash(spec) == hash(load_spec(SPEC))  # frozen, hashable: a cache key

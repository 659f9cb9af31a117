"""place(): exact recovery from noiseless data, agreement with independent placements, errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from problems import random_closed_loop, spread_poles

import ddpp_opt
from ddpp_opt import Status, Target, Trajectory, place
from ddpp_opt.errors import (
    DDPPError,
    DimensionError,
    IllPosedError,
    InvalidParameterError,
    NonFiniteError,
    RankDeficientError,
)

CASES = [(n, m) for n in range(2, 9) for m in range(1, 4) if m <= n]


def rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def closed_loop_poles_ok(A, B, F, poles, tol=1e-8):
    return ddpp_opt.metrics.pole_error(A, B, F, poles, pairing="optimal") <= tol


@pytest.mark.parametrize("n,m", CASES)
@pytest.mark.parametrize("seed", [0, 1])
def test_noiseless_recovery_ls_tls_two_step(n, m, seed):
    A, B, _, traj = random_closed_loop(n, m, seed)
    poles = spread_poles(np.random.default_rng(100 + seed), n)
    results = {meth: place(traj, poles, method=meth) for meth in ("ls", "tls", "two-step")}
    for meth, p in results.items():
        assert p.status is Status.OPTIMAL, (meth, p.message)
        assert rel(p.A, A) <= 1e-8 and rel(p.B, B) <= 1e-8, meth
        # eig of the TRUE closed loop A + B F, not of the identified model. scipy's
        # place_poles (two-step) itself only reaches ~2e-7 on some n = 8, m = 2 plants.
        assert closed_loop_poles_ok(A, B, p.F, poles, 1e-6 if meth == "two-step" else 1e-8), meth
    # ls/tls agree with the conventional baseline on the model (F too when m = 1: unique gain)
    for meth in ("ls", "tls"):
        assert rel(results[meth].A, results["two-step"].A) <= 1e-8
        if m == 1:
            assert rel(results[meth].F, results["two-step"].F) <= 1e-8


def test_unstable_plant_and_python_control_gain():
    """Single input: the data-driven gain equals python-control's place (F = -K)."""
    control = pytest.importorskip("control")
    A, B, _, traj = random_closed_loop(4, 1, seed=3, rho=1.25)
    assert max(abs(np.linalg.eigvals(A))) > 1.2
    poles = [0.8, 0.9, 0.9 + 0.05j, 0.9 - 0.05j]  # (2.11)
    p = place(traj, poles)
    K = np.asarray(control.acker(A, B, poles))
    assert rel(p.F, -K) <= 1e-8


@pytest.mark.parametrize("n,m", [(2, 1), (4, 1), (3, 2), (4, 2), (5, 3)])
def test_square_case_4_2(n, m):
    """N = n + m makes X square (section 4.1); then eta = X^-1 U and (4.2) gives F (m = 1)."""
    A, B, _, traj = random_closed_loop(n, m, seed=5)
    poles = spread_poles(np.random.default_rng(7), n)
    p = place(traj, poles, start=3, length=n + m, verify=False)
    assert p.status is Status.OPTIMAL
    assert rel(p.A, A) <= 1e-8 and rel(p.B, B) <= 1e-8
    assert closed_loop_poles_ok(A, B, p.F, poles)
    if m == 1:
        problem = ddpp_opt.IdentityProblem.from_window(*traj.window(3, n + m),
                                                       Target.from_poles(poles))
        X, U = problem.XU
        assert X.shape == (n * (n + m), n * (n + m))
        F42 = (np.hstack([np.zeros((n, n * n)), np.eye(n)]) @ np.linalg.solve(X, U)).T  # (4.2)
        assert rel(p.F, F42[None, :]) <= 1e-10


@pytest.mark.parametrize("method", ["ls", "tls", "two-step"])
def test_prefilter_keeps_noiseless_data_exact(method):
    """Phi is a right multiplication, so (3.20)-(3.23) hold exactly for noiseless data."""
    A, B, _, traj = random_closed_loop(4, 1, seed=11, K=80)
    poles = [0.1, 0.2, 0.3, 0.4]
    p = place(traj, poles, method=method, prefilter=6)
    assert p.prefilter == 6
    assert rel(p.A, A) <= 1e-8 and closed_loop_poles_ok(A, B, p.F, poles)


def test_mimo_family_reported_and_well_conditioned():
    """n = 3, m = 2: indices (2, 1), a 1-dimensional family; the chosen T is the best."""
    A, B, _, traj = random_closed_loop(3, 2, seed=2)
    p = place(traj, [0.2, 0.5, 0.7], normalize=False)  # eta, target in the data's units
    assert p.family_dim == 1 and p.ok
    problem = ddpp_opt.IdentityProblem.from_window(*traj.window(), p.target)
    null = np.linalg.svd(problem.R[: problem.p, : problem.p])[2][-1]
    for t in (-1.0, 0.5, 2.0):  # other members: same model, worse conditioning
        T, F, Ai, Bi, _ = ddpp_opt.identity.recover(p.eta + t * null, p.target)
        assert rel(Ai, A) <= 1e-8 and rel(Bi, B) <= 1e-8
        assert closed_loop_poles_ok(A, B, F, [0.2, 0.5, 0.7])
        assert np.linalg.cond(T) >= p.cond_T * (1 - 1e-6)


def test_singular_t_is_a_status_and_raises_when_asked():
    _, _, _, traj = random_closed_loop(3, 1, seed=1)
    p = place(traj, [0.1, 0.2, 0.3], t_cond_max=1.0)
    assert p.status is Status.SINGULAR_T and not p.ok
    assert np.isnan(p.A).all() and np.isnan(p.poles).all()
    with pytest.raises(IllPosedError, match="singular_t"):
        p.raise_for_status()
    with pytest.raises(IllPosedError, match="cond"):
        place(traj, [0.1, 0.2, 0.3], t_cond_max=1.0, raise_on_failure=True)


def test_placement_to_statespace_and_summary():
    control = pytest.importorskip("control")
    A, _B, _, traj = random_closed_loop(2, 1, seed=4)
    p = place(traj, [0.3, 0.4])
    sys = p.to_statespace(0.1)
    assert isinstance(sys, control.StateSpace) and sys.dt == 0.1
    assert np.allclose(sys.A, A)
    s = p.summary()
    assert s["status"] == "optimal" and s["rank"] == 3 and s["rank_needed"] == 3
    assert s["timings"]["total"] >= s["timings"]["solve"] >= 0


# ---------------------------------------------------------------------- bad input

@pytest.fixture
def traj():
    return random_closed_loop(3, 1, seed=0)[3]


@pytest.mark.parametrize("kwargs,exc,match", [
    ({"method": "lsq"}, InvalidParameterError, "method: unknown formulation 'lsq'; valid: .*ls"),
    ({"name": "x"}, InvalidParameterError, r"options: unknown option\(s\) \['name'\]"),
    ({"backend": "gurobi"}, InvalidParameterError, "backend: 'ls' does not support"),
    ({"lam": 1.0}, InvalidParameterError, r"options: unknown option\(s\) \['lam'\]"),
    ({"prefilter": 0}, InvalidParameterError, "prefilter: expected an integer in"),
    ({"prefilter": 60}, InvalidParameterError, "prefilter: expected an integer in"),
    ({"start": -1}, InvalidParameterError, "start"),
    ({"length": 1000}, InvalidParameterError, "length"),
    ({"length": 3}, RankDeficientError, "at least n \\+ m = 4 samples"),
    ({"t_cond_max": float("nan")}, NonFiniteError, "t_cond_max"),
])
def test_bad_arguments(traj, kwargs, exc, match):
    with pytest.raises(exc, match=match):
        place(traj, [0.1, 0.2, 0.3], **kwargs)


@pytest.mark.parametrize("poles,exc,match", [
    ([0.1, 0.2], DimensionError, "poles: expected 3 poles"),
    ([0.1, 0.2 + 0.1j, 0.2 + 0.1j], InvalidParameterError, "self-conjugate"),
    ([0.1, np.nan, 0.2], NonFiniteError, "poles"),
    ("abc", InvalidParameterError, "poles"),
])
def test_bad_poles(traj, poles, exc, match):
    with pytest.raises(exc, match=match):
        place(traj, poles)


def test_bad_traj_and_target(traj):
    with pytest.raises(InvalidParameterError, match="traj: expected a ddpp_opt.Trajectory"):
        place((traj.x, traj.u), [0.1, 0.2, 0.3])
    with pytest.raises(DimensionError, match="target: expected a reference model with n = 3"):
        place(traj, Target.from_poles([0.1, 0.2]))


def test_rank_deficient_window_names_ranks():
    """No excitation: u = F x, so rank [X0 P2; U0] = n < n + m (4.1)."""
    A, B, F0, _ = random_closed_loop(3, 1, seed=0)
    x = np.zeros((3, 31))
    x[:, 0] = [1.0, -0.5, 0.3]
    u = np.zeros((1, 30))
    for k in range(30):
        u[:, k] = F0 @ x[:, k]
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    with pytest.raises(RankDeficientError, match=r"rank \[X0 P2; U0\] = 3.*needs n \+ m = 4"):
        place(Trajectory(x, u), [0.1, 0.2, 0.3])


def test_rank_reported_equals_the_svd_rank():
    """The Placement's rank (4.1) (from the R factor of the scaled window, identity.data_rank)
    equals the SVD rank of [X0 P2; U0] for every setting."""
    from ddpp_opt.identity import data_rank

    _A, _B, _F0, traj = random_closed_loop(3, 1, seed=1, K=60)
    for kw in ({}, {"normalize": False}, {"offset": True}, {"prefilter": 2}, {"verify": False}):
        p = place(traj, [0.1, 0.2, 0.3], **kw)
        assert p.rank == 4 == data_rank(traj.x[:, :-1], traj.u)


def test_nan_in_window_is_rejected_outside_is_fine():
    A, _B, _, traj = random_closed_loop(2, 1, seed=0, K=40)
    x = traj.x.copy()
    x[0, 35] = np.nan
    t = Trajectory(x, traj.u)
    with pytest.raises(NonFiniteError, match="k = 35"):
        place(t, [0.1, 0.2])
    assert rel(place(t, [0.1, 0.2], length=30).A, A) <= 1e-8


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(1, 5), m=st.integers(1, 3), K=st.integers(1, 30),
    scale=st.sampled_from([0.0, 1e-300, 1e-8, 1.0, 1e8, 1e150]),
    seed=st.integers(0, 2**16), method=st.sampled_from(["ls", "tls", "two-step"]),
    prefilter=st.sampled_from([None, 1, 2, 5]), npoles=st.integers(0, 6),
)
@pytest.mark.filterwarnings("ignore::ddpp_opt.errors.DDPPWarning")
def test_place_raises_only_ddpp_errors(n, m, K, scale, seed, method, prefilter, npoles):
    rng = np.random.default_rng(seed)
    x = scale * rng.standard_normal((n, K + 1))
    u = scale * rng.standard_normal((m, K))
    poles = rng.uniform(-1.2, 1.2, npoles)
    try:
        traj = Trajectory(x, u)
        p = place(traj, poles, method=method, prefilter=prefilter)
    except DDPPError:
        return
    assert isinstance(p.status, Status)
    if p.ok:
        assert np.isfinite(p.F).all() and np.isfinite(p.A).all()


@pytest.mark.parametrize("method", ["ls", "tls"])
@pytest.mark.parametrize("n,m", [(4, 1), (3, 2), (4, 2), (5, 3)])
def test_structured_backends_agree_with_numpy(method, n, m):
    """Issue 7: the numpy solver's factorizations "compressed" (compressed QR) and "normal"
    (Gram identities) give the default solution on noisy data. With a family (d > 0) the member
    is the minimiser of the flat function cond(T), found to ~1e-7 in eta; the model and cond(T)
    agree closely."""
    _, _, _, traj = random_closed_loop(n, m, seed=3, K=300, noise=1e-3)
    poles = spread_poles(np.random.default_rng(9), n)
    ref = place(traj, poles, method=method)
    for backend in ("compressed", "normal"):
        p = place(traj, poles, method=method, solver_options={"factorization": backend})
        assert p.backend == "numpy" and p.ok
        assert p.info["solver_options"] == {"factorization": backend}
        assert rel(p.A, ref.A) <= 1e-9 and rel(p.B, ref.B) <= 1e-9, backend
        if p.family_dim == 0:
            assert rel(p.eta, ref.eta) <= 1e-9, backend
        else:
            assert rel(p.eta, ref.eta) <= 1e-5, backend
            assert p.cond_T == pytest.approx(ref.cond_T, rel=1e-9), backend


@pytest.mark.parametrize("n,m", [(4, 1), (3, 2)])
def test_structured_tls_by_inverse_iteration_agrees(n, m, monkeypatch):
    """Above SVD_MAX the structured TLS takes the smallest singular vectors by inverse
    iteration; forced here on small problems, it gives the SVD's solution."""
    from ddpp_opt.backends import numpy_

    _, _, _, traj = random_closed_loop(n, m, seed=3, K=300, noise=1e-3)
    poles = spread_poles(np.random.default_rng(9), n)
    ref = place(traj, poles, method="tls")
    found = []
    iterate = numpy_.smallest_right_singular
    monkeypatch.setattr(numpy_, "smallest_right_singular",
                        lambda *a, **k: found.append(iterate(*a, **k)) or found[-1])
    monkeypatch.setattr(numpy_, "SVD_MAX", 0)
    p = place(traj, poles, method="tls", solver_options={"factorization": "compressed"})
    assert len(found) == 1 and found[0] is not None  # converged: no SVD fallback
    assert rel(p.A, ref.A) <= 1e-9 and rel(p.B, ref.B) <= 1e-9
    assert rel(p.eta, ref.eta) <= (1e-9 if p.family_dim == 0 else 1e-5)


@pytest.mark.parametrize("method", ["ls", "tls"])
@pytest.mark.parametrize("old,factorization", [("structured", "compressed"),
                                                ("normal", "normal")])
def test_old_factorization_backends_warn_and_give_the_same_result(method, old, factorization):
    """The old backend names of the factorizations still work, with a DeprecationWarning, and
    give bit-identical results to the numpy solver's factorization option."""
    _, _, _, traj = random_closed_loop(3, 2, seed=3, K=300, noise=1e-3)
    poles = spread_poles(np.random.default_rng(9), 3)
    new = place(traj, poles, method=method, solver_options={"factorization": factorization})
    with pytest.warns(DeprecationWarning, match=f"backend='{old}' is deprecated"):
        p = place(traj, poles, method=method, backend=old)
    assert p.backend == "numpy" and np.array_equal(p.eta, new.eta)
    assert np.array_equal(p.F, new.F)


def test_bad_solver_options_name_the_argument():
    _, _, _, traj = random_closed_loop(2, 1, seed=0)
    with pytest.raises(InvalidParameterError, match="factorization: unknown value 'qr'"):
        place(traj, [0.1, 0.2], solver_options={"factorization": "qr"})
    with pytest.raises(InvalidParameterError, match=r"solver_options: unknown option\(s\) "
                                                    r"\['tol'\]"):
        place(traj, [0.1, 0.2], solver_options={"tol": 1})
    with pytest.raises(InvalidParameterError, match="solver_options: unknown option"):
        place(traj, [0.1, 0.2], method="ls", backend="cvxpy",
              solver_options={"factorization": "normal"})
    with pytest.raises(InvalidParameterError, match="solver_options: not with method='auto'"):
        place(traj, [0.1, 0.2], method="auto", solver_options={})


def test_option_of_the_wrong_type_is_a_clean_error():
    """Issue 12's gap: ``--option solver=[1]`` reached CVXPY's solver table as a list
    (TypeError, exit 1); resolve() reports it as a DDPPError naming the options."""
    _, _, _, traj = random_closed_loop(2, 1, seed=0)
    with pytest.raises(ddpp_opt.errors.InvalidParameterError, match="options: invalid value"):
        place(traj, [0.1, 0.2], method="ls", solver=[1])

"""stable_t: LS with an LMI keeping T nonsingular; the restriction keeps the true T feasible."""

from __future__ import annotations

import numpy as np
import pytest
from problems import (
    A1,
    A2,
    B1,
    B2,
    F1,
    F2,
    LAMBDA1,
    LAMBDA2,
    A1u,
    A2u,
    B1u,
    B2u,
    random_closed_loop,
    spread_poles,
)
from problems import place_paper as place  # the dissertation's setting: tests/problems.py

from ddpp_opt import IdentityProblem, Status, Target, Trajectory
from ddpp_opt.backends import cvxpy_
from ddpp_opt.backends.numpy_ import model_identity
from ddpp_opt.errors import DimensionError, IllPosedError, InvalidParameterError
from ddpp_opt.regression import StableT
from ddpp_opt.regression.stable_t import balanced_factors, t_margin

pytest.importorskip("cvxpy")

SUBSYSTEMS = {1: (A1, B1, A1u, B1u, F1, LAMBDA1, 0.5, [1e-3, 0, 0, 1e-4]),
              2: (A2, B2, A2u, B2u, F2, LAMBDA2, 0.1, [1e-4, 0])}


def rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def table_3_1(sub: int, seed: int, noisy: bool = True) -> Trajectory:
    """Section 3.3.2: (3.31) under (3.35), x(0) = 0, v uniform, 460 samples, measurement noise
    of standard deviation 1e-3 (theta_w), 1e-4 (dtheta_b / phi) as in examples/table_3_1_linear.py.
    The window is start=50, length=400."""
    A, B, _, _, F, _, v_max, std = SUBSYSTEMS[sub]
    rng = np.random.default_rng(seed)
    K, n = 460, A.shape[0]
    x, u = np.zeros((n, K + 1)), np.zeros((1, K))
    v = rng.uniform(-v_max, v_max, (1, K))
    for k in range(K):
        u[:, k] = F @ x[:, k] + v[:, k]
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    noise = np.array(std)[:, None] * rng.standard_normal(x.shape) if noisy else 0.0
    return Trajectory(x + noise, u, v)


def true_t(A, B, poles):
    n = A.shape[0]
    return model_identity(A, B, Target.from_poles(poles, B.shape[1]))[: n * n].reshape(n, n)


# ------------------------------------------------------------------ the restriction keeps T

@pytest.mark.parametrize("sub", [1, 2])
def test_plain_t_plus_t_transpose_would_exclude_the_true_t(sub):
    """Why T0 is needed: sym(T) of the Table 3.1 plants is indefinite."""
    A, B, *_, poles, _, _ = SUBSYSTEMS[sub]
    ev = np.linalg.eigvalsh(true_t(A, B, poles) + true_t(A, B, poles).T)
    assert ev.min() < 0 < ev.max()


@pytest.mark.parametrize("sub,with_gain,margin", [(1, False, 0.966), (1, True, 0.968),
                                                  (2, False, 0.998), (2, True, 0.997)])
def test_true_t_feasible_with_the_initial_model_3_32(sub, with_gain, margin):
    """Table 3.1 setup: T0 from (3.32) (with (3.35)); the true T of (3.31) has margin ~0.97."""
    A, B, Au, Bu, F, poles, _, _ = SUBSYSTEMS[sub]
    form = StableT(prior=(Au, Bu, F) if with_gain else (Au, Bu))
    problem = IdentityProblem.from_window(*table_3_1(sub, 0).window(50, 400),
                                          Target.from_poles(poles))
    T0 = form.reference(problem)
    assert t_margin(true_t(A, B, poles), T0) == pytest.approx(margin, abs=1e-3)
    assert margin > form.eps
    # the un-balanced T0^-1 T would leave much less room on subsystem 1
    M = np.linalg.solve(T0, true_t(A, B, poles))
    assert np.linalg.eigvalsh(M + M.T).min() / 2 < (0.39 if sub == 1 else 1.0)


def test_true_t_feasible_with_the_default_prior_on_random_closed_loops():
    """Default T0 (two-step model of the window), noise 1e-3: every random closed loop of
    tests/problems.py with n <= 6, m <= 3 keeps its true T feasible (margin > 0.8 >> eps)."""
    margins = []
    for n in range(2, 7):
        for m in range(1, min(n, 3) + 1):
            for seed in range(6):
                _, _, _, traj = random_closed_loop(n, m, seed, noise=1e-3)
                target = Target.from_poles(spread_poles(np.random.default_rng(100 + seed), n), m)
                problem = IdentityProblem.from_window(*traj.window(), target)
                # the true T: exact (best-conditioned member for d > 0) from noiseless data
                T = place(Trajectory(traj.x_true, traj.u), target).T
                margins.append(t_margin(T, StableT().reference(problem)))
    assert min(margins) > 0.8


# ------------------------------------------------------------------ inactive / active

@pytest.mark.parametrize("n,m,noise", [(2, 1, 0.0), (4, 1, 1e-3), (6, 1, 1e-3), (4, 2, 1e-3),
                                       (3, 2, 1e-3), (5, 3, 0.0)])
def test_inactive_constraint_equals_ls(n, m, noise):
    """To 1e-6 relative (Clarabel's default tolerances 1e-8), for d = 0 and d > 0."""
    _, _, _, traj = random_closed_loop(n, m, seed=3, noise=noise)
    poles = spread_poles(np.random.default_rng(103), n)
    ls = place(traj, poles)
    st = place(traj, poles, method="stable_t")
    assert st.status is Status.OPTIMAL and st.backend == "cvxpy"
    assert st.info["t_margin"] > 2 * StableT().eps  # inactive
    assert rel(st.eta, ls.eta) <= 1e-6 and rel(st.A, ls.A) <= 1e-6


def test_active_constraint_on_table_3_1_changes_the_solution_and_holds():
    """Noisy Table 3.1, subsystem 1: LS's T has margin ~0.49 w.r.t. (3.32); eps = 0.6 binds."""
    traj = table_3_1(1, seed=0)
    kw = dict(start=50, length=400)
    ls = place(traj, LAMBDA1, **kw)
    form = StableT(eps=0.6, prior=(A1u, B1u, F1))
    T0 = form.solve(IdentityProblem.from_window(*traj.window(50, 400),
                                                      Target.from_poles(LAMBDA1))).info["t0"]
    assert t_margin(ls.T, T0) < 0.6
    st = place(traj, LAMBDA1, method=form, **kw)
    assert st.status is Status.OPTIMAL
    assert st.info["t_margin"] >= 0.6 - 1e-7  # the LMI holds at the solution
    assert st.info["t_margin"] <= 0.6 + 1e-4  # and is active
    assert rel(st.eta, ls.eta) > 1e-3
    assert st.residual > ls.residual  # LS is the unconstrained minimiser


def test_active_constraint_with_a_wrong_orientation():
    """T0 = -T_true: LS (= T_true, noiseless) is excluded, the solution sits on the boundary."""
    A, B, _, traj = random_closed_loop(3, 1, seed=4)
    poles = [0.1, 0.2, 0.3]
    ls = place(traj, poles)
    prior = -ls.eta
    st = place(traj, poles, method="stable_t", prior=prior, eps=0.05)
    assert st.status is Status.OPTIMAL
    assert t_margin(ls.T, -ls.T) == pytest.approx(-1.0)
    assert st.info["t_margin"] == pytest.approx(0.05, abs=1e-6)
    assert np.linalg.cond(st.T) <= np.linalg.cond(ls.T) / 0.05 * 1.01


def test_t_max_bounds_the_largest_singular_value():
    traj = table_3_1(1, seed=1)
    prior = (A1u, B1u, F1)
    ls = place(traj, LAMBDA1, start=50, length=400)
    problem = IdentityProblem.from_window(*traj.window(50, 400), Target.from_poles(LAMBDA1))
    Li, Ri = balanced_factors(StableT(prior=prior).reference(problem))
    top = np.linalg.norm(Li @ ls.T @ Ri, 2)
    st = place(traj, LAMBDA1, method="stable_t", prior=prior, t_max=0.9 * top, start=50,
               length=400)
    assert st.status is Status.OPTIMAL
    assert np.linalg.norm(Li @ st.T @ Ri, 2) <= 0.9 * top * (1 + 1e-7)


def test_scs_agrees_with_clarabel():
    if "SCS" not in cvxpy_.installed_solvers():
        pytest.skip("SCS not installed")
    traj = table_3_1(1, seed=2)
    kw = dict(start=50, length=400, method="stable_t", prior=(A1u, B1u), eps=0.6)
    a, b = place(traj, LAMBDA1, **kw), place(traj, LAMBDA1, solver="SCS", **kw)
    assert b.info["solver"] == "SCS" and rel(b.eta, a.eta) <= 1e-4


# ------------------------------------------------------------------ failures

def test_infeasible_combination_is_a_status():
    """sym(M) >= 0.5 I and sigma_max(M) <= 0.4 cannot both hold."""
    traj = random_closed_loop(3, 1, seed=0)[3]
    p = place(traj, [0.1, 0.2, 0.3], method="stable_t", eps=0.5, t_max=0.4)
    assert p.status is Status.INFEASIBLE and not p.ok and np.isnan(p.F).all()
    assert "the constraints cannot be met (CLARABEL: infeasible" in p.message
    with pytest.raises(IllPosedError, match="status 'infeasible'"):
        place(traj, [0.1, 0.2, 0.3], method="stable_t", eps=0.5, t_max=0.4,
              raise_on_failure=True)


def test_singular_reference_is_degenerate():
    traj = random_closed_loop(3, 1, seed=0)[3]
    p = place(traj, [0.1, 0.2, 0.3], method="stable_t", prior=np.zeros(12))
    assert p.status is Status.DEGENERATE and "prior: the reference T0 is singular" in p.message


@pytest.mark.parametrize("kwargs,exc,match", [
    ({"eps": 0.0}, InvalidParameterError, "eps: expected a number > 0.0, got 0.0"),
    ({"eps": 1.5}, InvalidParameterError, "eps: expected a number <= 1.0, got 1.5"),
    ({"t_max": -1.0}, InvalidParameterError, "t_max: expected a number > 0.0"),
    ({"prior": [[1.0, 2.0], [3.0, 4.0]]}, InvalidParameterError,
     "prior: expected None, a vector eta_prior"),
    ({"prior": np.ones(5)}, DimensionError,
     "prior: expected eta_prior with p = 12 entries for n = 3, m = 1, got 5"),
    ({"prior": (np.eye(2), np.ones((2, 1)))}, DimensionError,
     "prior: the model has n = 2, m = 1, the data n = 3, m = 1"),
    ({"backend": "numpy"}, InvalidParameterError,
     "backend: 'stable_t' does not support backend 'numpy'; valid: cvxpy"),
    ({"solver": "OSQP"}, InvalidParameterError, "solver: OSQP cannot solve this problem"),
])
def test_bad_options(kwargs, exc, match):
    traj = random_closed_loop(3, 1, seed=0)[3]
    with pytest.raises(exc, match=match):
        place(traj, [0.1, 0.2, 0.3], method="stable_t", **kwargs)

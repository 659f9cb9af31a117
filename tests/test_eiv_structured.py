"""eiv, structured backend (variable projection): the IPOPT optimum, exact gradient, offset."""

from __future__ import annotations

import numpy as np
import pytest
from problems import LAMBDA1, random_closed_loop, spread_poles
from test_casadi import NOISE, rel, table_3_1

from ddpp_opt import Status, Target, Trajectory, metrics, place
from ddpp_opt.errors import DimensionError, InvalidParameterError
from ddpp_opt.identity import IdentityProblem
from ddpp_opt.regression import EIV
from ddpp_opt.regression.eiv import eiv_fit
from ddpp_opt.regression.eiv_structured import eiv_vp_fit, projected_cost

WINDOW = dict(start=50, length=400)


def affine_closed_loop(n, m, seed, K=400, noise=1e-3, exact=()):
    """A random closed loop of ``x(k+1) = A x(k) + B u(k) + c`` and its measured states."""
    A, B, F0, lin = random_closed_loop(n, m, seed, K=K)
    rng = np.random.default_rng(seed + 100)
    c = rng.uniform(-0.5, 0.5, n)
    x, u = np.zeros((n, K + 1)), np.zeros((m, K))
    x[:, 0] = lin.x[:, 0]
    for k in range(K):
        u[:, k] = F0 @ x[:, k] + lin.v[:, k]
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k] + c
    std = np.full(n, noise)
    std[list(exact)] = 0.0
    return A, B, c, x + std[:, None] * rng.standard_normal(x.shape), u, x, std


def with_offset(X0, U0, target):
    """An IdentityProblem that asks for the affine model (``problem.offset``)."""
    problem = IdentityProblem.from_window(X0, U0, target)
    object.__setattr__(problem, "offset", True)
    return problem


def both_backends(traj, poles, **kw):
    return [place(traj, poles, method="eiv", backend=b, **kw) for b in ("structured", "casadi")]


@pytest.mark.parametrize("n,m,exact", [(4, 1, ()), (4, 2, ()), (4, 2, (1,)), (4, 1, (1, 2)),
                                       (3, 2, (1,))])
def test_structured_reaches_the_ipopt_optimum(n, m, exact):
    """Acceptance of issue 13: F to 1e-6 relative (closed loop, 1e-3 noise, N = 400).

    Measured: 1e-11 to 4e-10 in F and A, except n = 3, m = 2, whose target has a family of
    solutions (family_dim 1): the best-conditioned member amplifies the 6e-11 in A to 8e-7 in
    F, so there only the model is compared.
    """
    A, B, _, traj = random_closed_loop(n, m, 3, K=400, noise=1e-3)
    std = np.full(n, 1e-3)
    std[list(exact)] = 0.0
    x = traj.x.copy()
    x[list(exact)] = traj.x_true[list(exact)]
    traj = Trajectory(x, traj.u, traj.v, x_true=traj.x_true)
    poles = spread_poles(np.random.default_rng(3), n)
    s, c = both_backends(traj, poles, noise_std=std)
    assert s.status is Status.OPTIMAL and c.status is Status.OPTIMAL
    assert s.backend == "structured" and c.backend == "casadi"
    assert (s.family_dim == 0) == ((n, m) != (3, 2))
    if s.family_dim == 0:
        assert rel(s.F, c.F) <= 1e-6
    assert rel(s.A, c.A) <= 1e-8 and rel(s.B, c.B) <= 1e-8
    assert rel(s.info["E"], c.info["E"]) <= 1e-5
    assert np.all(s.info["E"][list(exact)] == 0)


def test_structured_reaches_the_ipopt_optimum_on_table_3_1():
    traj = table_3_1(2)
    s, c = both_backends(traj, LAMBDA1, noise_std=NOISE, **WINDOW)
    assert rel(s.F, c.F) <= 1e-6 and rel(s.A, c.A) <= 1e-7


@pytest.mark.parametrize("n,m,exact", [(3, 1, ()), (4, 2, (2,))])
def test_offset_structured_and_ipopt_agree_and_find_c(n, m, exact):
    A, B, c, X0, U0, _, std = affine_closed_loop(n, m, 5, exact=exact)
    target = Target.from_poles(spread_poles(np.random.default_rng(5), n), m)
    problem = with_offset(X0, U0, target)
    form = EIV(noise_std=std)
    s, i = form.solve(problem, "structured"), form.solve(problem, "casadi")
    assert s.status is Status.OPTIMAL and i.status is Status.OPTIMAL
    assert rel(s.eta, i.eta) <= 1e-6
    assert rel(s.info["c"], i.info["c"]) <= 1e-6
    assert rel(s.info["c"], c) < 0.05
    fit = eiv_vp_fit(X0, U0, std, A * 0.9, B, offset=True)
    assert rel(fit["A"], A) < 0.05 and rel(fit["c"], c) < 0.05


def test_without_offset_c_is_zero_and_absent_from_info():
    _, _, _, traj = random_closed_loop(3, 1, 1, K=200, noise=1e-3)
    p = place(traj, spread_poles(np.random.default_rng(1), 3), method="eiv")
    assert "c" not in p.info
    fit = eiv_vp_fit(traj.x, traj.u, np.ones(3), p.A, p.B)
    assert np.all(fit["c"] == 0)


def test_noiseless_offset_data_are_recovered_exactly():
    A, B, c, _, U0, X, std = affine_closed_loop(4, 2, 8, K=150, exact=(0,))
    for fit in (eiv_vp_fit(X, U0, std, 0.8 * A, 1.2 * B, offset=True),
                eiv_fit(X, U0, std, 0.8 * A, 1.2 * B, offset=True)):
        assert rel(fit["A"], A) <= 1e-8 and rel(fit["B"], B) <= 1e-8
        assert rel(fit["c"], c) <= 1e-8


def stepped_closed_loop(n, m, seed, steps, K=150):
    """:func:`affine_closed_loop` (noiseless) with steps of the constant ``s_i [k >= kb_i]``
    at the samples ``steps``; returns ``(A, B, c, S, X, U)`` (S: n x len(steps))."""
    A, B, F0, lin = random_closed_loop(n, m, seed, K=K)
    rng = np.random.default_rng(seed + 200)
    c, S = rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, (n, len(steps)))
    x, u = np.zeros((n, K + 1)), np.zeros((m, K))
    for k in range(K):
        u[:, k] = F0 @ x[:, k] + lin.v[:, k]
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k] + c + S @ (k >= np.array(steps))
    return A, B, c, S, x, u


def test_noiseless_stepped_data_are_recovered_exactly_by_both_backends():
    """Steps of the constant are known regressors of the EIV model (session 16): on noiseless
    data with two steps both backends recover A, B, c and the steps' coefficients from a
    perturbed start (the property: exact data, exact model; ``tol`` 1e-10, as the default
    1e-8 stops the structured iteration at a step of that size: 1.5e-8 in A)."""
    A, B, c, S, X, U = stepped_closed_loop(4, 2, 9, (50, 101))
    std = np.array([1e-3, 0.0, 1e-3, 1e-3])
    for fit in (eiv_vp_fit(X, U, std, 0.8 * A, 1.2 * B, steps=(50, 101), tol=1e-10),
                eiv_fit(X, U, std, 0.8 * A, 1.2 * B, offset=True, steps=[50, 101])):
        assert rel(fit["A"], A) <= 1e-8 and rel(fit["B"], B) <= 1e-8
        assert rel(fit["c"], c) <= 1e-8 and rel(fit["s"], S) <= 1e-8


@pytest.mark.parametrize("steps", [(0,), (150,), (40, 40), (-3,), (5.7,), (True,)])
def test_steps_outside_the_window_or_not_integers_are_refused(steps):
    A, B, _, _, X, U = stepped_closed_loop(3, 1, 2, (60,))
    for fit in (eiv_vp_fit, eiv_fit):
        with pytest.raises(InvalidParameterError, match="steps: expected distinct integer"):
            fit(X, U, np.ones(3), A, B, offset=True, steps=steps)


def test_eiv_with_a_prefilter_and_the_constant():
    """The review's defect (session 16): eiv with ``prefilter`` and an offset raised NameError
    (the step rows of the LS start were defined only without a prefilter). Noiseless affine
    data: the constant and the trend are fitted, the true closed loop has the target poles."""
    A, B, c, _, U0, X, std = affine_closed_loop(4, 2, 8, K=150)
    poles = spread_poles(np.random.default_rng(8), 4)
    for offset in (True, "trend", "auto"):
        p = place(Trajectory(X, U0), poles, method="eiv", prefilter=3, offset=offset,
                  noise_std=np.full(4, 1e-3))
        assert p.ok and metrics.char_poly_error(A + B @ p.F, poles) < 1e-9
        assert rel(p.c, c) < 1e-8


@pytest.mark.parametrize("offset,exact", [(False, ()), (True, (1,)), (False, (0, 2))])
def test_gradient_by_finite_differences(offset, exact):
    """The gradient of the projected cost (module docstring of eiv_structured) is exact."""
    A, B, c, X0, U0, _, std = affine_closed_loop(3, 2, 2, K=60, noise=1e-2, exact=exact)
    rng = np.random.default_rng(0)
    A, B, c = A + 0.02 * rng.standard_normal(A.shape), B * 1.05, c * 0.9
    c = c if offset else None
    out = projected_cost(X0, U0, std, A, B, c)
    theta = [A, B] + ([c] if offset else [])
    grads = [out["grad_A"], out["grad_B"]] + ([out["grad_c"]] if offset else [])
    h = 1e-7
    for j, (t, g) in enumerate(zip(theta, grads)):
        for idx in np.ndindex(t.shape):
            args = [x.copy() for x in theta]
            args[j][idx] += h
            fp = projected_cost(X0, U0, std, *args[:2], args[2] if offset else None)["f"]
            args[j][idx] -= 2 * h
            fm = projected_cost(X0, U0, std, *args[:2], args[2] if offset else None)["f"]
            assert (fp - fm) / (2 * h) == pytest.approx(g[idx], rel=1e-5, abs=1e-6 * out["f"])


def test_projected_cost_is_the_ipopt_objective_and_noise():
    """For IPOPT's model the inner (banded) problem gives IPOPT's ||Z||^2 + ||W||^2 and E."""
    traj = table_3_1(0)
    X0, U0 = traj.window(50, 400)
    problem = IdentityProblem.from_window(X0, U0, Target.from_poles(LAMBDA1))
    fit = eiv_fit(X0, U0, np.array(NOISE), *EIV(noise_std=NOISE).initial_model(problem),
                  tol=1e-10)
    out = projected_cost(X0, U0, np.array(NOISE), fit["A"], fit["B"])
    assert out["f"] == pytest.approx(fit["result"].f, rel=1e-9)
    assert rel(out["E"], fit["E"]) <= 1e-6
    # IPOPT stops on its own scaled dual infeasibility (tol = 1e-10): the unscaled gradient at
    # its point was below 1e-6 f on the machines of sessions 1-9 and 1.35e-6 f on an AMD EPYC
    # (OpenBLAS Haswell kernels); the objective itself agrees to 1e-9 above
    assert np.abs(out["grad_A"]).max() <= 1e-5 * out["f"]


@pytest.mark.parametrize("std", [[1e-3, 0, 1e-3, 1e-3], [1e-3] * 4])
def test_reused_gauss_newton_matrix_reaches_the_same_optimum(std):
    """Keeping the Gauss-Newton matrix (chord steps) changes the path, not the optimum."""
    std = np.array(std)
    _, _, _, traj = random_closed_loop(4, 2, 6, K=3000, noise=1e-3)
    X0 = np.where((std > 0)[:, None], traj.x, traj.x_true)
    AB = np.linalg.lstsq(np.vstack([X0[:, :-1], traj.u]).T, X0[:, 1:].T, rcond=None)[0].T
    fresh = eiv_vp_fit(X0, traj.u, std, AB[:, :4], AB[:, 4:], reuse=0.0)
    kept = eiv_vp_fit(X0, traj.u, std, AB[:, :4], AB[:, 4:], reuse=1.0)
    assert fresh["status"] is Status.OPTIMAL and kept["status"] is Status.OPTIMAL
    assert rel(kept["A"], fresh["A"]) <= 1e-8 and rel(kept["B"], fresh["B"]) <= 1e-8
    assert kept["f"] == pytest.approx(fresh["f"], rel=1e-12)


def test_gauss_newton_matrix_by_blocks_is_the_one_of_the_whole_window():
    """The blocked forward substitution (CHUNK samples at a time) changes nothing."""
    from ddpp_opt.regression.eiv_structured import _Data

    A, B, c, X0, U0, _, std = affine_closed_loop(4, 2, 3, K=301, exact=(1,))
    data = _Data(X0, U0, std, 0.03, True)
    pt = data.point(np.hstack([A, B, c[:, None]]))
    phi = data.project(pt)[2]
    whole = data.gauss_newton(pt, phi, chunk=10**6)
    for chunk in (2, 3, 50, 299, 300):
        assert np.abs(data.gauss_newton(pt, phi, chunk=chunk) - whole).max() <= (
            1e-12 * np.abs(whole).max())


def test_iteration_limit_is_a_status():
    p = place(table_3_1(0), LAMBDA1, method="eiv", noise_std=NOISE, max_iter=1, **WINDOW)
    assert p.status is Status.MAX_ITER and "max_iter = 1" in p.message
    assert np.isnan(p.F).all()


def test_noiseless_table_3_1_structured_is_exact():
    p = place(table_3_1(0, noise=None), LAMBDA1, method="eiv", noise_std=NOISE, **WINDOW)
    assert p.backend == "structured" and p.status is Status.OPTIMAL
    assert metrics.pole_error(p.A, p.B, p.F, LAMBDA1) <= 1e-8


@pytest.mark.parametrize("kwargs,exc,match", [
    (dict(noise_std=np.array([1.0, 1.0])), DimensionError, "noise_std: expected 3 entries"),
    (dict(noise_std=np.array([-1.0, 1.0, 1.0])), InvalidParameterError, "noise_std: expected"),
    (dict(U0=np.zeros((1, 5))), DimensionError, "X0, U0: expected shapes"),
])
def test_bad_input(kwargs, exc, match):
    _, _, _, traj = random_closed_loop(3, 1, 0, K=40)
    args = dict(X0=traj.x, U0=traj.u, noise_std=np.ones(3), A0=np.eye(3), B0=np.ones((3, 1)))
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        eiv_vp_fit(**args)


def test_a_poor_start_gives_a_status_not_a_wrong_answer():
    """From A = B = 0 variable projection may not converge (module docstring); then it must
    say so: an ok status only with the IPOPT optimum."""
    import warnings

    for seed in range(4):
        X0, U0 = table_3_1(seed).window(50, 400)
        zero = np.zeros((4, 4)), np.zeros((4, 1))
        ref = eiv_fit(X0, U0, np.array(NOISE), *zero)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = eiv_vp_fit(X0, U0, np.array(NOISE), *zero, max_iter=50)
        if fit["status"].ok:
            assert rel(fit["A"], ref["A"]) <= 1e-6
        else:
            assert fit["status"] in (Status.MAX_ITER, Status.SOLVER_ERROR)

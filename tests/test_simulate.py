"""Tests of ddpp_opt.simulate: closed loop, measurement noise, plants, integration accuracy."""

from __future__ import annotations

import pickle
import subprocess
import sys

import numpy as np
import pytest

from ddpp_opt.errors import DimensionError, InvalidParameterError, NonFiniteError
from ddpp_opt.simulate import LinearPlant, NonlinearPlant, simulate


@pytest.fixture(scope="module")
def ch3():
    from ddpp_opt.mechanics import derive

    return derive("robot-3d", "chapter3", 0.1)


@pytest.fixture(scope="module")
def ch2():
    from ddpp_opt.mechanics import derive

    return derive("robot-2d", "chapter2-fit", 0.01)


def random_system(seed, n=3, m=2):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    return A, rng.standard_normal((n, m)), rng.standard_normal((m, n)) * 0.1, rng


# ------------------------------------------------------------------ closed loop, noise
def test_linear_closed_loop_matches_recursion():
    A, B, F, rng = random_system(0)
    v = rng.uniform(-1, 1, (2, 30))
    x0 = rng.standard_normal(3)
    tr = simulate(LinearPlant(A, B, h=0.5), F, v, x0)
    x = x0.copy()
    for k in range(30):
        np.testing.assert_allclose(tr.x[:, k], x, atol=1e-13)
        x = (A + B @ F) @ x + B @ v[:, k]                    # (1.1)-(1.2)
    np.testing.assert_allclose(tr.x[:, -1], x, atol=1e-12)
    np.testing.assert_array_equal(tr.x, tr.x_true)
    np.testing.assert_array_equal(tr.v, v)
    assert tr.h == 0.5 and tr.x.shape == (3, 31) and tr.u.shape == (2, 30)


def test_feedback_uses_the_measured_state():
    A, B, F, rng = random_system(1)
    v = rng.uniform(-1, 1, (2, 40))
    tr = simulate(LinearPlant(A, B), F, v, np.ones(3), noise_std=[0.1, 0.0, 0.2], rng=3)
    np.testing.assert_allclose(tr.u, F @ tr.x[:, :-1] + v, atol=1e-14)     # u = F x0 + v
    np.testing.assert_allclose(tr.x_true[:, 1:], A @ tr.x_true[:, :-1] + B @ tr.u, atol=1e-13)
    np.testing.assert_array_equal(tr.x[1], tr.x_true[1])                    # zero std channel
    assert np.abs(tr.x[0] - tr.x_true[0]).max() > 0
    assert tr.meta["noise_std"] == [0.1, 0.0, 0.2]


def test_noise_is_seeded_and_has_the_requested_std():
    A, B, _, _ = random_system(2)
    plant = LinearPlant(0.5 * A / np.abs(np.linalg.eigvals(A)).max(), B)
    F = np.zeros((2, 3))
    v = np.zeros((2, 20000))
    a = simulate(plant, F, v, np.zeros(3), noise_std=[1e-3, 2e-3, 0.0], rng=7)
    b = simulate(plant, F, v, np.zeros(3), noise_std=[1e-3, 2e-3, 0.0],
                 rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a.x, b.x)
    eps = a.x - a.x_true
    np.testing.assert_allclose(eps[:2].std(axis=1), [1e-3, 2e-3], rtol=0.03)
    c = simulate(plant, F, v, np.zeros(3), noise_std=1e-3, rng=8)
    assert not np.array_equal(a.x, c.x)


def test_simulate_does_not_touch_global_random_state():
    A, B, F, _ = random_system(3)
    np.random.seed(0)
    state = np.random.get_state()[1].copy()
    simulate(LinearPlant(A, B), F, np.zeros((2, 5)), np.zeros(3), noise_std=0.1, rng=None)
    np.testing.assert_array_equal(np.random.get_state()[1], state)


def test_single_input_accepts_1d_gain_and_excitation():
    A, B, _, _ = random_system(4, n=2, m=1)
    tr = simulate(LinearPlant(A, B), [0.1, -0.2], np.linspace(0, 1, 6), [1.0, 0.0],
                  state_names=("a", "b"), input_names=("w",))
    assert tr.u.shape == (1, 6) and tr.state_names == ("a", "b") and tr.input_names == ("w",)


def test_divergence_raises():
    plant = LinearPlant([[1e200]], [[1.0]])
    with pytest.raises(NonFiniteError, match="plant: the state became non-finite at sample 2"):
        simulate(plant, [[0.0]], np.zeros((1, 5)), [1.0])


# ------------------------------------------------------------------ nonlinear plant
def test_rk4_plant_of_a_linear_system_equals_zoh():
    import casadi as ca

    from ddpp_opt.mechanics import c2d

    A, B, _, rng = random_system(5)
    Ac = A - 2 * np.eye(3)
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    f = ca.Function("f", [x, u], [ca.DM(Ac) @ x + ca.DM(B) @ u])
    plant = NonlinearPlant(f, 0.1)
    Ad, Bd = c2d(Ac, B, 0.1)
    for _ in range(5):
        x0, u0 = rng.standard_normal(3), rng.standard_normal(2)
        np.testing.assert_allclose(plant.step(x0, u0), Ad @ x0 + Bd @ u0, rtol=0, atol=1e-10)
    assert plant.substeps == 40 and (plant.n, plant.m, plant.h) == (3, 2, 0.1)


@pytest.mark.parametrize("name", ["ch3", "ch2"])
def test_nonlinear_run_tracks_the_discrete_linear_model(name, request):
    # started 1e-4 rad from upright, under the dissertation's gain: one-step prediction error
    # of (A, B) is O(|x|^2), far below 1e-8
    m = request.getfixturevalue(name)
    x0 = np.zeros(m.A.shape[0])
    x0[1] = 1e-4
    tr = simulate(m.plant, m.F, np.zeros((m.B.shape[1], 100)), x0)
    X, U = tr.x_true, tr.u
    err = np.abs(X[:, 1:] - (m.A @ X[:, :-1] + m.B @ U)).max()
    assert err < 1e-9
    assert np.abs(X[:, -1]).max() < 1e-5  # and the gain stabilizes the nonlinear plant
    assert np.abs(X).max() > 1e-4  # it is not trivially at rest


def test_linearization_error_is_third_order(ch2):
    # the robot's equations are odd, f(-x, -u) = -f(x, u), so the one-step error of the linear
    # model is O(|x|^3): scaling the state by 10 scales the error by ~1000
    d = np.array([0.0, 1.0, 0.3, -0.5])
    errs = []
    for s in (1e-3, 1e-2):
        x0, u0 = s * d, [0.2 * s]
        errs.append(np.abs(ch2.plant.step(x0, u0) - ch2.A @ x0 - ch2.B @ u0).max())
        np.testing.assert_allclose(ch2.plant.step(-x0, [-u0[0]]), -ch2.plant.step(x0, u0),
                                   rtol=0, atol=1e-17)
    assert errs[1] / errs[0] == pytest.approx(1000, rel=0.02)


def test_undamped_3d_robot_conserves_energy_over_10_s():
    from ddpp_opt.mechanics import build, preset

    p = preset("robot-3d", "chapter3").replace(Ke=0.0, dm=0.0, dw=0.0)  # no back-EMF/friction
    rm = build("robot-3d", p)
    plant = NonlinearPlant(rm.f, 0.1)  # default substeps (40 x 2.5 ms)
    lag = [0, 1, 4, 2, 3, 5]  # (3.25) order -> [q; qdot]

    def energy(x):
        return float(rm.eom.energy(x[lag][:3], x[lag][3:]))

    x = np.array([0.0, 0.3, 0.5, -0.2, 0.4, 1.0])
    E0, drift, swing = energy(x), 0.0, 0.0
    for _ in range(100):
        x = plant.step(x, np.zeros(2))
        drift = max(drift, abs(energy(x) - E0))
        swing = max(swing, abs(x[1]))
    assert drift / abs(E0) < 1e-8
    assert swing > 3  # the body falls through large angles: a nonlinear test


def test_nonlinear_plant_pickles(ch2):
    clone = pickle.loads(pickle.dumps(ch2.plant))
    x = np.array([0.01, 0.1, -0.2, 0.3])
    np.testing.assert_array_equal(clone.step(x, [0.5]), ch2.plant.step(x, [0.5]))


def test_simulate_does_not_need_casadi():
    code = ("import sys; sys.modules['casadi'] = None\n"
            "import ddpp_opt, ddpp_opt.simulate as s\n"
            "t = s.simulate(s.LinearPlant([[0.5]], [[1.0]], 0.1), [[0.0]], [[1.0, 1.0]], [0.0])\n"
            "assert t.x.tolist() == [[0.0, 1.0, 1.5]]\n")
    subprocess.run([sys.executable, "-c", code], check=True)
    probe = "import sys, ddpp_opt.simulate, ddpp_opt.signals; print('casadi' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True,
                         text=True)
    assert out.stdout.strip() == "False"


# ------------------------------------------------------------------ bad inputs
def test_bad_simulate_inputs():
    A, B, F, _ = random_system(6)
    plant = LinearPlant(A, B)
    v = np.zeros((2, 5))
    with pytest.raises(DimensionError, match="F: expected 2 rows"):
        simulate(plant, F.T, v, np.zeros(3))
    with pytest.raises(DimensionError, match="v: expected 2 rows"):
        simulate(plant, F, np.zeros((3, 5)), np.zeros(3))
    with pytest.raises(DimensionError, match="x0: expected 3 entries"):
        simulate(plant, F, v, np.zeros(2))
    with pytest.raises(InvalidParameterError, match="noise_std: expected values >= 0"):
        simulate(plant, F, v, np.zeros(3), noise_std=[0.1, -0.1, 0.0])
    with pytest.raises(DimensionError, match="noise_std: expected 1 or 3"):
        simulate(plant, F, v, np.zeros(3), noise_std=[0.1, 0.1])
    with pytest.raises(InvalidParameterError, match="rng"):
        simulate(plant, F, v, np.zeros(3), noise_std=0.1, rng=1.5)
    with pytest.raises(NonFiniteError, match="v"):
        simulate(plant, F, np.full((2, 5), np.nan), np.zeros(3))
    with pytest.raises(InvalidParameterError, match="plant"):
        simulate(object(), F, v, np.zeros(3))


def test_bad_plant_inputs():
    with pytest.raises(DimensionError, match="A"):
        LinearPlant(np.ones((2, 3)), np.ones((2, 1)))
    with pytest.raises(DimensionError, match="B"):
        LinearPlant(np.eye(2), np.ones((3, 1)))
    with pytest.raises(InvalidParameterError, match="h"):
        LinearPlant(np.eye(2), np.ones((2, 1)), h=0.0)
    with pytest.raises(InvalidParameterError, match=r"f: expected a casadi.Function"):
        NonlinearPlant(lambda x, u: x, 0.1)

    import casadi as ca

    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    f = ca.Function("f", [x, u], [x])
    with pytest.raises(InvalidParameterError, match="h"):
        NonlinearPlant(f, -1.0)
    with pytest.raises(InvalidParameterError, match="substeps"):
        NonlinearPlant(f, 0.1, substeps=0)
    with pytest.raises(InvalidParameterError, match="max_step"):
        NonlinearPlant(f, 0.1, max_step=0.0)

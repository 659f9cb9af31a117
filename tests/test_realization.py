"""The robust gain's start on structured pairs and the two-step gain's placement accuracy
(session 15: a plant of decoupled single-input parts, docs/real-plants.md)."""

import numpy as np
import pytest
from scipy.signal import place_poles

from ddpp_opt import Trajectory, place
from ddpp_opt.evidence import fit_ls
from ddpp_opt.realization import PLACE_TOL, accurate_gain, robust_gain
from ddpp_opt.window_qr import WindowQR

POLES = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])


def decoupled() -> tuple[np.ndarray, np.ndarray]:
    """Diagonal A, states 0-2 driven by input 0 only and 3-5 by input 1 only: the first basis
    vector of every admissible eigenvector space lies in one part, so the old start of
    robust_gain (that vector for every pole) spanned 3 of 6 dimensions."""
    A = np.diag([0.9, 0.8, 0.85, 0.7, 0.95, 0.75])
    B = np.zeros((6, 2))
    B[:3, 0] = [1.0, 0.5, -1.0]
    B[3:, 1] = [1.0, -0.7, 0.4]
    return A, B


def open_loop(A: np.ndarray, B: np.ndarray, N: int = 300, noise: float = 0.0,
              seed: int = 0) -> Trajectory:
    rng = np.random.default_rng(seed)
    x = np.zeros((A.shape[0], N + 1))
    x[:, 0] = rng.standard_normal(A.shape[0])
    u = rng.uniform(-1, 1, (B.shape[1], N))
    for k in range(N):
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    return Trajectory(x + noise * x.std(axis=1, keepdims=True) * rng.standard_normal(x.shape), u)


def pole_error(A: np.ndarray, B: np.ndarray, F: np.ndarray) -> float:
    return float(np.max(np.abs(np.sort(np.linalg.eigvals(A + B @ F).real) - POLES)))


def test_robust_gain_on_decoupled_parts_against_place_poles():
    """The gain exists (the old start raised "Singular matrix"), places the poles to rounding
    and conditions the eigenvectors no worse than 2x scipy's place_poles (issue 11, item 3)."""
    A, B = decoupled()
    F, smin = robust_gain(A, B, POLES)
    K = place_poles(A, B, POLES)
    assert pole_error(A, B, F) < 1e-11 and smin > 0
    cond = np.linalg.cond(np.linalg.eig(A + B @ F)[1])
    assert cond <= 2.0 * np.linalg.cond(np.linalg.eig(A - B @ K.gain_matrix)[1])


@pytest.mark.parametrize("poles", [[0.1, 0.2, 0.3, 0.4], [0.3, 0.3, 0.3, 0.5]])
def test_robust_gain_raises_where_no_gain_places_the_poles(poles):
    """An uncontrollable mode (0.06, unreachable), or a pole repeated more than m = 2 times on
    it: the first start is singular and the generic one is not numerically, but no gain
    places these poles; robust_gain raises as before (the review of session 15 found it
    returning eig(A + B F) = [0.1, 0.299, 0.419, 0.06])."""
    rng = np.random.default_rng(5)
    A = 0.3 * rng.standard_normal((4, 4))
    A[0, 1:] = A[1:, 0] = 0.0
    A[0, 0] = 0.06
    B = rng.standard_normal((4, 2))
    B[0] = 0.0
    with pytest.raises(np.linalg.LinAlgError):
        robust_gain(A, B, np.array(poles))


def test_two_step_places_the_poles_of_an_exact_model_to_rounding():
    """Noiseless data: place_poles' gain misses the true poles by about 1e-9 here (the LS
    model is exact to rounding, so it misses the model's poles as much); two-step then takes
    the robust gain, and the true closed loop is at rounding."""
    A, B = decoupled()
    K = place_poles(A, B, POLES)
    assert pole_error(A, B, -K.gain_matrix) > PLACE_TOL  # 9e-10 with SciPy 1.17: the defect
    p = place(open_loop(A, B), POLES, method="two-step")
    assert p.status.ok and "robust gain instead" in p.message
    assert pole_error(A, B, p.F) < 1e-11


def test_eiv_places_the_poles_of_an_exact_model_to_rounding():
    """eiv (m = 2, the library's realization) on the same noiseless data: the model-based
    identity's gain misses the fitted model's poles by 3e-11 here, the robust gain then taken
    by 1.6e-12; with the constant fitted the identity's gain (6e-12) is kept."""
    A, B = decoupled()
    p = place(open_loop(A, B), POLES, method="eiv", noise_std=[1e-9] * 6, offset=False)
    assert p.status.ok and "robust gain instead" in p.message
    assert pole_error(A, B, p.F) < 1e-11
    p = place(open_loop(A, B), POLES, method="eiv", noise_std=[1e-9] * 6, offset=True)
    assert p.status.ok and pole_error(A, B, p.F) < 1e-10


@pytest.mark.parametrize("noise", [1e-3, 1e-2])
def test_accurate_gain_keeps_the_gain_under_noise(noise):
    """With noise the model's band dwarfs place_poles' rounding: the gain is kept as given."""
    A, B = decoupled()
    traj = open_loop(A, B, noise=noise, seed=1)
    X0, U0 = traj.x, traj.u
    fit = fit_ls(X0, U0, 1, WindowQR(X0, U0))
    F = -place_poles(fit.A, fit.B, POLES).gain_matrix
    F2, note = accurate_gain(fit, POLES, F)
    assert F2 is F and note == ""

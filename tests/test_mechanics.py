"""Tests of ddpp_opt.mechanics: Euler-Lagrange derivation, robot models, printed references."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest
import scipy.optimize
import scipy.signal

from ddpp_opt.errors import DDPPError, DimensionError, InvalidParameterError
from ddpp_opt.mechanics import (
    PRESETS,
    build,
    c2d,
    derive,
    euler_lagrange,
    linearize,
    preset,
    printed,
    robot_3d,
)

P2 = [1, 0, 3, 2]  # print order of (2.9) <-> state order (2.1)


@pytest.fixture(scope="module")
def ch3():
    return derive("robot-3d", "chapter3", 0.1)


def blocks(m):
    return m.A[:4, :4], m.B[:4, :1], m.A[4:, 4:], m.B[4:, 1:]


def msort(v):
    """MATLAB ``sort`` of complex values: by magnitude, then phase angle."""
    v = np.asarray(v, complex)
    return v[np.lexsort((np.angle(v), np.abs(v)))]


def pole_error(a, b):
    """Largest distance between two pole sets after the best one-to-one matching."""
    d = np.abs(np.subtract.outer(np.asarray(a, complex), np.asarray(b, complex)))
    i, j = scipy.optimize.linear_sum_assignment(d)
    return d[i, j].max()


TARGET_2_11 = [0.8, 0.9, 0.9 + 0.05j, 0.9 - 0.05j]


# ------------------------------------------------------------------ chapter 3, (3.31)-(3.32)
def test_chapter3_reproduces_every_printed_digit_of_3_31(ch3):
    ref = printed("3.31")
    A1, B1, A2, B2 = blocks(ch3)
    np.testing.assert_array_equal(np.round(A1, 4), ref["A1"])
    np.testing.assert_array_equal(np.round(B1, 4), ref["B1"])
    np.testing.assert_array_equal(np.round(A2, 4), ref["A2"])
    np.testing.assert_array_equal(np.round(B2, 4), ref["B2"])
    # (3.28)-(3.29): the two subsystems are decoupled
    assert np.abs(ch3.A[:4, 4:]).max() == 0 and np.abs(ch3.A[4:, :4]).max() == 0
    assert np.abs(ch3.B[:4, 1]).max() == 0 and np.abs(ch3.B[4:, 0]).max() == 0
    assert ch3.states == ("theta_w", "theta_b", "dtheta_w", "dtheta_b", "phi", "dphi")
    assert ch3.inputs == ("u1", "u2") and ch3.h == 0.1


def test_unstable_eigenvalue_of_A1_is_1_7838(ch3):
    # section 3.3.2, item 6
    assert round(float(np.abs(np.linalg.eigvals(ch3.A[:4, :4])).max()), 4) == 1.7838


def test_printed_3_5299_is_a_typo_for_3_5399(ch3):
    # with 3.5399 the Table 3.1 dA1 = 0.5317 comes out of (3.32) - (3.31)
    A1u = printed("3.32")["A1"]
    assert round(float(np.linalg.norm(A1u - printed("3.31")["A1"], 2)), 4) == 0.5317
    wrong = printed("3.31")["A1"].copy()
    wrong[3, 1] = 3.5299
    assert round(float(np.linalg.norm(A1u - wrong, 2)), 4) != 0.5317
    assert round(ch3.A[3, 1], 4) == 3.5399


def test_motor_friction_reading_A48_not_A161():
    # d_b = g_r^2 Kt Ke / Rm + g_r d_m (A.48) reproduces (3.31); + d_m (A.161) does not
    p = preset("robot-3d", "chapter3").replace(motor_friction="A.161")
    rm = build("robot-3d", p)
    A, _ = c2d(*linearize(rm.f, np.zeros(6), np.zeros(2)), 0.1)
    assert np.abs(A[:4, :4] - printed("3.31")["A1"]).max() > 5e-5
    assert np.round(A[5, 5], 4) == 0.0002  # printed A2[1, 1] = 0.0001


def test_input_scaling_3_26_versus_A64(ch3):
    # (A.64) H1 = 2 b_v [1 0; -1 0] doubles B of the (3.26) reading; A is unchanged
    app = derive("robot-3d", "chapter3-appendix", 0.1)
    np.testing.assert_allclose(app.A, ch3.A, rtol=0, atol=1e-14)
    np.testing.assert_allclose(app.B, 2 * ch3.B, rtol=1e-12, atol=1e-15)
    p = ch3.params
    assert p.bv == pytest.approx(30 * 0.02 / 0.035)  # (A.47)
    assert p.db == pytest.approx(900 * 0.02**2 / 0.035 + 30 * 0.0022)  # (A.48)


def test_motor_inertia_is_needed_for_3_31():
    m = derive("robot-3d", "chapter3-nomotor", 0.1)
    assert np.abs(m.A[:4, :4] - printed("3.31")["A1"]).max() > 5e-3


def test_chapter3_uncertain_reproduces_every_printed_digit_of_3_32():
    m = derive("robot-3d", "chapter3-uncertain", 0.1)
    ref = printed("3.32")
    for got, key in zip(blocks(m), ("A1", "B1", "A2", "B2"), strict=True):
        np.testing.assert_array_equal(np.round(got, 4), ref[key])


def test_table_3_1_initial_column(ch3):
    # Table 3.1 (initial): errors of (3.32) against (3.31), gains (3.35), poles (3.33)-(3.34)
    unc = derive("robot-3d", "chapter3-uncertain", 0.1)
    F = printed("3.31")
    lam = {1: [6.0355e-5, 0.5253, 0.5745, 0.7630], 2: [6.0426e-5, 0.7835]}
    got = {}
    for i, (A, B, At, Bt) in enumerate(zip(blocks(ch3)[0::2], blocks(ch3)[1::2],
                                           blocks(unc)[0::2], blocks(unc)[1::2], strict=True),
                                       start=1):
        Fi = F[f"F{i}"]
        got[f"dA{i}"] = np.linalg.norm(At - A, 2)
        got[f"dB{i}"] = np.linalg.norm(Bt - B, 2)
        got[f"dlA{i}"] = np.abs(msort(np.linalg.eigvals(A)) - msort(np.linalg.eigvals(At))).max()
        got[f"dlAd{i}"] = np.abs(msort(np.linalg.eigvals(A + B @ Fi)) - msort(lam[i])).max()
        # (3.39) with MATLAB's discrete impulse (input pulse of height 1/h): x(0) = 0,
        # x(k) = A^(k-1) B / h
        g = [np.linalg.matrix_power(A, k) @ B for k in range(10)]
        gt = [np.linalg.matrix_power(At, k) @ Bt for k in range(10)]
        got[f"dG{i}"] = np.sqrt(sum(np.sum((a - b) ** 2) for a, b in zip(g, gt, strict=True))) / 0.1
    assert round(got["dA1"], 4) == 0.5317
    assert round(got["dB1"], 4) == 0.0025
    assert round(got["dlA1"], 4) == 0.0511
    assert got["dlAd1"] == pytest.approx(0.2426, abs=2e-4)
    assert round(got["dG1"], 3) == 42.333
    assert round(got["dlAd2"], 4) == 0.0029
    assert round(got["dB2"], 4) == 0.0004
    assert round(got["dlA2"], 4) == 0.0001
    assert round(got["dG2"], 4) == 0.0036
    assert round(got["dA2"], 4) == 0.0010  # the table prints 0.0001 (see docs/mechanics.md)


def test_chapter3_gain_places_the_poles_of_the_uncertain_model():
    # (3.35) was designed on (3.32) for the poles (3.33)-(3.34)
    m = derive("robot-3d", "chapter3-uncertain", 0.1)
    lam = [6.0355e-5, 0.5253, 0.5745, 0.7630, 6.0426e-5, 0.7835]
    assert pole_error(np.linalg.eigvals(m.A + m.B @ m.F), lam) < 2e-4


# ------------------------------------------------------------------ chapter 2, (2.9)-(2.10)
def test_printed_2_9_order_is_theta_b_first():
    A0 = printed("2.9")["A0"]
    # the cyclic coordinate (zero column) is the second state, gravity acts on the first
    assert np.abs(A0[:, 1] - [0, 1, 0, 0]).max() == 0
    assert A0[2, 0] > 1 and A0[3, 0] < -4


def test_chapter2_printed_preset_and_poles_2_11():
    m = derive("robot-2d", "chapter2-printed", 0.01)
    ref = printed("2.9")
    np.testing.assert_array_equal(m.A, ref["A0"][np.ix_(P2, P2)])
    np.testing.assert_array_equal(m.F, ref["F0"][:, P2])
    assert pole_error(np.linalg.eigvals(m.A + m.B @ m.F), TARGET_2_11) < 2.5e-3
    # the continuous model is consistent with the printed discrete one
    np.testing.assert_allclose(c2d(m.Ac, m.Bc, 0.01)[0], m.A, atol=1e-12)


def test_chapter2_closest_reading_residual():
    ref = printed("2.9")
    m = derive("robot-2d", "chapter2", 0.01)
    res_A = np.abs(m.A - ref["A0"][np.ix_(P2, P2)]).max()
    res_B = np.abs(m.B - ref["B0"][P2]).max()
    assert 1e-3 < res_A < 3.0e-3 and 1e-3 < res_B < 3.1e-3
    # the Case-2 reading (no rotor-pitch coupling) is ten times further away
    p = m.params.replace(rotor_pitch=False)
    A, _ = c2d(*linearize(build("robot-2d", p).f, np.zeros(4), np.zeros(1)), 0.01)
    assert np.abs(A - ref["A0"][np.ix_(P2, P2)]).max() > 2.5e-2


def test_chapter2_fit_reproduces_every_printed_digit_of_2_9():
    m = derive("robot-2d", "chapter2-fit", 0.01)
    ref = printed("2.9")
    np.testing.assert_array_equal(np.round(m.A, 4), ref["A0"][np.ix_(P2, P2)])
    np.testing.assert_array_equal(np.round(m.B, 4), ref["B0"][P2])
    # the fitted parameters round to the printed ones
    p = m.params
    assert (f"{p.Jm:.1e}", f"{p.Jb:.2e}", f"{p.r:.4f}") == ("1.3e-07", "2.16e-03", "0.0249")
    assert pole_error(np.linalg.eigvals(m.A + m.B @ m.F), TARGET_2_11) < 1.5e-3


def test_robot_2d_chapter3_is_the_planar_restriction_of_robot_3d(ch3):
    # theta_m = theta_w - theta_b (A.189): x_2d = S x_1, S = blkdiag(T, T)
    m2 = derive("robot-2d", "chapter3", 0.1)
    T = np.array([[1.0, -1.0], [0.0, 1.0]])
    S = np.kron(np.eye(2), T)
    np.testing.assert_allclose(m2.A, S @ ch3.A[:4, :4] @ np.linalg.inv(S), atol=1e-12)
    np.testing.assert_allclose(m2.B, S @ ch3.B[:4, :1], atol=1e-13)


# ------------------------------------------------------------------ independent derivations
def _hand_A63(p, x, u):
    """(A.63)-(A.65) with (A.25)-(A.28), in (3.25) order; returns qddot (w, b, phi)."""
    th_b, dth_w, dth_b, dphi = x[1], x[2], x[3], x[5]
    d, r, l, Mb = p.d, p.r, p.l, p.Mb
    gJ = p.gr**2 * p.Jm
    J11 = (2 * p.Mw + Mb) * r**2 + 2 * p.Jw + 2 * gJ
    J12 = Mb * l * r * np.cos(th_b) - 2 * gJ
    J22 = Mb * l**2 + p.Jb + 2 * gJ
    J2 = 2 * p.Mw * d**2 + Mb * l**2 * np.sin(th_b) ** 2 + p.Jphi + 2 * d**2 / r**2 * (
        p.Jw + gJ)
    db, dw, bv = p.db, p.dw, p.bv
    D1 = 2 * np.array([[db + dw, -db], [-db - dw, db]])
    H1 = 2 * bv * np.array([[1, 0], [-1, 0]])
    D2 = 2 * d**2 / r**2 * (db + dw)
    H2 = 2 * bv * d / r * np.array([0, 1])
    nl = Mb * l * np.sin(th_b) * np.array([r * dth_b**2, p.g + l * np.cos(th_b) * dphi**2])
    qa = np.linalg.solve([[J11, J12], [J12, J22]], H1 @ u - D1 @ [dth_w, dth_b] + nl)
    qb = (H2 @ u - D2 * dphi - 2 * Mb * l**2 * np.sin(th_b) * np.cos(th_b) * dth_b * dphi) / J2
    return np.array([qa[0], qa[1], qb])


def test_robot_3d_agrees_with_hand_derived_A63_A65():
    p = preset("robot-3d", "chapter3-appendix").replace(dw=0.003)  # (A.55) inputs, d_w != 0
    rm = robot_3d(p)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.uniform(-2, 2, 6)
        u = rng.uniform(-1, 1, 2)
        xdot = np.array(rm.f(x, u)).ravel()
        ref = _hand_A63(p, x, u)
        np.testing.assert_allclose(xdot[[2, 3, 5]], ref, rtol=1e-10, atol=1e-10 * np.abs(
            ref).max())
        np.testing.assert_allclose(xdot[[0, 1, 4]], x[[2, 3, 5]], rtol=0, atol=0)


def test_robot_2d_mass_matrix_agrees_with_A251_A253():
    # Case 4 (rotor speed g_r dtheta_m + dtheta_b), two wheels: (A.251)-(A.253)
    p = preset("robot-2d", "chapter2").replace(wheels=2)
    eom = build("robot-2d", p).eom
    for th_b in (0.0, 0.4, -1.3):
        J11 = (2 * p.Mw + p.Mb) * p.r**2 + 2 * (p.Jw + p.gr**2 * p.Jm)
        J12 = ((2 * p.Mw + p.Mb) * p.r**2 + p.Mb * p.l * p.r * np.cos(th_b) + 2 * p.Jw
               + 2 * p.gr * p.Jm)
        J22 = ((2 * p.Mw + p.Mb) * p.r**2 + p.Mb * p.l**2 + 2 * p.Mb * p.l * p.r * np.cos(th_b)
               + 2 * p.Jw + p.Jb + 2 * p.Jm)
        np.testing.assert_allclose(np.array(eom.mass([0.3, th_b])), [[J11, J12], [J12, J22]],
                                   rtol=1e-13)


def test_robot_2d_bias_agrees_with_A226():
    # (A.225)/(A.226): b = Mb l r sin(th_b) dth_b^2 [1, 1] + Mb g l sin(th_b) [0, 1]
    p = preset("robot-2d", "chapter2")
    eom = build("robot-2d", p).eom
    rng = np.random.default_rng(1)
    for _ in range(10):
        q, qd = rng.uniform(-2, 2, 2), rng.uniform(-3, 3, 2)
        s = np.sin(q[1])
        ref = p.Mb * p.l * p.r * s * qd[1] ** 2 * np.ones(2) + p.Mb * p.g * p.l * s * np.array(
            [0, 1])
        np.testing.assert_allclose(np.array(eom.bias(q, qd)).ravel(), ref, rtol=1e-10,
                                   atol=1e-14)


def _sympy_robot_3d(p):
    """Independent 3-D derivation with sympy.physics.mechanics (frames, bodies, torques)."""
    me = pytest.importorskip("sympy.physics.mechanics")
    import sympy as sp

    q = me.dynamicsymbols("th_w th_b phi")
    qd = [qi.diff() for qi in q]
    u1, u2 = sp.symbols("u1 u2")
    N = me.ReferenceFrame("N")
    Y = N.orientnew("Y", "Axis", [q[2], N.z])          # yaw
    B = Y.orientnew("B", "Axis", [q[1], Y.y])          # body pitch
    th_wr, th_wl = q[0] + p.d / p.r * q[2], q[0] - p.d / p.r * q[2]
    R = Y.orientnew("R", "Axis", [th_wr, Y.y])         # wheels
    L = Y.orientnew("L", "Axis", [th_wl, Y.y])
    ref_r = B if p.rotor_pitch else Y
    MR = ref_r.orientnew("MR", "Axis", [p.gr * (th_wr - q[1]), Y.y])  # motor rotors
    ML = ref_r.orientnew("ML", "Axis", [p.gr * (th_wl - q[1]), Y.y])
    W = me.Point("W")
    W.set_vel(N, p.r * qd[0] * Y.x)                    # rolling (A.14)
    Pr, Pl = W.locatenew("Pr", -p.d * Y.y), W.locatenew("Pl", p.d * Y.y)
    G = W.locatenew("G", p.l * B.z)
    for pt in (Pr, Pl, G):
        pt.v2pt_theory(W, N, Y if pt is not G else B)
    yy = me.outer(Y.y, Y.y)
    bodies = [
        me.RigidBody("wr", Pr, R, p.Mw, (p.Jw * yy, Pr)),
        me.RigidBody("wl", Pl, L, p.Mw, (p.Jw * yy, Pl)),
        me.RigidBody("mr", Pr, MR, 0, (p.Jm * yy, Pr)),
        me.RigidBody("ml", Pl, ML, 0, (p.Jm * yy, Pl)),
        me.RigidBody("b", G, B, p.Mb, (p.Jb * yy + p.Jphi * me.outer(Y.z, Y.z), G)),
    ]
    bodies[-1].potential_energy = p.Mb * p.g * (p.r + p.l * sp.cos(q[1]))
    Lag = me.Lagrangian(N, *bodies)
    # motor torques act on the wheel and react on the body (A.35)-(A.37), (A.46)
    d_mr = (th_wr - q[1]).diff()
    d_ml = (th_wl - q[1]).diff()
    tau_r = p.bv * p.input_gain * (u1 + u2) - p.db * d_mr - p.dw * th_wr.diff()
    tau_l = p.bv * p.input_gain * (u1 - u2) - p.db * d_ml - p.dw * th_wl.diff()
    loads = [(R, tau_r * Y.y), (L, tau_l * Y.y), (B, -(tau_r + tau_l) * Y.y)]
    lm = me.LagrangesMethod(Lag, q, forcelist=loads, frame=N)
    lm.form_lagranges_equations()
    qs, qds = sp.symbols("q0:3"), sp.symbols("qd0:3")
    sub = dict(zip(qd, qds, strict=True)) | dict(zip(q, qs, strict=True))
    M = sp.lambdify([qs], lm.mass_matrix.subs(sub))
    f = sp.lambdify([qs, qds, (u1, u2)], lm.forcing.subs(sub))
    return M, f


@pytest.mark.parametrize("rotor_pitch", [False, True])
def test_robot_3d_agrees_with_sympy_lagranges_method(rotor_pitch):
    p = preset("robot-3d", "chapter3").replace(dw=0.002, rotor_pitch=rotor_pitch)
    M_ref, f_ref = _sympy_robot_3d(p)
    eom = robot_3d(p).eom
    rng = np.random.default_rng(2)
    for _ in range(10):
        q, qd, u = rng.uniform(-2, 2, 3), rng.uniform(-3, 3, 3), rng.uniform(-1, 1, 2)
        M = np.array(eom.mass(q))
        np.testing.assert_allclose(M, np.array(M_ref(q), float), rtol=1e-10,
                                   atol=1e-10 * np.abs(M).max())
        rhs = np.array(eom.bias(q, qd) + eom.force(q, qd, u)).ravel()
        ref = np.array(f_ref(q, qd, u), float).ravel()
        np.testing.assert_allclose(rhs, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())


# ------------------------------------------------------------------ lagrangian module
def test_euler_lagrange_pendulum_against_closed_form():
    q, qd, u = ca.SX.sym("q"), ca.SX.sym("qd"), ca.SX.sym("u")
    m, ln, g, c = 0.7, 0.4, 9.81, 0.05
    eom = euler_lagrange(q, qd, 0.5 * m * ln**2 * qd**2, -m * g * ln * ca.cos(q), u - c * qd, u)
    for th, w, uu in [(0.3, -1.0, 0.2), (2.5, 4.0, -1.0)]:
        ref = -g / ln * np.sin(th) + (uu - c * w) / (m * ln**2)
        assert float(eom.f([th, w], uu)[1]) == pytest.approx(ref, rel=1e-13)
        e = float(eom.energy(th, w))
        assert e == pytest.approx(0.5 * m * ln**2 * w**2 - m * g * ln * np.cos(th), rel=1e-14)


def test_linearization_equals_central_finite_differences():
    rm = build("robot-3d", "chapter3")
    Ac, Bc = linearize(rm.f, np.zeros(6), np.zeros(2))
    eps = 1e-6

    def f(x, u):
        return np.array(rm.f(x, u)).ravel()

    fd_A = np.column_stack([(f(eps * e, np.zeros(2)) - f(-eps * e, np.zeros(2))) / (2 * eps)
                            for e in np.eye(6)])
    fd_B = np.column_stack([(f(np.zeros(6), eps * e) - f(np.zeros(6), -eps * e)) / (2 * eps)
                            for e in np.eye(2)])
    scale = np.abs(Ac).max()
    assert np.abs(Ac - fd_A).max() <= 1e-6 * scale
    assert np.abs(Bc - fd_B).max() <= 1e-6 * np.abs(Bc).max()
    # the structure of (3.26): [0 I; -J^-1 K, -J^-1 D]
    np.testing.assert_array_equal(Ac[:2, :], np.hstack([np.zeros((2, 2)), np.eye(2),
                                                        np.zeros((2, 2))]))


def test_linearize_at_a_non_equilibrium_state_of_a_pendulum():
    # the hanging pendulum is linearized about theta = pi (an equilibrium, too)
    q, qd, u = ca.SX.sym("q"), ca.SX.sym("qd"), ca.SX.sym("u")
    eom = euler_lagrange(q, qd, 0.5 * qd**2, -9.81 * ca.cos(q), u, u)
    Ac, _ = linearize(eom.f, [np.pi, 0.0], [0.0])
    np.testing.assert_allclose(Ac, [[0, 1], [9.81, 0]], atol=1e-12)
    with pytest.raises(InvalidParameterError, match=r"x_eq.*not an equilibrium"):
        linearize(eom.f, [0.5, 0.0], [0.0])


def test_c2d_matches_scipy_zoh():
    rng = np.random.default_rng(3)
    Ac, Bc = rng.standard_normal((4, 4)), rng.standard_normal((4, 2))
    A, B = c2d(Ac, Bc, 0.05)
    Ad, Bd, *_ = scipy.signal.cont2discrete((Ac, Bc, np.eye(4), np.zeros((4, 2))), 0.05, "zoh")
    np.testing.assert_allclose(A, Ad, atol=1e-13)
    np.testing.assert_allclose(B, Bd, atol=1e-13)


def test_to_dict_is_json(ch3):
    d = json.loads(json.dumps(ch3.to_dict()))
    assert set(d) == {"A", "B", "h", "states", "inputs"}
    assert np.array(d["A"]).shape == (6, 6) and np.array(d["B"]).shape == (6, 2)


def test_every_preset_derives():
    for model, presets in PRESETS.items():
        for name in presets:
            m = derive(model, name, 0.01)
            n = 6 if model == "robot-3d" else 4
            assert m.A.shape == (n, n) and m.plant.n == n and m.plant.h == 0.01
            # upright is unstable in every preset
            assert np.abs(np.linalg.eigvals(m.A)).max() > 1


# ------------------------------------------------------------------ bad inputs
def test_bad_model_and_preset_names():
    with pytest.raises(InvalidParameterError, match=r"model.*valid: robot-2d, robot-3d"):
        derive("robot-4d", "chapter3", 0.1)
    with pytest.raises(InvalidParameterError, match=r"preset.*chapter3-uncertain"):
        derive("robot-3d", "chapter9", 0.1)
    with pytest.raises(InvalidParameterError, match=r"preset.*chapter2-printed"):
        derive("robot-2d", "nope", 0.1)
    with pytest.raises(InvalidParameterError, match="h"):
        derive("robot-3d", "chapter3", 0.0)
    with pytest.raises(InvalidParameterError, match="h: the printed model"):
        derive("robot-2d", "chapter2-printed", 0.1)


def test_bad_parameters():
    p = preset("robot-3d", "chapter3")
    with pytest.raises(InvalidParameterError, match="Mw"):
        p.replace(Mw=-1.0)
    with pytest.raises(InvalidParameterError, match="actuator"):
        p.replace(actuator="hydraulic")
    with pytest.raises(InvalidParameterError, match="motor_friction"):
        p.replace(motor_friction="A.47")
    with pytest.raises(InvalidParameterError, match="wheels"):
        p.replace(wheels=3)
    with pytest.raises(InvalidParameterError, match="input_gain"):
        p.replace(input_gain=0.0)
    with pytest.raises(InvalidParameterError, match="p: the 3-D robot"):
        robot_3d(preset("robot-2d", "chapter2"))
    with pytest.raises(InvalidParameterError, match="p: expected RobotParams"):
        robot_3d({"g": 9.81})


def test_bad_euler_lagrange_inputs():
    q, qd, u = ca.SX.sym("q", 2), ca.SX.sym("qd", 2), ca.SX.sym("u")
    T, V, Q = ca.sumsqr(qd), ca.cos(q[0]), ca.vertcat(u, 0)
    with pytest.raises(InvalidParameterError, match=r"q: expected a casadi.SX"):
        euler_lagrange(np.zeros(2), qd, T, V, Q, u)
    with pytest.raises(InvalidParameterError, match="q: expected purely symbolic"):
        euler_lagrange(2 * q, qd, T, V, Q, u)
    with pytest.raises(DimensionError, match=r"qdot: expected shape \(2, 1\)"):
        euler_lagrange(q, ca.SX.sym("qd", 3), T, V, Q, u)
    with pytest.raises(DimensionError, match="T: expected a scalar"):
        euler_lagrange(q, qd, qd, V, Q, u)
    with pytest.raises(InvalidParameterError, match="V: the potential energy must not"):
        euler_lagrange(q, qd, T, V + qd[0], Q, u)
    with pytest.raises(DimensionError, match=r"Q: expected shape \(2, 1\)"):
        euler_lagrange(q, qd, T, V, ca.vertcat(u, 0, 0), u)


def test_bad_linearize_and_c2d_inputs():
    f = build("robot-2d", "chapter2").f
    with pytest.raises(DimensionError, match="x_eq"):
        linearize(f, np.zeros(3), np.zeros(1))
    with pytest.raises(DimensionError, match="u_eq"):
        linearize(f, np.zeros(4), np.zeros(2))
    with pytest.raises(InvalidParameterError, match=r"f: expected a casadi.Function"):
        linearize(lambda x, u: x, np.zeros(4), np.zeros(1))
    with pytest.raises(DimensionError, match="Bc"):
        c2d(np.eye(2), np.ones((3, 1)), 0.1)
    with pytest.raises(InvalidParameterError, match="h"):
        c2d(np.eye(2), np.ones((2, 1)), -0.1)
    with pytest.raises(DDPPError, match="Ac"):
        c2d(np.ones((2, 3)), np.ones((2, 1)), 0.1)
    with pytest.raises(InvalidParameterError, match="name"):
        printed("3.33")

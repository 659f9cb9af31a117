"""Issue 11: gains you can trust — units, offsets, realization, the verdict, method="auto", and
the defects found on the way. Every check is against the TRUE plant (ddpp_opt.battery)."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
from problems import LAMBDA1, random_closed_loop, spread_poles, table_3_1
from scipy.signal import place_poles

import ddpp_opt
from ddpp_opt import Status, Target, Trajectory, evidence, place
from ddpp_opt import battery as bt
from ddpp_opt.errors import IllPosedError
from ddpp_opt.metrics import char_poly_error, eig_distance


def true_error(case, F):
    return bt.evaluate_gain(case.A, case.B, F, case.poles)[0]


def affine_case(seed=0, c_scale=1e-2):
    """Noiseless batch-reactor data with a constant term c in the plant equation."""
    plant = bt.make_plant("batch-reactor")
    rng = np.random.default_rng(seed)
    c = c_scale * rng.standard_normal(plant.n)
    N = 240
    x = np.zeros((plant.n, N + 1))
    x[:, 0] = rng.standard_normal(plant.n)
    v = rng.uniform(-1, 1, (plant.m, N))
    u = np.zeros((plant.m, N))
    for k in range(N):
        u[:, k] = plant.F0 @ x[:, k] + v[:, k]
        x[:, k + 1] = plant.A @ x[:, k] + plant.B @ u[:, k] + c
    return plant, c, Trajectory(x, u, v)


# ------------------------------------------------------------------------------------ units

UNITS = np.diag([1e-6, 1.0, 1.0, 1e3])


@pytest.mark.parametrize("method,kw", [("ls", {}), ("tls", {}), ("two-step", {}), ("iv", {}),
                                       ("eiv", {}), ("stable_t", {})])
def test_gain_does_not_depend_on_units(method, kw):
    """Item 2: noiseless batch reactor, states in S = diag(1e-6, 1, 1, 1e3): the physical gain
    (F_S = F S^-1) to 1e-6 relative and the true poles to 1e-7."""
    case = bt.make_case(bt.make_plant("batch-reactor"), bt.CONDITIONS["none"], 0)
    tr = case.traj
    scaled = Trajectory(UNITS @ tr.x, tr.u, tr.v)
    a = place(tr, case.poles, method=method, **kw)
    b = place(scaled, case.poles, method=method, **kw)
    assert a.status is Status.OPTIMAL and b.status is Status.OPTIMAL, (a.message, b.message)
    F_phys = b.F @ UNITS
    assert np.linalg.norm(F_phys - a.F) <= 1e-6 * np.linalg.norm(a.F)
    assert true_error(case, F_phys) <= 1e-7


def test_tls_without_normalization_is_not_unit_invariant():
    """The reason for item 2 (issue 11 measured 7 lost digits): TLS in raw units is not
    invariant; with normalization it is exact (previous test)."""
    plant = bt.make_plant("batch-reactor")
    case = bt.make_case(plant, bt.CONDITIONS["meas-1e-3"], 0)
    tr = case.traj
    scaled = Trajectory(UNITS @ tr.x, tr.u, tr.v)
    raw = [place(t, case.poles, method="tls", normalize=False, verify=False).F
           for t in (tr, scaled)]
    norm = [place(t, case.poles, method="tls").F for t in (tr, scaled)]
    assert np.linalg.norm(raw[1] @ UNITS - raw[0]) > 1e-3 * np.linalg.norm(raw[0])
    assert np.linalg.norm(norm[1] @ UNITS - norm[0]) <= 1e-8 * np.linalg.norm(norm[0])


# ---------------------------------------------------------------------------------- offsets

@pytest.mark.parametrize("method", ["ls", "tls", "two-step", "eiv", "auto"])
def test_affine_plant_with_offset_places_the_poles(method):
    """Item 1: noiseless affine data x(k+1) = A x + B u + c: poles to 1e-7, c recovered, and
    the reported equilibrium is one of the identified closed loop."""
    plant, c, traj = affine_case()
    p = place(traj, plant.poles, method=method, offset=True)
    assert p.offset and p.F is not None
    assert bt.evaluate_gain(plant.A, plant.B, p.F, plant.poles)[0] <= 1e-7, p.message
    assert np.allclose(p.c, c, rtol=1e-6, atol=1e-9)
    assert np.allclose((p.A + p.B @ p.F) @ p.x_eq + p.c, p.x_eq, atol=1e-9)
    assert np.allclose(p.u_eq, p.F @ p.x_eq)


def test_verdict_with_offset_false_judges_on_models_with_the_constant():
    """offset=False on data with a sensor bias (the shear building of real-plants-unseen.toml,
    bias 1e-1, the dissertation's setting, seed 6): two-step's gain destabilizes the true plant
    (spectral radius 1.07), and the verdict's models without a constant had vouched for it
    (0.0041 +-0.063). The window's constant is found, the gain is judged on models with it
    (spectral radius 1.07 there too) and is suspect. Without a bias nothing changes."""
    spec = bt.load_spec("formulations/real-plants-unseen.toml")
    plant = next(p for p in spec.plants if p.name == "shear-building-5")
    bias = next(c for c in spec.conditions if c.name == "bias-1e-1")
    case = bt.make_case(plant, bias, 6)
    p = place(case.traj, case.poles, method="two-step", realization="canonical",
              normalize=False, offset=False)
    assert bt.evaluate_gain(case.A, case.B, p.F, case.poles)[1] > 1.05
    assert p.status is Status.SUSPECT and "holds a constant term" in p.message
    assert p.verdict.radius > 1.05
    clean = bt.make_case(plant, bt.CONDITIONS["meas-1e-3"], 6)
    q = place(clean.traj, clean.poles, method="two-step", offset=False)
    assert q.ok and "constant term" not in q.message


def test_offset_auto_detects_the_constant_and_leaves_offset_free_data_alone():
    plant, c, traj = affine_case()
    p = place(traj, plant.poles)  # offset="auto" is the default
    assert p.offset and "fitted" in p.info["offset"]
    assert bt.evaluate_gain(plant.A, plant.B, p.F, plant.poles)[0] <= 1e-7
    clean = bt.make_case(plant, bt.CONDITIONS["meas-1e-3"], 1)
    q = place(clean.traj, clean.poles)
    assert not q.offset and "not fitted" in q.info["offset"]
    assert np.all(q.c == 0) and np.all(q.x_eq == 0)


def test_without_offset_an_affine_plant_gets_a_wrong_gain_that_the_verdict_flags():
    """Why item 1 matters: ignoring c of order 1e-2 per step misplaces the poles; the verdict
    (which fits no constant either) says so."""
    plant, c, traj = affine_case(c_scale=5e-2)
    p = place(traj, plant.poles, method="ls", offset=False)
    assert bt.evaluate_gain(plant.A, plant.B, p.F, plant.poles)[0] > 1e-3
    assert p.status is not Status.OPTIMAL or p.verdict.pole_error > 1e-3


# ------------------------------------------------------------------------------ realization

def test_refined_realization_conditions_t_on_a_fast_sampled_plant():
    """Item 3: the canonical target gives cond T >~ 1e3 on the fast-sampled cart-pole; the
    refined one is near 1 and the true pole error falls."""
    case = bt.make_case(bt.make_plant("cartpole-fast"), bt.CONDITIONS["meas-1e-3"], 0)
    canon = place(case.traj, case.poles, method="ls", realization="canonical", verify=False)
    refined = place(case.traj, case.poles, method="ls", verify=False)
    assert canon.cond_T > 1e3 and refined.cond_T < 20
    assert refined.realization.startswith("refined")
    assert true_error(case, refined.F) < true_error(case, canon.F)


def test_multi_input_eigenstructure_is_as_robust_as_place_poles():
    """Item 3, m >= 2: on a random 10 x 3 plant the closed-loop eigenvector conditioning of the
    placed gain is within 2x that of scipy's place_poles on the true plant."""
    A, B, _, traj = random_closed_loop(10, 3, seed=4, K=200)
    poles = spread_poles(np.random.default_rng(3), 10)
    p = place(traj, poles, method="ls")
    V = np.linalg.eig(A + B @ p.F)[1]
    Kpp = place_poles(A, B, poles).gain_matrix
    Vpp = np.linalg.eig(A - B @ Kpp)[1]
    assert np.linalg.cond(V) <= 2 * np.linalg.cond(Vpp)
    canon = place(traj, poles, method="ls", realization="canonical", normalize=False)
    assert np.linalg.cond(np.linalg.eig(A + B @ canon.F)[1]) > np.linalg.cond(V)
    assert np.isfinite(p.cond_V) and p.cond_V >= 1


def test_eiv_places_on_its_model_when_the_realization_is_ill_conditioned_for_it():
    """Item 3 for eiv, m >= 2: on the five-storey building of real-plants-unseen.toml the
    refined target (from the LS model) maps eiv's fitted model through an ill-conditioned T:
    before, the identity's gain had eigenvector condition 2.6e4-1.1e6 and missed the true
    poles by 0.078-1.7 in these three windows. eiv now places the poles on its model
    (place_poles) there: eigenvector condition within 2x place_poles' on that model, true
    pole error below 1e-3. Where the identity is well conditioned (the batch reactor), its
    gain is kept (eta reported)."""
    plant = next(p for p in bt.load_spec("formulations/real-plants-unseen.toml").plants
                 if p.name == "shear-building-5")
    cases = [(bt.make_case(plant, bt.Condition("meas", meas=level), seed), True)
             for seed, level in ((2, 1e-4), (3, 1e-4), (5, 1e-3))]
    cases.append((bt.make_case(bt.make_plant("batch-reactor"), bt.CONDITIONS["meas-1e-3"], 0),
                  False))
    for case, switched in cases:
        p = place(case.traj, case.poles, method="eiv", noise_std=case.true_noise_std)
        Kpp = place_poles(p.A, p.B, case.poles).gain_matrix
        cond = [np.linalg.cond(np.linalg.eig(p.A + p.B @ F)[1]) for F in (p.F, -Kpp)]
        assert cond[0] <= 2 * cond[1]  # both in the user's units
        assert true_error(case, p.F) < 1e-3 and p.ok
        assert (p.eta is None) == switched
        assert ("the target's realization gives eigenvector condition" in p.message
                ) == switched


def test_eiv_keeps_the_gain_of_a_target_you_give():
    """The rule above is for the library's realization only: a Target you give is honoured
    (here model matching, Target(A + B Fd, B) with Fd the companion-form member of the gains
    that place the poles on the true 8x3 plant, eigenvector condition 118): eiv's gain is the
    identity's, within 0.1 of Fd like ls's (measured 0.065 for both), and T is reported;
    place_poles' gain on eiv's model is 0.8 away."""
    from ddpp_opt.regression.two_step import model_based_gain, place_on_model

    case = bt.make_case(bt.make_plant("random-8x3"), bt.CONDITIONS["meas-1e-3"], 0)
    Fd = model_based_gain(case.A, case.B, Target.from_poles(case.poles, 3))
    tgt = Target(case.A + case.B @ Fd, case.B)
    assert not tgt.free
    p = place(case.traj, tgt, method="eiv", noise_std=case.true_noise_std)
    ls = place(case.traj, tgt, method="ls")
    for q in (p, ls):
        assert np.linalg.norm(q.F - Fd) < 0.1 * np.linalg.norm(Fd)
    assert p.T is not None and "realization gives" not in p.message
    F_pp = place_on_model(p.A, p.B, tgt)[0]
    assert np.linalg.norm(F_pp - Fd) > 0.5 * np.linalg.norm(Fd)


def test_two_step_and_auto_keep_the_eigenstructure_of_a_target_you_give():
    """Model matching with two-step (and auto, which uses two-step without measurement
    noise): Target(A + B Fd, B) on noiseless data gives Fd back (place_poles' gain on the same
    model is 0.8 away); the canonical Target.from_poles and poles keep place_poles' robust
    eigenstructure, the conventional two-step baseline; a target the fitted model cannot
    realize (other controllability indices) falls back to place_poles and says so."""
    from ddpp_opt.regression.two_step import model_based_gain, place_on_model

    case = bt.make_case(bt.make_plant("random-6x2"), bt.CONDITIONS["none"], 0)
    Fd = model_based_gain(case.A, case.B, Target.from_poles(case.poles, 2))
    tgt = Target(case.A + case.B @ Fd, case.B)  # indices (3, 3): one gain realizes it
    assert not (tgt.free or tgt.canonical) and Target.from_poles(case.poles, 2).canonical
    for method in ("two-step", "auto"):
        p = place(case.traj, tgt, method=method)
        assert np.linalg.norm(p.F - Fd) < 1e-6 * np.linalg.norm(Fd), method
        assert "given target's eigenstructure" in p.message
    F_pp = place_on_model(case.A, case.B, tgt)[0]
    assert np.linalg.norm(F_pp - Fd) > 0.5 * np.linalg.norm(Fd)
    from_poles = Target.from_poles(case.poles, 2)
    canonical = place(case.traj, from_poles, method="two-step", normalize=False)
    F_c = place_on_model(case.A, case.B, from_poles)[0]  # (in the data's own units)
    assert np.linalg.norm(canonical.F - F_c) < 1e-6 * np.linalg.norm(F_c)
    assert "eigenstructure" not in canonical.message
    # indices (3, 3) of the plant against a target with a 5-chain and a 1-chain
    chain = Target.with_poles(*_chain_pair(case.poles), case.poles)
    q = place(case.traj, chain, method="two-step")
    assert "does not admit the given target's realization" in q.message
    assert char_poly_error(case.A + case.B @ q.F, case.poles) < 1e-6


def _chain_pair(poles):
    """(Ad, Bd) with six poles (the last one real) and controllability indices (5, 1): a
    5-state companion block and a 1-state block."""
    p = np.asarray(poles, complex)
    p = np.concatenate([p[np.argsort(p.imag == 0, kind="stable")][:5], [p[p.imag == 0][-1]]])
    Ad, Bd = np.zeros((6, 6)), np.zeros((6, 2))
    Ad[:4, 1:5] = np.eye(4)
    Ad[4, :5] = -np.real(np.poly(p[:5]))[:0:-1]
    Ad[5, 5] = p[5].real
    Bd[4, 0] = Bd[5, 1] = 1.0
    return Ad, Bd


@pytest.mark.parametrize("n, m, kind", [(20, 4, "real"), (10, 3, "real"), (6, 2, "complex"),
                                        (8, 3, "complex"), (4, 1, "real"), (6, 2, "repeated")])
def test_robust_gain_places_the_poles_as_robustly_as_place_poles(n, m, kind):
    """realization.robust_gain (KNV method 0): the poles exactly (characteristic polynomial),
    a real gain, and eigenvector conditioning within 1.5x of scipy's place_poles (KNV0 / YT,
    3 iterations, the realization's previous choice) on random plants."""
    import warnings

    from ddpp_opt.metrics import char_poly_error
    from ddpp_opt.realization import robust_gain

    rng = np.random.default_rng(n + m)
    A, B = rng.standard_normal((n, n)), rng.standard_normal((n, m))
    if kind == "complex":
        k = n // 2 - 1
        z = rng.uniform(0.2, 0.8, k) * np.exp(1j * rng.uniform(0.1, 2.0, k))
        poles = np.concatenate([z, z.conj(), rng.uniform(-0.8, 0.8, n - 2 * k)])
    elif kind == "repeated":  # each pole twice (multiplicity m)
        poles = np.repeat(np.linspace(-0.5, 0.5, n // 2), 2)
    else:
        poles = np.linspace(-0.8, 0.8, n)
    F, smin = robust_gain(A, B, poles)
    assert F.dtype == float and F.shape == (m, n) and smin > 1e-6
    assert char_poly_error(A + B @ F, poles) < 1e-9
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "convergence not reached"
        method = "KNV0" if kind != "complex" else "YT"
        K = place_poles(A, B, poles, method=method, maxiter=3).gain_matrix
    cond = np.linalg.cond(np.linalg.eig(A + B @ F)[1])
    if kind != "repeated":  # (a repeated pole's eigenvectors are not unique)
        assert cond <= 1.5 * np.linalg.cond(np.linalg.eig(A - B @ K)[1])


def _normalized_ls_fit(plant: str, condition: str, seed: int):
    from ddpp_opt.scaling import Scaling

    case = bt.make_case(bt.make_plant(plant), bt.CONDITIONS[condition], seed)
    X0, U0 = case.traj.window()
    sc = Scaling.from_window(X0, U0, centre=False, common_input=False)
    return case, evidence.fit_ls(*sc.data(X0, U0))


def test_least_sensitive_gain_lowers_the_monte_carlo_pole_error():
    """realization.least_sensitive_gain on the LS model of a scipy-mc-6x5 window (m = 5,
    meas 1e-3, normalized units): the covariance-weighted gain places the poles exactly, its
    eigenvectors are within SENSITIVE_COND of the robust gain's, and on 2000 models drawn
    independently from the fit's distribution (not the first-order band it was chosen by) its
    RMS pole error is below 0.9x the robust gain's (measured 0.32x)."""
    from ddpp_opt.realization import SENSITIVE_COND, least_sensitive_gain, robust_gain

    case, fit = _normalized_ls_fit("scipy-mc-6x5", "meas-1e-3", 0)
    F0 = robust_gain(fit.A, fit.B, case.poles)[0]
    F, weighted = least_sensitive_gain(fit, case.poles, F0)
    assert weighted and char_poly_error(fit.A + fit.B @ F, case.poles) < 1e-9
    cond = [np.linalg.cond(np.linalg.eig(fit.A + fit.B @ G)[1]) for G in (F0, F)]
    assert cond[1] <= SENSITIVE_COND * cond[0]
    K = place_poles(fit.A, fit.B, case.poles).gain_matrix  # issue 11: within 2x of place_poles
    assert cond[1] <= 2 * np.linalg.cond(np.linalg.eig(fit.A - fit.B @ K)[1])
    n, m = fit.B.shape
    rng = np.random.default_rng(1)
    Ls = np.linalg.cholesky(fit.sigma)
    Lg = np.linalg.cholesky(fit.ginv[: n + m, : n + m])
    rms = []
    for G in (F0, F):
        err = [eig_distance(np.linalg.eigvals(
            (np.hstack([fit.A, fit.B]) + Ls @ rng.standard_normal((n, n + m)) @ Lg.T)
            @ np.vstack([np.eye(n), G])), case.poles, pairing="optimal") for _ in range(2000)]
        rms.append(np.sqrt(np.mean(np.square(err))))
    assert rms[1] < 0.9 * rms[0]


def test_least_sensitive_gain_keeps_the_robust_gain_where_it_cannot_help():
    """m = 1 (the gain is unique) and noiseless data (bands at the rounding level): F itself."""
    from ddpp_opt.realization import least_sensitive_gain, robust_gain

    for plant, condition in (("two-mass-spring", "meas-1e-3"), ("scipy-mc-6x5", "none")):
        case, fit = _normalized_ls_fit(plant, condition, 0)
        F0 = robust_gain(fit.A, fit.B, case.poles)[0]
        F, weighted = least_sensitive_gain(fit, case.poles, F0)
        assert not weighted and F is F0


@pytest.mark.parametrize("kind", ["real", "complex"])
def test_null_bases_give_the_null_space_and_a_pbh_bound(kind):
    """realization._null_bases: [Q_i c; G_i c] lies in null([A - lam_i I, B]), Q_i is
    orthonormal, and the PBH value is a lower bound of the pencil's smallest singular value
    within sqrt(n) of it (1 / ||R^-1||_F; the SVD it replaced gave the value itself). A second
    call with other arguments is not answered from the kept last result."""
    from ddpp_opt.realization import _null_bases

    rng = np.random.default_rng(7)
    n, m = 8, 3
    A, B = rng.standard_normal((n, n)), rng.standard_normal((n, m))
    lam = (rng.uniform(-0.9, 0.9, n) + (1j * rng.uniform(0.1, 0.5, n) if kind == "complex"
                                        else 0.0)).astype(complex)
    for _ in range(2):  # the second call is answered from the kept result
        Q, G, smin = _null_bases(A, B, lam)
    for i, z in enumerate(lam):
        pencil = np.hstack([A - z * np.eye(n), B])
        assert np.allclose(pencil @ np.vstack([Q[i], G[i]]), 0, atol=1e-10)
        assert np.allclose(Q[i].conj().T @ Q[i], np.eye(m), atol=1e-12)
        s = np.linalg.svd(pencil, compute_uv=False)[-1]
        assert s / np.sqrt(n) * (1 - 1e-12) <= smin[i] <= s * (1 + 1e-12)
    assert not Q.flags.writeable  # the kept result is shared
    Q2 = _null_bases(A + 0.1, B, lam)[0]
    assert not np.allclose(Q2, Q)
    # the same bytes in another dtype / shape are other arguments (review of session 10)
    as_real = lam.view(float) if kind == "complex" else lam.real.copy()
    assert _null_bases(A, B, as_real)[0].shape[0] == as_real.size


def test_robust_gain_reports_an_uncontrollable_mode():
    """A pole placed at an uncontrollable mode: the PBH value is 0, so refined_target falls
    back to the canonical form."""
    from ddpp_opt.realization import robust_gain

    A = np.diag([0.5, 0.9])
    B = np.array([[1.0], [0.0]])  # the mode 0.9 is uncontrollable
    with np.errstate(all="ignore"):
        try:
            _, smin = robust_gain(A, B, [0.3, 0.9])
        except np.linalg.LinAlgError:
            smin = 0.0
    assert smin < 1e-12


def test_explicit_target_is_used_as_given():
    case = bt.make_case(bt.make_plant("light-modes"), bt.CONDITIONS["none"], 0)
    tgt = Target.from_poles(case.poles, case.traj.m)
    p = place(case.traj, tgt)
    assert p.target is tgt and p.realization == "given"
    assert true_error(case, p.F) <= 1e-7


# ---------------------------------------------------------------------------------- verdict

def test_verdict_flags_a_bad_gain_and_raises_when_asked():
    """Item 4: the dissertation's ls on a lightly damped plant with measurement noise misses
    the true poles by > 0.1; the verdict says so, with an estimate close to the truth."""
    case = bt.make_case(bt.make_plant("two-mass-spring"), bt.CONDITIONS["meas-1e-3"], 0)
    kw = dict(method="ls", realization="canonical", normalize=False, offset=False)
    p = place(case.traj, case.poles, **kw)
    err = true_error(case, p.F)
    assert err > 0.1
    assert p.status is Status.SUSPECT and not p.ok
    assert abs(p.verdict.pole_error - err) < 0.5 * err
    assert "misses a target pole" in p.message or "destabilizes" in p.message
    with pytest.raises(IllPosedError, match="suspect"):
        place(case.traj, case.poles, raise_on_failure=True, **kw)
    assert p.summary()["verdict"]["suspect"] is True


def test_verdict_passes_a_good_gain():
    case = bt.make_case(bt.make_plant("batch-reactor"), bt.CONDITIONS["proc-1e-3"], 0)
    p = place(case.traj, case.poles, method="ls")
    assert true_error(case, p.F) < 0.02
    assert p.status is Status.OPTIMAL and not p.verdict.suspect
    assert p.verdict.pole_error + p.verdict.band < evidence.VOUCH


def test_verdict_band_is_honest_under_process_noise():
    """The predicted 1-sigma band of the independent model's closed-loop poles against the
    spread over 60 data sets (first-order eigenvalue sensitivities, evidence.closed_loop)."""
    plant = bt.make_plant("random-6x2")
    F = plant.F0
    errs, bands = [], []
    for seed in range(60):
        case = bt.make_case(plant, bt.CONDITIONS["proc-1e-3"], seed)
        fit = evidence.fit_ls(case.traj.x, case.traj.u)
        lam = np.linalg.eigvals(fit.A + fit.B @ F)
        errs.append(eig_distance(lam, np.linalg.eigvals(plant.A + plant.B @ F), "optimal"))
        bands.append(evidence.closed_loop(fit, F, lam)[1])
    ratio = np.sqrt(np.mean(np.square(errs))) / np.median(bands)
    assert 0.3 < ratio < 3


def test_square_window_cannot_be_vouched_for():
    A, B, _, traj = random_closed_loop(3, 1, seed=5)
    p = place(traj, spread_poles(np.random.default_rng(7), 3), start=3, length=4)
    assert p.status is Status.SUSPECT and "too short" in p.message
    assert np.isfinite(p.F).all()


def test_self_check_catches_a_gain_that_misses_its_own_model():
    """Issue 12 defect 1 / item 6: no formulation says optimal for a gain that does not place
    the poles on its own identified model."""
    from dataclasses import dataclass

    from ddpp_opt.regression import Solution, TwoStep

    @dataclass(frozen=True)
    class Broken(TwoStep):
        def finish(self, problem, posed, sol):
            sol = super().finish(problem, posed, sol)
            return Solution(None, sol.status, sol.message, F=sol.F * 1.5, A=sol.A, B=sol.B)

    _, _, _, traj = random_closed_loop(3, 1, seed=1)
    p = place(traj, [0.1, 0.2, 0.3], method=Broken())
    assert p.status is Status.SUSPECT and "its own identified model" in p.message


# ------------------------------------------------------------------------------------ auto

def test_auto_finds_measurement_noise_and_its_level():
    case = bt.make_case(bt.make_plant("light-modes"), bt.CONDITIONS["meas-1e-2"], 0)
    p = place(case.traj, case.poles, method="auto")
    assert p.method == "eiv" and "measurement noise found" in p.info["auto"]
    est = np.array(p.formulation.noise_std)
    assert np.all(np.abs(np.log(est / case.meas_std)) < np.log(2))  # within 2x per channel
    assert true_error(case, p.F) < true_error(
        case, place(case.traj, case.poles, method="two-step").F)


def test_auto_uses_two_step_under_process_noise():
    case = bt.make_case(bt.make_plant("random-6x2"), bt.CONDITIONS["proc-1e-3"], 0)
    p = place(case.traj, case.poles, method="auto")
    assert p.method == "two-step" and "no significant measurement noise" in p.info["auto"]


def _ar1(rng, phi, shape):
    """An AR(1) sequence ``e(k) = w(k) + phi e(k-1)`` along the last axis."""
    e = rng.standard_normal(shape)
    for k in range(1, e.shape[-1]):
        e[..., k] += phi * e[..., k - 1]
    return e


def test_whiteness_is_standard_normal_for_white_noise_and_large_for_a_drift():
    """eiv.whiteness: the lag-1 autocorrelation in standard errors, N(0, 1) for white noise
    (mean and spread over 400 channels), sqrt(N) phi for an AR(1) sequence."""
    from ddpp_opt.regression import eiv

    rng = np.random.default_rng(0)
    z = eiv.whiteness(rng.standard_normal((400, 1001)) * 1e-3 + 5.0)  # any scale and offset
    assert abs(z.mean()) < 0.15 and 0.85 < z.std() < 1.15
    assert np.mean(np.abs(z) > eiv.WHITE_Z) == 0.0
    e = _ar1(rng, 0.5, (2, 1001))  # phi = 0.5: sqrt(1000) * 0.5 = 15.8
    assert np.all(np.abs(eiv.whiteness(e) - 15.8) < 4)
    assert eiv.whiteness(np.zeros((1, 10)))[0] == 0.0
    # given the assumed levels, a channel whose estimate has less than WHITE_CARRY of its level
    # (an exact channel assumed noisy) is not tested
    assert np.all(eiv.whiteness(e, noise_std=[np.std(e[0]) / 0.6, np.std(e[1]) / 0.4])
                  == [eiv.whiteness(e)[0], 0.0])


def test_not_white_needs_an_autocorrelation_that_matters():
    """eiv.not_white: beyond WHITE_Z standard errors AND an autocorrelation of at least
    WHITE_RHO; an AR(1) with phi = 0.05 over 20001 samples is 7 standard errors but not
    counted, phi = 0.5 over 241 is."""
    from ddpp_opt.regression import eiv

    rng = np.random.default_rng(1)
    small, large = _ar1(rng, 0.05, (1, 20001)), _ar1(rng, 0.5, (1, 241))
    z_small, z_large = eiv.whiteness(small)[0], eiv.whiteness(large)[0]
    assert z_small > eiv.WHITE_Z and not eiv.not_white([z_small], 20001)[0]
    assert eiv.not_white([z_large], 241)[0]


def test_eiv_tests_whiteness_without_given_noise_levels():
    """noise_std=None (one common level): the whiteness test still runs, against the pooled
    level; the three-mass chain with process noise is flagged, its measurement noise alone
    is not."""
    plant = bt.make_plant("three-mass-chain")
    for cond, flagged in ((bt.Condition("mixed", meas=3e-3, proc=1e-3), True),
                          (bt.Condition("meas", meas=3e-3), False)):
        case = bt.make_case(plant, cond, 0)
        p = place(case.traj, case.poles, method="eiv")
        assert bool(p.info["not_white"].any()) is flagged
        assert ("not white" in p.message) is flagged


def test_eiv_does_not_call_the_noise_of_exact_channels_coloured():
    """The linear robot (3.31) with noise on channels 1 and 4 only, eiv told that all four are
    noisy: the corrections of the exact channels are 0.5-2 % of their assumed level and
    autocorrelated (11-12 standard errors), the others white; no note, and the noise model of
    the true levels gives the same."""
    from ddpp_opt.regression import eiv

    traj = table_3_1(1)
    for std in ((1e-3, 5e-5, 5e-5, 1e-4), (1e-3, 0, 0, 1e-4)):
        p = place(traj, LAMBDA1, method="eiv", noise_std=std, start=50, length=400)
        white = p.info["whiteness"]
        assert white[1] == white[2] == 0.0 and np.all(np.abs(white) < eiv.WHITE_Z)
        assert "not white" not in p.message


def test_auto_leaves_eiv_when_process_noise_makes_its_noise_estimate_drift():
    """Measurement noise 3e-3 with process noise 1e-3 on the lightly damped three-mass chain:
    eiv (exact dynamics) fits the drift of the process noise as measurement noise, so its
    estimated noise is far from white, and two-step's gain is better on the true plant (median
    over 6 seeds 4.5x, measured 0.0018 against 0.0072; eiv given the true noise level). With the
    measurement noise alone, auto keeps eiv in every seed."""
    plant = bt.make_plant("three-mass-chain")
    ratios = []
    for seed in range(6):
        mixed = bt.make_case(plant, bt.Condition("mixed", meas=3e-3, proc=1e-3), seed)
        p = place(mixed.traj, mixed.poles, method="auto")
        assert p.method == "two-step" and "not white" in p.info["auto"]
        eiv = place(mixed.traj, mixed.poles, method="eiv", noise_std=tuple(mixed.meas_std))
        assert "the estimated noise is not white" in eiv.message
        ratios.append(true_error(mixed, eiv.F) / true_error(mixed, p.F))
        meas = bt.make_case(plant, bt.Condition("meas", meas=3e-3), seed)
        q = place(meas.traj, meas.poles, method="auto")
        assert q.method == "eiv" and "not white" not in q.info["auto"] + q.message
        assert np.max(np.abs(q.info["whiteness"])) < 4
    assert np.median(ratios) > 2.5


def test_auto_takes_iv_when_a_long_window_shows_the_ls_bias():
    """Measurement noise 3e-3 with process noise 1e-3 on the bus suspension of
    real-plants-unseen.toml: at N = 3000 two-step's gain misses the poles on the IV model by
    more than IV_BIAS of its band there (the LS model's bias), auto takes iv, and the true
    pole error falls (measured 0.0112 -> 0.0063 and 0.0083 -> 0.0023); at N = 240 IV's band
    hides the bias and auto keeps two-step."""
    plant = next(p for p in bt.load_spec("formulations/real-plants-unseen.toml").plants
                 if p.name == "bus-suspension")
    mixed = bt.Condition("mixed", meas=3e-3, proc=1e-3)
    for seed in (0, 1):
        case = bt.make_case(replace(plant, window=3000), mixed, seed)
        p = place(case.traj, case.poles, method="auto")
        two = place(case.traj, case.poles, method="two-step")
        assert p.method == "iv" and "(the LS bias): iv instead" in p.info["auto"]
        assert true_error(case, p.F) < 0.75 * true_error(case, two.F)
        short = bt.make_case(plant, mixed, seed)
        q = place(short.traj, short.poles, method="auto")
        assert q.method == "two-step" and "not white" in q.info["auto"]


def _failing(monkeypatch, *methods):
    """Make place(method=...) inside auto return a failed placement (SOLVER_ERROR)."""
    import importlib

    mod = importlib.import_module("ddpp_opt.place")
    real = mod.place

    def fake(*args, **kw):
        p = real(*args, **kw)
        if kw.get("method") not in methods:
            return p
        nan = np.full_like(p.F, np.nan)
        return replace(p, status=Status.SOLVER_ERROR, message="stub failure", F=nan)

    monkeypatch.setattr(mod, "place", fake)
    return real


def test_auto_takes_iv_when_not_white_and_two_step_fails(monkeypatch):
    """Process noise makes eiv's noise not white (the three-mass chain above), but two-step
    fails: auto returns iv (consistent under both noises; here 5-10x better than eiv on the
    true plant), and eiv only when iv fails too, never the failure."""
    case = bt.make_case(bt.make_plant("three-mass-chain"),
                        bt.Condition("mixed", meas=3e-3, proc=1e-3), 0)
    with monkeypatch.context() as mp:
        real = _failing(mp, "two-step")
        p = real(case.traj, case.poles, method="auto")
        assert p.method == "iv" and np.isfinite(p.F).all()
        assert "two-step failed (solver_error: stub failure): iv instead" in p.info["auto"]
        eiv = real(case.traj, case.poles, method="eiv", noise_std=tuple(case.meas_std))
        assert true_error(case, p.F) < true_error(case, eiv.F)
    real = _failing(monkeypatch, "two-step", "iv")
    p = real(case.traj, case.poles, method="auto")
    assert p.method == "eiv" and np.isfinite(p.F).all()
    assert "stub failure): eiv kept (iv solver_error too)" in p.info["auto"]


def test_auto_keeps_two_step_when_iv_fails(monkeypatch):
    """The long bus-suspension window of the test above, where auto takes iv: with iv failing
    it keeps two-step and says why."""
    real = _failing(monkeypatch, "iv")
    plant = next(p for p in bt.load_spec("formulations/real-plants-unseen.toml").plants
                 if p.name == "bus-suspension")
    case = bt.make_case(replace(plant, window=3000), bt.Condition("mixed", meas=3e-3,
                                                                   proc=1e-3), 0)
    p = real(case.traj, case.poles, method="auto")
    assert p.method == "two-step" and np.isfinite(p.F).all()
    assert "(the LS bias), but iv is solver_error: two-step kept" in p.info["auto"]


def test_auto_reissues_eivs_warnings_as_eiv_would():
    """A target pole at 1.01 on the batch reactor with measurement noise: auto keeps eiv, and
    eiv's UnstablePoleWarning reaches the user as from eiv directly, once, from the same
    module, so a filter on ddpp_opt's modules silences both alike."""
    case = bt.make_case(bt.make_plant("batch-reactor"), bt.CONDITIONS["meas-1e-3"], 0)
    poles = np.sort(case.poles.real)
    poles[-1] = 1.01
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        place(case.traj, poles, method="ls")  # the canonical target's own warning, once (cached)
    seen = {}
    for method, kw in (("auto", {}), ("eiv", {"noise_std": case.true_noise_std})):
        for quiet in (False, True):
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                if quiet:
                    warnings.filterwarnings("ignore", module=r"ddpp_opt\..*")
                p = place(case.traj, poles, method=method, **kw)
            seen[method, quiet] = [w.category.__name__ for w in caught]
        assert p.method == "eiv"
    assert seen["auto", False] == seen["eiv", False] == ["UnstablePoleWarning"]
    assert seen["auto", True] == seen["eiv", True] == []


def test_auto_rejects_options_and_backend():
    _, _, _, traj = random_closed_loop(2, 1, seed=0)
    with pytest.raises(ddpp_opt.errors.InvalidParameterError, match="options"):
        place(traj, [0.1, 0.2], method="auto", lam=1.0)
    with pytest.raises(ddpp_opt.errors.InvalidParameterError, match="backend"):
        place(traj, [0.1, 0.2], method="auto", backend="numpy")


# ---------------------------------------------------------------------------------- defects

def test_two_step_with_repeated_poles_uses_the_exact_poles():
    """Item 6: [0.3] x 10 on a 10 x 3 plant (the numerically split eig of the companion target
    gave a characteristic-polynomial error 1.6e-2) and [0.5] x 4 on a 4 x 2 plant."""
    for n, m, pole in ((10, 3, 0.3), (4, 2, 0.5)):
        A, B, _, traj = random_closed_loop(n, m, seed=2, K=20 * (n + m))
        p = place(traj, [pole] * n, method="two-step", verify=False)
        assert char_poly_error(A + B @ p.F, [pole] * n) <= 1e-8, (n, m)


def test_large_poles_are_not_uncontrollable():
    """Item 6: Target.from_poles raised UncontrollableError once |poles| >~ 10."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ddpp_opt.errors.UnstablePoleWarning)
        t = Target.from_poles([20.0, 21.0, 22.0, 23.5])
    np.testing.assert_allclose(np.sort(t.poles.real), [20, 21, 22, 23.5])


def test_stable_t_with_an_inactive_constraint_is_exactly_ls():
    _, _, _, traj = random_closed_loop(4, 1, seed=3, noise=1e-3)
    poles = spread_poles(np.random.default_rng(1), 4)
    a = place(traj, poles, method="ls")
    b = place(traj, poles, method="stable_t")
    assert b.info["active"] is False
    assert np.linalg.norm(b.F - a.F) <= 1e-12 * np.linalg.norm(a.F)


def test_normal_backend_falls_back_when_ill_conditioned():
    """Item 6: normal equations square cond X; above the threshold the exact compressed QR is
    used, so eta agrees with the dense backend."""
    A, B, _, traj = random_closed_loop(8, 1, seed=0)
    poles = spread_poles(np.random.default_rng(0), 8)
    kw = dict(realization="canonical", normalize=False, offset=False, verify=False)
    dense = place(traj, poles, method="ls", **kw)
    normal = place(traj, poles, method="ls", solver_options={"factorization": "normal"}, **kw)
    assert dense.cond_X > 1e5
    assert np.linalg.norm(normal.eta - dense.eta) <= 1e-9 * np.linalg.norm(dense.eta)


def test_singular_t_has_no_gain():
    """Item 6: a SINGULAR_T result kept a finite F while A and B were NaN."""
    _, _, _, traj = random_closed_loop(3, 1, seed=0)
    p = place(traj, [0.1, 0.2, 0.3], t_cond_max=1.0 + 1e-12, realization="canonical")
    assert p.status is Status.SINGULAR_T
    assert np.isnan(p.F).all() and np.isnan(p.A).all()


@pytest.mark.slow
def test_verdict_hit_rate_on_a_small_battery():
    """Item 4's acceptance on a slice of formulations/real-plants.toml (3 lightly damped or
    fast-sampled plants x 2 noise levels x 3 seeds, ls/tls in the dissertation's setting and with
    the defaults): every bad gain (true pole missed by > 0.1, or unstable) is not optimal, and at
    most 10 % of the good ones (<= 0.02) are flagged."""
    paper = {"realization": "canonical", "normalize": False, "offset": False}
    spec = {"title": "slice", "seeds": 3,
            "plants": ["two-mass-spring", "light-modes", "cartpole-fast"],
            "conditions": ["meas-1e-3", "meas-1e-2"],
            "methods": [{"label": "ls", "method": "ls"}, {"label": "tls", "method": "tls"},
                        {"label": "ls-paper", "method": "ls", **paper},
                        {"label": "tls-paper", "method": "tls", **paper}]}
    rows = bt.run_battery(spec)
    bad = [r for r in rows if r["bad"]]
    good = [r for r in rows if r["good"]]
    assert len(bad) >= 20 and len(good) >= 20  # both kinds are present
    assert all(r["status"] != "optimal" for r in bad), [r for r in bad if r["status"] == "optimal"]
    assert sum(r["status"] != "optimal" for r in good) <= 0.1 * len(good)


def test_evidence_fits_share_the_least_squares_r_factor():
    """fit_ls's R factor (R only, no Q) gives the model numpy's lstsq gives, and fit_iv's
    first stage read off it equals the one it fits itself."""
    from ddpp_opt import evidence

    A, B, _, traj = random_closed_loop(5, 2, seed=2, K=300)
    x, u = traj.x, traj.u
    ls = evidence.fit_ls(x, u)
    W = np.vstack([x[:, :-1], u])
    AB = np.linalg.lstsq(W.T, x[:, 1:].T, rcond=None)[0].T
    assert np.allclose(np.hstack([ls.A, ls.B]), AB, rtol=0, atol=1e-10)
    E = x[:, 1:] - AB @ W
    assert np.allclose(ls.sigma, E @ E.T / (W.shape[1] - W.shape[0]), rtol=1e-8, atol=1e-20)
    a, b = evidence.fit_iv(x, u, None, False, ls), evidence.fit_iv(x, u, None, False)
    assert np.allclose(a.A, b.A, rtol=0, atol=1e-12) and np.allclose(a.sigma, b.sigma)


def test_bottleneck_is_the_best_matchings_largest_distance():
    """evidence.bottleneck equals the brute-force minimum over all pairings of the largest
    distance (real and complex sets, ties included; and with up to two more elements in the
    second set, each of the first matched to a distinct one: the delayed plant's score)."""
    import itertools

    from ddpp_opt.evidence import bottleneck

    rng = np.random.default_rng(0)
    for trial in range(200):
        n = int(rng.integers(1, 6))
        a = rng.standard_normal(n) + 1j * rng.standard_normal(n) * (trial % 2)
        b = np.round(rng.standard_normal(n), 1 if trial % 3 == 0 else 8)
        brute = min(max(abs(a[i] - b[p[i]]) for i in range(n))
                    for p in itertools.permutations(range(n)))
        assert bottleneck(a, b) == pytest.approx(brute, rel=0, abs=1e-15)
        extra = np.concatenate([b, rng.standard_normal(trial % 3)])  # a partial matching
        brute = min(max(abs(a[i] - extra[p[i]]) for i in range(n))
                    for p in itertools.permutations(range(extra.size), n))
        assert bottleneck(a, extra) == pytest.approx(brute, rel=0, abs=1e-15)


def test_auto_keeps_each_channels_own_noise_estimate():
    """auto.eiv_noise_std: a channel whose estimate is not significant keeps it (raised to
    FLOOR x the largest significant one), instead of being set to the floor (the stress
    battery's failure 1: z = 3.7 with a real noise 16x the floor, docs/stress-battery.md)."""
    from ddpp_opt import auto

    s = np.array([4e-4, 1e-4, 1e-8, 0.0])  # variances
    z = np.array([12.0, evidence.NOISE_Z - 0.3, 0.5, 0.0])
    std = auto.eiv_noise_std(s, z)
    assert std[0] == pytest.approx(2e-2) and std[1] == pytest.approx(1e-2)  # its own
    assert std[2] == std[3] == pytest.approx(auto.FLOOR * 2e-2)  # the floor
    assert np.all(std > 0)
    none = auto.eiv_noise_std(s, np.zeros(4))  # nothing significant: the largest sets the floor
    assert none[0] == pytest.approx(2e-2) and none[3] == pytest.approx(auto.FLOOR * 2e-2)


def test_auto_gives_an_undetermined_channel_the_largest_significant_level():
    """auto.eiv_noise_std with standard errors: a channel that is not significant but within
    2 se of the largest significant estimate gets that level (up or down); a channel whose
    data exclude that level keeps its own estimate (floored)."""
    from ddpp_opt import auto

    s = np.array([4e-4, 0.0, 9e-4, 1e-8])
    z = np.array([12.0, 0.0, 1.5, 0.5])
    se = np.array([3e-5, 3e-4, 6e-4, 2e-8])  # 0 + 6e-4 and 9e-4 + 1.2e-3 reach 4e-4
    std = auto.eiv_noise_std(s, z, se)
    assert std[0] == std[1] == std[2] == pytest.approx(2e-2)  # channel 2 lowered from 3e-2
    assert std[3] == pytest.approx(auto.FLOOR * 2e-2)
    assert auto.undetermined(s, z, se).tolist() == [False, True, True, False]
    assert np.array_equal(auto.eiv_noise_std(s, z), auto.eiv_noise_std(s, z, None))
    assert not auto.undetermined(s, np.zeros(4), se).any()  # nothing significant
    # the data exclude the largest significant level (9e-4 - 2 x 2e-4 > 4e-4): its own
    high = auto.eiv_noise_std(s, z, np.array([3e-5, 3e-4, 2e-4, 2e-8]))
    assert high[2] == pytest.approx(3e-2) and high[1] == pytest.approx(2e-2)


def test_auto_on_a_channel_whose_noise_the_data_cannot_determine():
    """The hold-out battery of session 11 (formulations/real-plants-holdout2.toml): on the
    discrete plant with a pole at -0.95 state 4 hardly drives the others, so its lag-1 noise
    estimate is 0 (z = 0, true std 1.6e-3). eiv then treated it as nearly exact and auto's
    gain missed by 3.4e-3, 2.6x eiv's with the true noise (1.29e-3); with the largest
    significant level it is within 1.25x of it."""
    spec = bt.load_spec("formulations/real-plants-holdout2.toml")
    plant = next(p for p in spec.plants if p.name == "discrete-neg-pole")
    cond = next(c for c in spec.conditions if c.name == "meas-1e-3")
    case = bt.make_case(plant, cond, seed=4, burn_in=spec.burn_in)
    p = place(case.traj, case.poles, method="auto")
    assert "channels [3] undetermined" in p.info["auto"]
    true = place(case.traj, case.poles, method="eiv", noise_std=case.true_noise_std)
    assert case.score(p.F)[0] <= 1.25 * case.score(true.F)[0]


def _drawn_errors(fit, F, poles, draws):
    """The exact bottleneck pole error on each model evidence.sampled_miss draws (same seed)."""
    n, m = fit.B.shape

    def root(S):
        w, V = np.linalg.eigh((S + S.T) / 2)
        return V * np.sqrt(np.maximum(w, 0.0))

    Z = np.random.default_rng(0).standard_normal((draws, n, n + m))
    dT = root(fit.sigma) @ Z @ root(fit.ginv[: n + m, : n + m]).T
    lam = np.linalg.eigvals(fit.A + dT[:, :, :n] + (fit.B + dT[:, :, n:]) @ F)
    return np.array([evidence.bottleneck(l, poles) for l in lam])


@pytest.mark.parametrize("poles", [np.array([0.5 + 0.02j, 0.5 - 0.02j, 0.3, 0.31]),
                                   np.array([0.5, 0.5, 0.3, 0.3]),
                                   np.array([0.2, 0.4, 0.6, 0.8])])
def test_sampled_miss_is_the_exact_share_of_drawn_models_that_miss(poles):
    """evidence.sampled_miss decides each draw exactly (clustered poles included, where the
    lower bound of the bottleneck distance alone would vouch: the review of session 6), is 0 /
    1 without uncertainty, grows with the noise level and is reproducible."""
    from dataclasses import replace

    from ddpp_opt.realization import robust_gain

    _, _, _, traj = random_closed_loop(4, 2, seed=3, K=300, noise=1e-2)
    fit = evidence.fit_ls(traj.x, traj.u)
    F = robust_gain(fit.A, fit.B, poles)[0]
    for k in (0.5, 2.0, 8.0, 32.0):
        f = replace(fit, sigma=fit.sigma * k**2)
        exact = _drawn_errors(f, F, poles, 200)
        for tol in (0.05, 0.1, 0.2):
            assert evidence.sampled_miss(f, F, poles, tol, draws=200) == np.mean(exact > tol)
    off = robust_gain(fit.A, fit.B, poles - 0.15)[0]  # misses every pole by 0.15 on the fit
    tiny = replace(fit, sigma=fit.sigma * 1e-24)
    assert evidence.sampled_miss(tiny, off, poles, 0.1) == 1.0
    assert evidence.sampled_miss(tiny, off, poles, 0.2) == 0.0
    shares = [evidence.sampled_miss(replace(fit, sigma=fit.sigma * k**2), F, poles, 0.1)
              for k in (1.0, 4.0, 16.0, 64.0)]
    assert shares == sorted(shares) and shares[-1] > shares[0]
    assert evidence.sampled_miss(fit, F, poles, 0.1) == evidence.sampled_miss(fit, F, poles, 0.1)


def test_sampled_check_runs_only_near_the_threshold(monkeypatch):
    """evidence._resampled draws models only for a vouched verdict whose 3-sigma band is at
    least SAMPLE_FROM x VOUCH and whose pole error + band is at least SAMPLE_NEAR x VOUCH;
    further from the threshold no drawn model of seven batteries ever missed (evidence.py)."""
    calls = []
    monkeypatch.setattr(evidence, "sampled_miss", lambda *a, **k: calls.append(a) or 1.0)
    fit = evidence.fit_ls(*_window_for_sampling())
    F = np.zeros((fit.B.shape[1], fit.A.shape[0]))
    for err, band, sampled in ((0.01, 0.03, False), (0.03, 0.03, True), (0.04, 0.02, False),
                               (0.001, 0.024, False)):
        v = evidence.Verdict(False, "vouched", err, band, "ls", False, 0.5)
        out = evidence._resampled(v, fit, F, np.zeros(fit.A.shape[0]), evidence.VOUCH)
        assert evidence.near_threshold(v) is sampled and len(calls) == int(sampled)
        assert out.suspect is sampled  # the stub says every drawn model misses
        calls.clear()


def test_sampled_check_still_catches_the_lowest_tail_of_the_batteries():
    """The lowest pole error + band at which the sampled check found more than 1 % misses on
    the seven batteries (0.66 x VOUCH: the 15-sample batch reactor, measurement noise 1e-2 and
    process noise 1e-3, seed 1, tls): above SAMPLE_NEAR, so it is still checked and suspect."""
    spec = bt.load_spec("formulations/real-plants-mixed.toml")
    plant = next(p for p in spec.plants if p.name == "batch-reactor-15")
    cond = next(c for c in spec.conditions if c.name == "meas-1e-2+proc-1e-3")
    case = bt.make_case(plant, cond, 1, burn_in=spec.burn_in)
    p = place(case.traj, case.poles, method="tls")
    v = p.verdict
    assert evidence.SAMPLE_NEAR * evidence.VOUCH < v.pole_error + v.band < 0.7 * evidence.VOUCH
    assert p.status is Status.SUSPECT and "models drawn" in p.message


def _window_for_sampling():
    A, B = np.array([[0.9, 0.1], [0.0, 0.8]]), np.array([[0.0], [1.0]])
    u = np.random.default_rng(0).uniform(-1, 1, (1, 60))
    x = np.zeros((2, 61))
    for k in range(60):
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    return x, u


def test_verdict_does_not_vouch_for_a_heavy_tailed_miss():
    """The hold-out battery's scipy-tricky-b1 under process noise, seed 12: two-step's gain
    misses a true pole by 0.14; the first-order band (3 sigma 0.095 < 0.1) vouched for it
    (status optimal before the resampled check), the drawn models do not."""
    spec = bt.load_spec("formulations/real-plants-holdout.toml")
    plant = next(p for p in spec.plants if p.name == "scipy-tricky-b1")
    cond = next(c for c in spec.conditions if c.name == "proc-1e-3")
    case = bt.make_case(plant, cond, 12)
    p = place(case.traj, case.poles, method="two-step")
    assert bt.evaluate_gain(case.A, case.B, p.F, case.poles)[0] > 0.1  # bad on the true plant
    assert p.verdict.band < evidence.VOUCH  # the first-order band alone would vouch
    assert p.status is Status.SUSPECT and "models drawn" in p.message

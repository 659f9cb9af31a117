"""eiv on the Table 3.1 setup: solver timings, the comparison of all formulations, dlambda(A_d1).

Setup (section 3.3.2): the linear plant (3.31) (A1[3, 1] = 3.5399) under the initial gain
(3.35), x(0) = 0, v1 ~ U(-0.5, 0.5), window k = 50..450, target poles (3.33), measurement noise
with standard deviations [1e-3, 0, 0, 1e-4] (the printed sigma^2 read as sigma).

1. Timings of ``place(method="eiv")``: the one-time IPOPT build, the first solve and the
   re-solves (the solver is cached per problem size), for the default start (LS fit of (1.1)
   to the prefiltered window), the TLS + PF start, the previous window's estimate (warm, as in
   an online update) and ``A = B = 0``.
2. Medians [quartiles] of the Table 3.1 metrics over ``--seeds`` noise realisations for every
   formulation.
3. What limits dlambda(A_d1): the eigenvalue condition numbers kappa_j of the ideal closed loop
   ``A1 + B1 F*``, the first-order estimate ``max_j |w_j^T B1 dF v_j|`` (v_j, w_j^T the right
   and left eigenvectors) against the actual error, and the decay with the window length N.

Run:  python benchmarks/bench_eiv.py [--seeds 50] [--timing-seeds 30]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import ddpp_opt
from ddpp_opt import metrics, signals
from ddpp_opt.backends import casadi_ as cb
from ddpp_opt.identity import IdentityProblem, recover
from ddpp_opt.regression.eiv import EIV, eiv_fit, model_eta
from ddpp_opt.simulate import LinearPlant, simulate
from ddpp_opt.target import Target

A1 = np.array([[1, 0.1719, 0.0226, 0.0830], [0, 1.1722, 0.0113, 0.0944],
               [0, 3.5363, 0.1388, 1.0332], [0, 3.5399, 0.1386, 1.0336]])  # (3.31)
B1 = np.array([[0.0641], [-0.0094], [0.7131], [-0.1148]])
F1 = np.array([[1.5216, 124.181, 2.3915, 18.3089]])  # (3.35)
POLES = [6.0355e-5, 0.5253, 0.5745, 0.7630]  # (3.33)
NOISE = [1e-3, 0, 0, 1e-4]
START = 50
METHODS = {  # label: place() keywords
    "ls": dict(method="ls"),
    "tls": dict(method="tls"),
    "tls+pf": dict(method="tls", prefilter=6),
    "two-step": dict(method="two-step"),
    "two-step+pf": dict(method="two-step", prefilter=6),
    "iv": dict(method="iv"),
    "eiv": dict(method="eiv", noise_std=NOISE),
}


def trajectory(seed: int, N: int = 400) -> ddpp_opt.Trajectory:
    v = signals.uniform(1, N + 60, -0.5, 0.5, rng=seed)
    return simulate(LinearPlant(A1, B1, 0.1), F1, v, np.zeros(4), noise_std=NOISE,
                    rng=seed + 10_000)


def q(values: list[float]) -> str:
    lo, med, hi = np.percentile(values, [25, 50, 75])
    return f"{med:.3g} [{lo:.3g}, {hi:.3g}]"


def timings(seeds: range) -> None:
    print(f"\n1. eiv timings, Table 3.1 size (n = 4, m = 1, N = 400), {len(seeds)} windows "
          "(seconds; median [quartiles])")
    cb.clear_cache()
    t0 = time.perf_counter()
    ps = [ddpp_opt.place(trajectory(s), POLES, method="eiv", noise_std=NOISE, start=START,
                         length=400) for s in seeds]
    wall = time.perf_counter() - t0
    setup = [p.timings.setup for p in ps]
    build = setup[0] - float(np.median(setup[1:]))
    print(f"   build (once per size): {build:.3f}   first solve: {ps[0].timings.solve:.4f}   "
          f"place() wall for all {len(seeds)}: {wall:.2f}")
    print(f"   {'start':28s}{'re-solve (IPOPT)':>28s}{'iterations':>18s}{'place() total':>28s}")
    rows = {"LS + PF (default)": [(p.timings.solve, p.info["iterations"], p.timings.total)
                                  for p in ps[1:]]}
    t_init = [(ddpp_opt.place(trajectory(s), POLES, method="eiv", noise_std=NOISE, init="tls",
                              start=START, length=400)) for s in seeds[1:]]
    rows["TLS + PF"] = [(p.timings.solve, p.info["iterations"], p.timings.total) for p in t_init]
    form = EIV(noise_std=NOISE)
    warm, zero = [], []
    prev = None
    for s in seeds:
        problem = IdentityProblem.from_window(*trajectory(s).window(START, 400),
                                              Target.from_poles(POLES))
        X0, U0 = problem.raw
        if prev is not None:
            fit = eiv_fit(X0, U0, np.array(NOISE), *prev, exact_tol=form.exact_tol)
            warm.append((fit["result"].seconds, fit["result"].info["iterations"], np.nan))
            fit0 = eiv_fit(X0, U0, np.array(NOISE), np.zeros((4, 4)), np.zeros((4, 1)),
                           exact_tol=form.exact_tol)
            zero.append((fit0["result"].seconds, fit0["result"].info["iterations"], np.nan))
        fit = eiv_fit(X0, U0, np.array(NOISE), *form.initial_model(problem),
                      exact_tol=form.exact_tol)
        prev = fit["A"], fit["B"]
    rows["previous window's estimate"] = warm
    rows["A = B = 0"] = zero
    for label, r in rows.items():
        its = [x[1] for x in r]
        tot = q([x[2] for x in r]) if np.isfinite(r[0][2]) else "-"
        print(f"   {label:28s}{q([x[0] for x in r]):>28s}"
              f"{f'{np.median(its):.0f} [{min(its)}, {max(its)}]':>18s}{tot:>28s}")
    print(f"   solver cache: {cb.cache_info()}")


def comparison(seeds: range) -> None:
    print(f"\n2. Table 3.1 metrics over {len(seeds)} seeds: median [25 %, 75 %]")
    res: dict[str, list[dict[str, float]]] = {k: [] for k in METHODS}
    failed = dict.fromkeys(METHODS, 0)
    for s in seeds:
        traj = trajectory(s)
        for label, kw in METHODS.items():
            p = ddpp_opt.place(traj, POLES, start=START, length=400, **kw)
            if not p.ok:
                failed[label] += 1
            res[label].append(metrics.evaluate(p.F, p.A, p.B, A1, B1, POLES, h=0.1))
    print(f"   {'method':13s}" + "".join(f"{k:>30s}" for k in metrics.METRICS))
    for label, r in res.items():
        note = f"  ({failed[label]} failed)" if failed[label] else ""
        print(f"   {label:13s}" + "".join(f"{q([x[k] for x in r]):>30s}"
                                          for k in metrics.METRICS) + note)
    med = {k: {m: np.median([x[m] for x in r]) for m in metrics.METRICS} for k, r in res.items()}
    e, t = med["eiv"], med["tls+pf"]
    print("   eiv / tls+pf (medians): " + ", ".join(f"{m} {e[m] / t[m]:.3g}"
                                                  for m in metrics.METRICS))


def limits(seeds: range) -> None:
    print("\n3. What limits dlambda(A_d1)")
    tgt = Target.from_poles(POLES)
    F_star = recover(model_eta(A1, B1, tgt), tgt)[1]  # the exact gain for the true plant
    lam, V = np.linalg.eig(A1 + B1 @ F_star)
    W = np.linalg.inv(V)
    kappa = np.linalg.norm(W, axis=1) * np.linalg.norm(V, axis=0)
    order = np.argsort(lam.real)
    print("   eigenvalue condition numbers of A1 + B1 F*: " + ", ".join(
        f"{lam[j].real:.4g}: {kappa[j]:.0f}" for j in order) + f"; cond(V) = "
        f"{np.linalg.cond(V):.0f}; F* = {np.round(F_star, 3).tolist()}")
    print(f"   {'N':>6s}{'dA1':>30s}{'|dF| / |F*|':>30s}{'dlambda(A_d1)':>30s}"
          f"{'first-order estimate':>30s}")
    for N in (400, 1600, 6400):
        rows = []
        for s in seeds:
            p = ddpp_opt.place(trajectory(s, N), POLES, method="eiv", noise_std=NOISE,
                               start=START, length=N)
            dF = p.F - F_star
            rows.append((np.linalg.norm(p.A - A1, 2), np.linalg.norm(dF) / np.linalg.norm(F_star),
                         metrics.pole_error(A1, B1, p.F, POLES),
                         max(abs(W[j] @ B1 @ dF @ V[:, j]) for j in range(4))))
        cols = np.array(rows).T
        print(f"   {N:6d}" + "".join(f"{q(list(c)):>30s}" for c in cols))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--timing-seeds", type=int, default=30)
    ap.add_argument("--limit-seeds", type=int, default=10)
    args = ap.parse_args()
    timings(range(args.timing_seeds))
    comparison(range(args.seeds))
    limits(range(args.limit_seeds))


if __name__ == "__main__":
    main()

"""eiv: time against the window length N for both backends, Table 3.1 timings and accuracy.

0. eiv against N (issue 13): ``place(method="eiv")`` on n = 4, m = 1 closed-loop data with
   1e-3 measurement noise in every channel (``tests/problems.py:random_closed_loop``), for the
   ``structured`` (default) and ``casadi`` (IPOPT) backends. Every (backend, N, BLAS threads)
   cell runs in a fresh process: the first call there includes every lazy import and, for
   IPOPT, the symbolic build for this N; the next calls (new data, same N) are the median of
   ``--repeats``. ``solver`` is the formulation's own time (``Timings.setup + solve``: initial
   model, fit, model-based identity), ``place`` the wall time of the whole call (with the
   diagnostics of :func:`ddpp_opt.place`). ``dF`` is ``||F_structured - F_ipopt|| / ||F_ipopt||``
   on the same data.
1. Timings at the Table 3.1 size (n = 4, m = 1, N = 400, noise [1e-3, 0, 0, 1e-4]) for both
   backends and several starts: the default (LS fit of (1.1) to the prefiltered window), the
   TLS + PF start, the previous window's estimate (warm, as in an online update), A = B = 0.
2. Medians [quartiles] of the Table 3.1 metrics over ``--seeds`` noise realisations for every
   formulation, eiv on both backends.
3. What limits dlambda(A_d1): the eigenvalue condition numbers kappa_j of the ideal closed loop
   ``A1 + B1 F*``, the first-order estimate ``max_j |w_j^T B1 dF v_j|`` (v_j, w_j^T the right
   and left eigenvectors) against the actual error, and the decay with the window length N.

Setup of 1-3 (section 3.3.2): the linear plant (3.31) (A1[3, 1] = 3.5399) under the initial
gain (3.35), x(0) = 0, v1 ~ U(-0.5, 0.5), window k = 50..450, target poles (3.33), measurement
noise with standard deviations [1e-3, 0, 0, 1e-4] (the printed sigma^2 read as sigma).

Run:  python benchmarks/bench_eiv.py [--sections 0123] [--sizes 400,1000,...] [--threads default,1]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import ddpp_opt
from ddpp_opt import metrics, signals
from ddpp_opt.backends import casadi_ as cb
from ddpp_opt.backends.numpy_ import model_identity
from ddpp_opt.identity import IdentityProblem, recover
from ddpp_opt.regression.eiv import EIV, eiv_fit
from ddpp_opt.regression.eiv_structured import eiv_vp_fit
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
    "eiv (ipopt)": dict(method="eiv", backend="casadi", noise_std=NOISE),
}
BACKENDS = ("structured", "casadi")
TESTS = Path(__file__).resolve().parents[1] / "tests"


def trajectory(seed: int, N: int = 400) -> ddpp_opt.Trajectory:
    v = signals.uniform(1, N + 60, -0.5, 0.5, rng=seed)
    return simulate(LinearPlant(A1, B1, 0.1), F1, v, np.zeros(4), noise_std=NOISE,
                    rng=seed + 10_000)


def q(values: list[float]) -> str:
    lo, med, hi = np.percentile(values, [25, 50, 75])
    return f"{med:.3g} [{lo:.3g}, {hi:.3g}]"


# ------------------------------------------------------------------ 0. eiv against N


def worker(backend: str, N: int, repeats: int) -> None:
    """One sweep cell in this (fresh) process; prints one JSON line."""
    sys.path.insert(0, str(TESTS))
    from problems import random_closed_loop, spread_poles

    poles = spread_poles(np.random.default_rng(0), 4)
    data = [random_closed_loop(4, 1, seed, K=N, noise=1e-3)[3] for seed in range(repeats + 1)]
    out: dict = {"backend": backend, "N": N, "next_place": [], "next_solver": []}
    for i, traj in enumerate(data):
        t0 = time.perf_counter()
        p = ddpp_opt.place(traj, poles, method="eiv", backend=backend, noise_std=[1e-3] * 4)
        wall = time.perf_counter() - t0
        if i == 0:
            out.update(first_place=wall, first_solver=p.timings.setup + p.timings.solve,
                       F=p.F.tolist(), status=p.status.value,
                       iterations=p.info.get("iterations"))
        else:
            out["next_place"].append(wall)
            out["next_solver"].append(p.timings.setup + p.timings.solve)
    print(json.dumps(out))


def run_cell(backend: str, N: int, repeats: int, threads: str) -> dict:
    env = dict(os.environ)
    if threads != "default":
        env["OPENBLAS_NUM_THREADS"] = threads
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, __file__, "--worker", backend, str(N), str(repeats)],
                          capture_output=True, text=True, env=env, check=True)
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    res["process"] = time.perf_counter() - t0
    return res


def import_seconds(threads: str) -> float:
    """``import ddpp_opt`` in a fresh process (median of 3), to add to a first call."""
    env = dict(os.environ)
    if threads != "default":
        env["OPENBLAS_NUM_THREADS"] = threads
    code = "import time; t = time.perf_counter(); import ddpp_opt; print(time.perf_counter() - t)"
    return float(np.median([float(subprocess.run([sys.executable, "-c", code], env=env,
                                                 capture_output=True, text=True,
                                                 check=True).stdout) for _ in range(3)]))


def sweep(sizes: list[int], casadi_max: int, threads: list[str]) -> None:
    print("\n0. eiv against N: n = 4, m = 1, closed loop, 1e-3 noise in every channel; a fresh "
          "process per cell")
    print(f"   {'threads':>8s}{'backend':>12s}{'N':>8s}{'first: place s':>16s}"
          f"{'first: solver s':>17s}{'next: place ms':>16s}{'next: solver ms':>17s}"
          f"{'iter':>6s}{'dF':>10s}{'process s':>11s}")
    for th in threads:
        print(f"   {th}: import ddpp_opt in a fresh process: {import_seconds(th):.2f} s "
              f"(not in the first call)")
        res: dict[tuple[str, int], dict] = {}
        for N in sizes:
            for backend in BACKENDS:
                if backend == "casadi" and N > casadi_max:
                    continue
                repeats = 5 if N <= 10_000 else 2
                r = res[backend, N] = run_cell(backend, N, repeats, th)
                ref = res.get(("casadi", N))
                dF = (np.linalg.norm(np.subtract(res["structured", N]["F"], ref["F"]))
                      / np.linalg.norm(ref["F"])) if ref and ("structured", N) in res else None
                print(f"   {th:>8s}{backend:>12s}{N:8d}{r['first_place']:16.3f}"
                      f"{r['first_solver']:17.3f}{1e3 * np.median(r['next_place']):16.1f}"
                      f"{1e3 * np.median(r['next_solver']):17.1f}{r['iterations']!s:>6s}"
                      f"{'-' if dF is None else f'{dF:.1e}':>10s}{r['process']:11.2f}",
                      flush=True)
        for backend in BACKENDS:
            ns = sorted(N for b, N in res if b == backend)
            lo, hi = [N for N in ns if N >= 10_000][:1], ns[-1:]
            if lo and hi and hi[0] > lo[0]:
                a, b = res[backend, lo[0]], res[backend, hi[0]]
                print(f"   {th}, {backend}: N = {lo[0]} -> {hi[0]}: first call (place) x "
                      f"{b['first_place'] / a['first_place']:.1f}, next call (place) x "
                      f"{np.median(b['next_place']) / np.median(a['next_place']):.1f}, solver x "
                      f"{np.median(b['next_solver']) / np.median(a['next_solver']):.1f}")


# ------------------------------------------------------------------ 1. Table 3.1 timings


def timings(seeds: range) -> None:
    print(f"\n1. eiv timings, Table 3.1 size (n = 4, m = 1, N = 400), {len(seeds)} windows "
          "(seconds; median [quartiles]; this process, after section 0)")
    cb.clear_cache()
    for backend in BACKENDS:
        t0 = time.perf_counter()
        ps = [ddpp_opt.place(trajectory(s), POLES, method="eiv", backend=backend,
                             noise_std=NOISE, start=START, length=400) for s in seeds]
        wall = time.perf_counter() - t0
        print(f"   {backend}: first call: setup {ps[0].timings.setup:.4f}, solve "
              f"{ps[0].timings.solve:.4f}; place() wall for all {len(seeds)}: {wall:.2f}")
    print(f"   {'backend':12s}{'start':28s}{'fit':>28s}{'iterations':>16s}"
          f"{'place() total':>28s}")
    form = EIV(noise_std=NOISE)
    std = np.array(NOISE)
    for backend in BACKENDS:
        rows: dict[str, list[tuple[float, int, float]]] = {}
        for label, kw in (("LS + PF (default)", {}), ("TLS + PF", {"init": "tls"})):
            ps = [ddpp_opt.place(trajectory(s), POLES, method="eiv", backend=backend,
                                 noise_std=NOISE, start=START, length=400, **kw)
                  for s in seeds[1:]]
            rows[label] = [(p.timings.solve, p.info["iterations"], p.timings.total, p.ok)
                           for p in ps]
        warm, zero = [], []
        prev = None
        for s in seeds:
            problem = IdentityProblem.from_window(*trajectory(s).window(START, 400),
                                                  Target.from_poles(POLES))
            X0, U0 = problem.raw
            starts = [prev, (np.zeros((4, 4)), np.zeros((4, 1)))] if prev else []
            for out, st in zip((warm, zero), starts):
                t0 = time.perf_counter()
                if backend == "casadi":
                    fit = eiv_fit(X0, U0, std, *st, exact_tol=form.exact_tol)
                    its, ok = fit["result"].info["iterations"], fit["result"].status.ok
                else:
                    fit = eiv_vp_fit(X0, U0, std, *st, exact_tol=form.exact_tol)
                    its, ok = fit["iterations"], fit["status"].ok
                out.append((time.perf_counter() - t0, its, np.nan, ok))
            init = form.initial_model(problem)
            fit = (eiv_fit if backend == "casadi" else eiv_vp_fit)(
                X0, U0, std, *init, exact_tol=form.exact_tol)
            prev = fit["A"], fit["B"]
        rows["previous window's estimate"] = warm
        rows["A = B = 0"] = zero
        for label, r in rows.items():
            its = [x[1] for x in r]
            tot = q([x[2] for x in r]) if np.isfinite(r[0][2]) else "-"
            bad = sum(not x[3] for x in r)
            note = f"  ({bad} of {len(r)} did not converge)" if bad else ""
            print(f"   {backend:12s}{label:28s}{q([x[0] for x in r]):>28s}"
                  f"{f'{np.median(its):.0f} [{min(its)}, {max(its)}]':>16s}{tot:>28s}{note}")
    print(f"   IPOPT solver cache: {cb.cache_info()}")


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
    F_star = recover(model_identity(A1, B1, tgt), tgt)[1]  # the exact gain for the true plant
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
    ap.add_argument("--sections", default="0123", help="which sections to run, e.g. 0 or 012")
    ap.add_argument("--sizes", default="400,1000,3000,10000,30000,100000")
    ap.add_argument("--casadi-max", type=int, default=10_000,
                    help="largest N for IPOPT (its build grows faster than N)")
    ap.add_argument("--threads", default="default,1",
                    help="OPENBLAS_NUM_THREADS settings of the section-0 processes")
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--timing-seeds", type=int, default=30)
    ap.add_argument("--limit-seeds", type=int, default=10)
    ap.add_argument("--worker", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args.worker[0], int(args.worker[1]), int(args.worker[2]))
        return
    if "0" in args.sections:
        sweep([int(x) for x in args.sizes.split(",")], args.casadi_max,
              args.threads.split(","))
    if "1" in args.sections:
        timings(range(args.timing_seeds))
    if "2" in args.sections:
        comparison(range(args.seeds))
    if "3" in args.sections:
        limits(range(args.limit_seeds))


if __name__ == "__main__":
    main()

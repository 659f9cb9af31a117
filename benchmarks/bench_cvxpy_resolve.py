"""CVXPY-backend re-solves: naive fresh problems vs the library's cached problems.

For ``ls``, ``ridge`` and ``stable_t`` (eps = 1e-2: the LMI inactive; eps = 1: active) at
n = 4, m = 1, N = 400 (a random unstable plant under a stabilising gain, uniform excitation,
measurement noise 1e-3), over windows at different starts:

(a) naive: a fresh ``cp.Problem`` on the full nN x p matrix X of (1.17) for every window,
(b) the library's first solve (build + DPP compilation of the compressed p-sized problem),
(c) the library's re-solve for a new window: Clarabel on the library's own conic data
    (``path="direct"``, the default),
(d) the same re-solve on the reference path: CVXPY's ``Problem.solve`` on the cached DPP problem
    (``path="cvxpy"``: only Parameter values change),

each from an IdentityProblem whose X, U are already formed (the library's time includes the QR
factor R of [X U]). Medians with quartiles in milliseconds, split into setup (building,
compiling, parameter updates, numpy) and solve (the solver call); the ratios (a)/(c) and (d)/(c)
of the medians are measured in the same run. Solver: Clarabel with the library's tolerances for
all.

Run:  python benchmarks/bench_cvxpy_resolve.py [--quick]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny problems: BLAS threads only contend
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402

import cvxpy as cp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.signal import place_poles  # noqa: E402

from ddpp_opt import IdentityProblem, Target  # noqa: E402
from ddpp_opt.backends import cvxpy_  # noqa: E402
from ddpp_opt.backends.numpy_ import model_identity, two_step_model  # noqa: E402
from ddpp_opt.regression import LS, Ridge, StableT  # noqa: E402
from ddpp_opt.regression.stable_t import balanced_factors  # noqa: E402

n, m = 4, 1
POLES = [0.1, 0.2, 0.3, 0.4]
OPTS = cvxpy_.SOLVER_OPTIONS["CLARABEL"]


def data(windows: int, N: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A closed-loop record long enough for ``windows`` shifted windows of length N."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 1.1 / max(abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((n, m))
    F0 = -place_poles(A, B, [0.5, 0.55, 0.6, 0.65]).gain_matrix
    K = N + 5 * windows
    x, u = np.zeros((n, K + 1)), np.zeros((m, K))
    for k in range(K):
        u[:, k] = F0 @ x[:, k] + rng.uniform(-1, 1, m)
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    return x + 1e-3 * rng.standard_normal(x.shape), u


def naive(form, problem: IdentityProblem) -> tuple[float, float]:
    """Fresh CVXPY problem on the uncompressed X; returns (setup, solve) seconds."""
    t0 = time.perf_counter()
    X, U = problem.XU
    eta = cp.Variable(problem.p)
    obj = cp.sum_squares(X @ eta - U)
    cons = []
    if isinstance(form, Ridge):
        obj = obj + form.lam * cp.sum_squares(eta)
    if isinstance(form, StableT):
        T0 = model_identity(*two_step_model(problem), problem.target)[: n * n].reshape(n, n)
        Li, Ri = balanced_factors(T0)
        M = Li @ cp.reshape(eta[: n * n], (n, n), order="C") @ Ri
        cons = [M + M.T >> 2 * form.eps * np.eye(n)]
    prob = cp.Problem(cp.Minimize(obj), cons)
    t1 = time.perf_counter()
    prob.solve(solver="CLARABEL", **OPTS)
    t2 = time.perf_counter()
    return (t1 - t0) + prob.compilation_time, (t2 - t1) - prob.compilation_time


def library(form, problem: IdentityProblem) -> tuple[float, float]:
    sol = form.solve(problem, "cvxpy")
    if not sol.status.ok:
        raise RuntimeError(f"{form.name}: {sol.message}")
    return sol.setup, sol.solve


def measure(fn, form, problems: list[IdentityProblem], fresh: bool) -> np.ndarray:
    """(total, setup, solve) per repeat, each on its own window."""
    out = []
    for problem in problems:
        if fresh:
            cvxpy_.clear_cache()
        t0 = time.perf_counter()
        setup, solve = fn(form, problem)
        out.append((time.perf_counter() - t0, setup, solve))
    return np.array(out) * 1e3


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def cell(a: np.ndarray) -> str:
    q1, med, q3 = np.percentile(a[:, 0], [25, 50, 75])
    return (f"{med:7.2f} [{q1:6.2f},{q3:6.2f}] ({np.median(a[:, 1]):5.2f}/"
            f"{np.median(a[:, 2]):5.2f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (a few seconds)")
    ap.add_argument("--N", type=int, default=400, help="window length (default 400)")
    args = ap.parse_args()
    N, quick = args.N, args.quick
    reps = {"naive": 8, "first": 4, "resolve": 30} if quick else \
        {"naive": 40, "first": 15, "resolve": 200}
    x, u = data(max(reps.values()), N)
    target = Target.from_poles(POLES)

    def windows(count: int, offset: int) -> list[IdentityProblem]:
        probs = []
        for j in range(count):
            i = (offset + 5 * j) % (x.shape[1] - N - 1)
            pr = IdentityProblem.from_window(x[:, i:i + N + 1], u[:, i:i + N], target)
            pr.XU  # noqa: B018  (both approaches start from X, U)
            probs.append(pr)
        return probs

    probs = windows(reps["resolve"], 4)
    qr = np.median([_timed(lambda pr=pr: np.linalg.qr(np.column_stack(pr.XU), mode="r"))
                    for pr in probs]) * 1e3
    # stable_t at eps = 1e-2 keeps the LS solution here (the LMI is inactive: no SDP solved);
    # at eps = 1 the LMI is active and every window solves the SDP
    forms = [LS(), Ridge(lam=1e-3), StableT(eps=1e-2), StableT(eps=1.0)]
    print(f"n = {n}, m = {m}, N = {N}: p = {(n + m) * n} unknowns, X is {n * N} x {(n + m) * n}; "
          f"repeats: naive {reps['naive']}, first {reps['first']}, re-solve {reps['resolve']}")
    print("ms: median [q1, q3] (setup/solve medians)")
    head = f"{'method':13s} {'(a) naive fresh':>36s} {'(b) first solve':>36s} " \
           f"{'(c) re-solve':>36s} {'(d) re-solve, CVXPY':>36s} {'(a)/(c)':>8s} {'(d)/(c)':>8s}"
    print(head)
    print("-" * len(head))
    ratios = []
    for form in forms:
        library(form, windows(1, 0)[0])  # warm up imports and the cache
        a = measure(naive, form, windows(reps["naive"], 1), fresh=False)
        b = measure(library, form, windows(reps["first"], 2), fresh=True)
        library(form, windows(1, 3)[0])
        c = measure(library, form, windows(reps["resolve"], 4), fresh=False)
        cvxpy_.DEFAULT_PATH = "cvxpy"
        library(form, windows(1, 3)[0])
        d = measure(library, form, windows(reps["resolve"], 4), fresh=False)
        cvxpy_.DEFAULT_PATH = "auto"
        ratio = np.median(a[:, 0]) / np.median(c[:, 0])
        ratios.append(np.median(a[:, 0]) / (np.median(c[:, 0]) - qr))
        label = form.name if not isinstance(form, StableT) else f"{form.name} {form.eps:g}"
        print(f"{label:13s} {cell(a):>36s} {cell(b):>36s} {cell(c):>36s} {cell(d):>36s} "
              f"{ratio:7.1f}x {np.median(d[:, 0]) / np.median(c[:, 0]):7.1f}x")
    print(f"(c) includes the QR factor R of [X U] ({qr:.2f} ms, in setup); without it (a)/(c) is "
          + ", ".join(f"{f.name} {r:.1f}x" for f, r in zip(forms, ratios)), flush=True)


if __name__ == "__main__":
    main()

"""The solver registry: formulations pose problem kinds, solvers register for (kind, backend);
a new formulation or solver is one file plus one registration line, checked at import."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pytest
from problems import random_closed_loop

from ddpp_opt import Status, place
from ddpp_opt.errors import InvalidParameterError
from ddpp_opt.regression import (
    REGISTRY,
    Formulation,
    Kind,
    RegistrationError,
    Solution,
    register_formulation,
    register_solver,
)
from ddpp_opt.regression.kinds import LeastSquares
from ddpp_opt.regression.registry import _SOLVERS, FORMULATIONS, solvers


@pytest.fixture
def clean_registry():
    """Undo the registrations a test makes."""
    forms, solv = dict(FORMULATIONS), dict(_SOLVERS)
    yield
    FORMULATIONS.clear()
    FORMULATIONS.update(forms)
    _SOLVERS.clear()
    _SOLVERS.update(solv)


def test_every_builtin_pair_has_a_solver():
    registered = solvers()
    for name, cls in REGISTRY.items():
        assert cls.backends == tuple(cls.poses), name
        for backend, kind in cls.poses.items():
            assert (kind, backend) in registered, (name, backend)


def test_a_toy_formulation_and_solver_run_through_place(clean_registry):
    """One solver (a toy backend for the least-squares kind: plain lstsq on the R factor) and
    one formulation (least squares posed on it and on numpy), each one registration line."""

    @register_solver(Kind.LEAST_SQUARES, "toy", options={"scale": float})
    def toy_lstsq(posed: LeastSquares, options: Mapping[str, Any]) -> Solution:
        R, p = posed.problem.R, posed.problem.p
        eta = np.linalg.lstsq(R[:p, :p], R[:p, p], rcond=None)[0]
        return Solution(eta * options.get("scale", 1.0), message="solved by the toy")

    @register_formulation
    @dataclass(frozen=True)
    class Toy(Formulation):
        name: ClassVar[str] = "toy-ls"
        poses: ClassVar[Mapping[str, Kind]] = {"toy": Kind.LEAST_SQUARES,
                                               "numpy": Kind.LEAST_SQUARES}

        def pose(self, problem, backend):
            return LeastSquares(problem)

    _, _, _, traj = random_closed_loop(3, 1, seed=2)
    poles = [0.1, 0.2, 0.3]
    ref = place(traj, poles, method="ls")
    toy = place(traj, poles, method="toy-ls")
    assert toy.status is Status.OPTIMAL and toy.backend == "toy"
    assert toy.message.startswith("solved by the toy")
    assert np.allclose(toy.F, ref.F, rtol=1e-8)
    same = place(traj, poles, method="toy-ls", backend="numpy")  # the numpy solver of the kind
    assert np.array_equal(same.eta, ref.eta)
    assert place(traj, poles, method="toy-ls", solver_options={"scale": 1.0}).ok
    with pytest.raises(InvalidParameterError, match="solver_options: unknown option"):
        place(traj, poles, method="toy-ls", solver_options={"factorization": "normal"})
    with pytest.raises(InvalidParameterError, match="'toy-ls' does not support backend 'cvxpy'"):
        place(traj, poles, method="toy-ls", backend="cvxpy")


def test_a_broken_declaration_raises_at_registration(clean_registry):
    with pytest.raises(RegistrationError, match=r"no solver is registered for \(conic, 'numpy'\)"):
        @register_formulation
        @dataclass(frozen=True)
        class Broken(Formulation):
            name: ClassVar[str] = "broken"
            poses: ClassVar[Mapping[str, Kind]] = {"numpy": Kind.CONIC}
    assert "broken" not in REGISTRY
    with pytest.raises(RegistrationError, match="declares no"):
        register_formulation(type("Empty", (Formulation,), {"name": "empty"}))


def test_a_pose_of_another_kind_raises():
    from ddpp_opt.regression import TLS
    from ddpp_opt.regression.kinds import TLSSubspace

    @dataclass(frozen=True)
    class Liar(TLS):
        poses: ClassVar[Mapping[str, Kind]] = {"numpy": Kind.LEAST_SQUARES}

        def pose(self, problem, backend):
            return TLSSubspace(problem)

    _, _, _, traj = random_closed_loop(2, 1, seed=0)
    with pytest.raises(RegistrationError, match="returned a tls-subspace problem"):
        place(traj, [0.1, 0.2], method=Liar())


def test_a_second_solver_for_a_pair_raises(clean_registry):
    with pytest.raises(RegistrationError, match="already registered"):
        register_solver(Kind.LEAST_SQUARES, "numpy")(lambda posed, options: Solution(None))


def test_import_checks_the_declarations():
    """The built-in formulations are checked when ddpp_opt.regression is imported."""
    code = ("import ddpp_opt.regression as r, ddpp_opt.regression.registry as g; "
            "print(sorted(r.REGISTRY) == sorted(g.FORMULATIONS), len(g.solvers()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split()[0] == "True"

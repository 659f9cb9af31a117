"""The stress battery's plants (formulations/real-plants-stress.toml, docs/stress-battery.md):
every new catalogue entry is controllable, its LQR initial gain stabilizes it, and the
original plants are untouched."""

from __future__ import annotations

import numpy as np
import pytest

from ddpp_opt import battery as bt
from ddpp_opt.battery import plants as bp

STRESS = ["dc-motor-servo", "three-mass-chain", "b747-longitudinal", "ball-beam",
          "planar-quadrotor", "three-tank", "maglev-fast", "random-8x3"]
SHAPES = {"dc-motor-servo": (3, 1), "three-mass-chain": (6, 1), "b747-longitudinal": (4, 1),
          "ball-beam": (4, 1), "planar-quadrotor": (6, 2), "three-tank": (3, 2),
          "maglev-fast": (3, 1), "random-8x3": (8, 3)}


def _ctrb_rank(A: np.ndarray, B: np.ndarray) -> int:
    n = A.shape[0]
    C = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n)])
    # scale the columns: the blocks of the chains differ by orders of magnitude
    C = C / np.linalg.norm(C, axis=0, keepdims=True)
    return int(np.linalg.matrix_rank(C, tol=1e-10))


def test_stress_plants_are_in_the_catalogue() -> None:
    assert set(STRESS) <= set(bt.PLANTS)
    assert bt.PLANTS[: 12] == ("batch-reactor", "batch-reactor-15", "two-mass-spring",
                               "light-modes", "cartpole-fast", "random-6x2", "scipy-real",
                               "scipy-car", "scipy-car-5", "scipy-tricky-b1", "scipy-mc-6x5",
                               "scipy-big-11x10")


@pytest.mark.parametrize("name", STRESS)
@pytest.mark.parametrize("h", [None, "spec"])
def test_stress_plant_controllable_and_lqr_stabilizing(name: str, h: str | None) -> None:
    spec = bt.load_spec("formulations/real-plants-stress.toml")
    entry = {p.name: p for p in spec.plants}[name]
    p = entry if h == "spec" else bt.make_plant(name)
    assert (p.n, p.m) == SHAPES[name]
    assert _ctrb_rank(p.A, p.B) == p.n
    assert np.max(np.abs(np.linalg.eigvals(p.A + p.B @ p.F0))) < 1
    assert np.max(np.abs(p.poles)) < 1 and p.poles.size == p.n
    poles = np.sort_complex(p.poles)
    np.testing.assert_allclose(poles, np.sort_complex(np.conj(poles)), atol=1e-12)


def test_random_6x2_unchanged_and_8x3_seeded() -> None:
    for seed in (0, 7):
        A, B = bp._random(seed=seed)
        p = bt.make_plant("random-6x2", seed=seed)
        np.testing.assert_array_equal(p.A, A)
        np.testing.assert_array_equal(p.B, B)
    p = bt.make_plant("random-8x3", seed=3)
    assert abs(np.max(np.abs(np.linalg.eigvals(p.A))) - 1.02) < 1e-12
    assert not np.allclose(p.A, bt.make_plant("random-8x3", seed=4).A)


def test_stress_spec_size() -> None:
    spec = bt.load_spec("formulations/real-plants-stress.toml")
    assert {p.name for p in spec.plants} == set(STRESS)
    n_rows = len(spec.plants) * len(spec.conditions) * 10
    assert n_rows * len(spec.verdict_labels) >= 250
    assert spec.auto_label == "auto"

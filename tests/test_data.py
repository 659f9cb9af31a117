"""Trajectory: windows (1.9)-(1.10), NPZ and CSV round trips, validation."""

from __future__ import annotations

import numpy as np
import pytest

from ddpp_opt import Trajectory, load
from ddpp_opt.data import load_csv
from ddpp_opt.errors import DimensionError, InvalidParameterError, NonFiniteError


@pytest.fixture
def traj():
    rng = np.random.default_rng(0)
    return Trajectory(rng.standard_normal((3, 11)), rng.standard_normal((2, 10)),
                      v=rng.standard_normal((2, 10)), h=0.1, x_true=rng.standard_normal((3, 11)),
                      state_names=["a", "b", "c"], input_names=["u1", "u2"], meta={"seed": 0})


def test_window_is_1_9_and_1_10(traj):
    X0, U0 = traj.window(2, 5)
    assert X0.shape == (3, 6) and U0.shape == (2, 5)
    for j in range(6):  # X0 = [x0(i) x0(i+1) ... x0(i+N)]: consecutive (the print's i+2 is a typo)
        assert np.array_equal(X0[:, j], traj.x[:, 2 + j])
    for j in range(5):
        assert np.array_equal(U0[:, j], traj.u[:, 2 + j])
    X0, U0 = traj.window(4)
    assert U0.shape == (2, 6) and X0.shape == (3, 7)


def test_slice_keeps_samples_aligned(traj):
    sub = traj.slice(2, 7)
    assert sub.K == 5 and sub.x.shape == (3, 6)
    assert np.array_equal(sub.x, traj.x[:, 2:8]) and np.array_equal(sub.u, traj.u[:, 2:7])
    assert np.array_equal(sub.v, traj.v[:, 2:7]) and np.array_equal(sub.x_true, traj.x_true[:, 2:8])
    assert sub.h == traj.h and sub.state_names == traj.state_names
    with pytest.raises(InvalidParameterError, match="stop"):
        traj.slice(5, 5)


def test_window_errors(traj):
    with pytest.raises(InvalidParameterError, match=r"start: expected an integer in \[0, 9\]"):
        traj.window(10)
    with pytest.raises(InvalidParameterError, match=r"length: expected an integer in \[1, 8\]"):
        traj.window(2, 9)
    with pytest.raises(InvalidParameterError, match="start: expected an integer"):
        traj.window(1.5)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_round_trip(traj, tmp_path, suffix):
    back = load(traj.save(tmp_path / f"t{suffix}"))
    for name in ("x", "u", "v", "x_true"):
        assert np.allclose(getattr(back, name), getattr(traj, name), rtol=0, atol=0), name
    assert back.h == pytest.approx(0.1)
    assert back.state_names == ("a", "b", "c") and back.input_names == ("u1", "u2")
    if suffix == ".npz":
        assert back.meta == {"seed": 0}


def test_npz_has_no_pickle(traj, tmp_path):
    path = traj.save(tmp_path / "t.npz")
    with np.load(path, allow_pickle=False) as z:  # would raise if an object array were stored
        assert set(z.files) >= {"x", "u", "v", "x_true", "h"}


def test_csv_without_prefixes(tmp_path):
    path = tmp_path / "log.csv"
    path.write_text("time,theta,omega,volt\n0,1,2,0.5\n0.01,1.5,2.5,0.25\n0.02,2,3,\n")
    t = load_csv(path, states=["theta", "omega"], inputs=["volt"])
    assert t.x.shape == (2, 3) and np.allclose(t.u, [[0.5, 0.25]])
    with pytest.raises(InvalidParameterError, match=r"x: column\(s\) \['theta2'\] not in CSV"):
        load_csv(path, states=["theta2"], inputs=["volt"])
    with pytest.raises(InvalidParameterError, match="needs state and input columns"):
        load_csv(path)


def test_dropped_samples_are_nan(tmp_path):
    path = tmp_path / "drop.csv"
    path.write_text("x:a,u:v\n1,0.5\n,0.1\n3,\n")
    t = load(path)
    assert np.isnan(t.x[0, 1]) and t.K == 2


@pytest.mark.parametrize("kwargs,exc,match", [
    ({"x": np.zeros((2, 5)), "u": np.zeros((1, 5))}, DimensionError, "u: expected 4 columns"),
    ({"x": np.zeros(5), "u": np.zeros((1, 4))}, DimensionError, "x: expected a 2-D array"),
    ({"x": np.zeros((2, 1)), "u": np.zeros((1, 0))}, DimensionError, "at least 2 samples"),
    ({"x": np.full((2, 3), np.inf), "u": np.zeros((1, 2))}, NonFiniteError, "x: expected finite"),
    ({"x": np.zeros((2, 3)), "u": [[np.nan, 0]]}, NonFiniteError, "u: expected finite"),
    ({"x": np.zeros((2, 3)), "u": [["a", "b"]]}, InvalidParameterError, "u: expected a real"),
    ({"x": np.zeros((2, 3)), "u": np.zeros((1, 2)), "h": -1.0}, InvalidParameterError, "h: "),
    ({"x": np.zeros((2, 3)), "u": np.zeros((1, 2)), "state_names": ["a"]}, DimensionError,
     "state_names: expected 2 names"),
])
def test_trajectory_validation(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        Trajectory(**kwargs)


def test_arrays_are_read_only(traj):
    with pytest.raises(ValueError):
        traj.x[0, 0] = 1.0


def test_bad_paths(tmp_path, traj):
    with pytest.raises(InvalidParameterError, match="path: expected a .npz or .csv"):
        traj.save(tmp_path / "t.txt")
    with pytest.raises(InvalidParameterError, match="cannot read"):
        load(tmp_path / "missing.npz")

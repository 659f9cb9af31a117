"""Units: the placement is computed on normalized data and mapped back (invariance by construction).

A change of units ``x = D_x x~``, ``u = D_u u~`` (diagonal, positive) maps the plant to
``A~ = D_x^-1 A D_x``, ``B~ = D_x^-1 B D_u``, ``c~ = D_x^-1 c`` and a gain to
``F = D_u F~ D_x^-1``; the closed-loop poles do not change. Least squares on the identity is
invariant under such a change, but TLS (3.7)-(3.8), ``two-step`` (``place_poles`` chooses the
eigenvectors in the given coordinates) and the model-based identity behind ``eiv``,
``stable_t`` and the ridge prior are not (issue 11 measured 7 lost digits for TLS under
``S = diag(1e-6, 1, 1, 1e3)``). :func:`ddpp_opt.place` therefore divides every channel by its
rms over the window, so the normalized data, and hence every formulation's answer in the
user's units, are the same whatever units the channels are in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Scaling"]


@dataclass(frozen=True)
class Scaling:
    """Per-channel scales: ``x = x_scale * x~`` and ``u = u_scale * u~`` (row-wise).

    Attributes
    ----------
    x_scale : ndarray, shape (n,)
    u_scale : ndarray, shape (m,)
    """

    x_scale: np.ndarray
    u_scale: np.ndarray

    @classmethod
    def identity(cls, n: int, m: int) -> Scaling:
        """No scaling."""
        return cls(np.ones(n), np.ones(m))

    @classmethod
    def from_window(cls, X0: np.ndarray, U0: np.ndarray, *, centre: bool,
                    common_input: bool) -> Scaling:
        """The rms of every channel over the window (about its mean when ``centre``).

        A channel that does not move keeps scale 1 (the rank test (4.1) then rejects the
        window). ``common_input=True`` uses one scale for all inputs (their geometric mean):
        a scalar input scaling leaves every reference model (A_d, B_d) valid, a per-channel
        one only the block-diagonal ones of :meth:`Target.from_poles`.
        """

        def rms(a: np.ndarray) -> np.ndarray:
            a = a - a.mean(axis=1, keepdims=True) if centre else a
            r = np.sqrt(np.mean(a * a, axis=1))
            return np.where(np.isfinite(r) & (r > 0), r, 1.0)

        su = rms(U0)
        if common_input:
            su = np.full(su.shape, float(np.exp(np.mean(np.log(su)))))
        return cls(rms(X0), su)

    @property
    def trivial(self) -> bool:
        """True when every scale is 1."""
        return bool(np.all(self.x_scale == 1.0) and np.all(self.u_scale == 1.0))

    def data(self, X0: np.ndarray, U0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x~, u~)`` of a window."""
        return X0 / self.x_scale[:, None], U0 / self.u_scale[:, None]

    def gain(self, F_internal: np.ndarray) -> np.ndarray:
        """``F = D_u F~ D_x^-1`` in the user's units."""
        return self.u_scale[:, None] * F_internal / self.x_scale[None, :]

    def gain_internal(self, F: np.ndarray) -> np.ndarray:
        """``F~ = D_u^-1 F D_x`` from a gain in the user's units."""
        return F * self.x_scale[None, :] / self.u_scale[:, None]

    def model(self, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` in the user's units from the internal ``(A~, B~)``."""
        sx, su = self.x_scale, self.u_scale
        return sx[:, None] * A / sx[None, :], sx[:, None] * B / su[None, :]

    def model_internal(self, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(A~, B~)`` from a model in the user's units."""
        sx, su = self.x_scale, self.u_scale
        return A * sx[None, :] / sx[:, None], B * su[None, :] / sx[:, None]

    def states(self, x: np.ndarray) -> np.ndarray:
        """A state vector (or the state rows of a matrix) in the user's units."""
        return self.x_scale.reshape((-1,) + (1,) * (np.ndim(x) - 1)) * x

    def inputs(self, u: np.ndarray) -> np.ndarray:
        """An input vector in the user's units."""
        return self.u_scale.reshape((-1,) + (1,) * (np.ndim(u) - 1)) * u

"""The deterministic terms of the model: the constant, the trend and steps of the constant, as
rows over the window, and their projection out of the data (Frisch-Waugh; used by
:meth:`ddpp_opt.identity.IdentityProblem.from_window`, ``eiv`` and :func:`ddpp_opt.place`'s
equilibrium)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["centred", "step_names", "term_rows"]


def step_names(count: int) -> tuple[str, ...]:
    """The window-factor names ``"s1"`` ... of ``count`` steps of the constant
    (:meth:`ddpp_opt.window_qr.WindowQR.with_step`; the model terms of
    :func:`ddpp_opt.evidence.terms_of`)."""
    return tuple(f"s{i}" for i in range(1, count + 1))


def term_rows(N: int, offset: int, steps: Sequence[int] = ()) -> np.ndarray:
    """The rows (columns k = 0 ... N-1) of the deterministic terms: ``1`` and ``k / N``, the
    first ``offset`` of them, then a step ``[k >= kb]`` per sample kb of ``steps`` (a constant
    that changes mid-window: :func:`ddpp_opt.structure.steps_in`)."""
    k = np.arange(N)
    rows = [np.ones(N), k / N][:offset] + [(k >= kb).astype(float) for kb in steps]
    return np.vstack(rows) if rows else np.zeros((0, N))


def centred(arrays: Sequence[np.ndarray], offset: int, terms: np.ndarray | None = None
            ) -> list[np.ndarray]:
    """The rows of each array (channels x time) with the offset's terms projected out: the
    mean (``offset`` 1) or the least-squares line ``a + b k`` (2, the trend; Frisch-Waugh);
    ``terms``: the rows to project out instead (:func:`term_rows` with steps)."""
    if terms is None and offset <= 1:
        return [a - a.mean(axis=1, keepdims=True) if offset else a for a in arrays]
    N = arrays[0].shape[1]
    Q = np.linalg.qr(term_rows(N, offset).T if terms is None else terms.T)[0]
    return [a - (a @ Q) @ Q.T for a in arrays]

"""Exception and warning classes of ddpp_opt.

Every error the library raises on purpose derives from :class:`DDPPError`; each subclass also
derives from the built-in exception a numpy/scipy user would expect (``ValueError`` for bad
input, ``RuntimeError`` for a solver crash), so ``except ValueError`` keeps working.

Policy: an inaccurate solve is a warning, an infeasible or ill-posed problem is a
status on the result, a solver crash raises :class:`SolverError`.
"""

from __future__ import annotations


class DDPPError(Exception):
    """Base class of all errors raised by ddpp_opt."""


class DimensionError(DDPPError, ValueError):
    """An array has the wrong number of dimensions or an inconsistent shape."""


class InvalidParameterError(DDPPError, ValueError):
    """A parameter has a wrong type, value or range, or names nothing known."""


class NonFiniteError(InvalidParameterError):
    """An input array holds NaN or infinite values."""


class RankDeficientError(DDPPError, ValueError):
    """The data window is not rich enough: rank test (4.1) fails."""


class UncontrollableError(DDPPError, ValueError):
    """A pair (A, B) that must be controllable is not."""


class IllPosedError(DDPPError, ValueError):
    """The regression has no usable solution (singular T, TLS with V22 ~ 0, infeasible, ...).

    Raised only when the caller asks for it (``place(..., raise_on_failure=True)`` or
    :meth:`Placement.raise_for_status`); otherwise the condition is a status on the result.
    """


class SolverError(DDPPError, RuntimeError):
    """A numerical solver failed unexpectedly (crash, missing solver, LAPACK failure)."""


class SpecError(DDPPError, ValueError):
    """A study or run specification (TOML) is invalid; the message names the key."""


class DDPPWarning(UserWarning):
    """Base class of all warnings issued by ddpp_opt."""


class UnstablePoleWarning(DDPPWarning):
    """A prescribed pole lies on or outside the unit circle."""


class InaccurateSolutionWarning(DDPPWarning):
    """A solver reports a solution of reduced accuracy."""

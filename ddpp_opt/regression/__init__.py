"""Regression formulations of the identity and their registry.

Adding a formulation = one new file with a :class:`Formulation` subclass + one line in
``REGISTRY``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from ..errors import DDPPError, InvalidParameterError
from .base import Formulation, Solution
from .eiv import EIV
from .iv import IV
from .ls import LS
from .ridge import Ridge
from .stable_t import StableT
from .tls import TLS
from .two_step import TwoStep

__all__ = ["EIV", "IV", "LS", "REGISTRY", "TLS", "Formulation", "Ridge", "Solution", "StableT",
           "TwoStep", "resolve"]

REGISTRY: dict[str, type[Formulation]] = {
    LS.name: LS,
    TLS.name: TLS,
    TwoStep.name: TwoStep,
    Ridge.name: Ridge,
    StableT.name: StableT,
    EIV.name: EIV,
    IV.name: IV,
}


def resolve(method: str | Formulation, options: dict[str, Any] | None = None) -> Formulation:
    """Return the formulation for a registry name (with options) or an instance.

    Raises
    ------
    InvalidParameterError
        Unknown name (the message lists the valid ones), unknown or bad options, or options
        given together with an instance.
    """
    options = dict(options or {})
    if isinstance(method, Formulation):
        if options:
            raise InvalidParameterError(
                f"options: {sorted(options)} given with a formulation instance; set them on "
                f"the instance instead")
        return method
    if not isinstance(method, str) or method not in REGISTRY:
        raise InvalidParameterError(
            f"method: unknown formulation {method!r}; valid: {', '.join(sorted(REGISTRY))}")
    cls = REGISTRY[method]
    valid = sorted(f.name for f in dataclasses.fields(cls))
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise InvalidParameterError(
            f"options: unknown option(s) {unknown} for method '{method}'; valid: "
            f"{', '.join(valid) if valid else '(none)'}")
    try:
        return cls(**options)
    except DDPPError:
        raise
    except (TypeError, ValueError) as exc:  # a value of the wrong type deep in a validator
        raise InvalidParameterError(
            f"options: invalid value(s) {options!r} for method '{method}': {exc}") from exc

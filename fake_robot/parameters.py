"""The checks every frozen parameter dataclass of the simulator makes on construction.

:class:`fake_robot.physics_config.PhysicsConfig`, :class:`fake_robot.patient.PatientConfig` and
:class:`fake_robot.realism.Realism` are read from YAML and from keyword arguments; each calls
:func:`check_numbers` first and then checks its own ranges.
"""

from __future__ import annotations

import math
from dataclasses import fields
from numbers import Real
from typing import Any

__all__ = ["check_numbers"]


def check_numbers(parameters: Any, what: str, minimum: float | None = None) -> None:
    """Turn a dataclass's list values into tuples and check that its numbers are finite.

    Parameters
    ----------
    parameters : dataclass instance
        Frozen; YAML gives lists, which become tuples so that it stays hashable and immutable.
        ``None``, booleans and strings are left alone; every other value (a number or a tuple of
        numbers) must be finite (and at least ``minimum``, if given).
    what : str
        The kind of parameter, first word of the error message (``"physics"``, ``"patient"``).
    minimum : float, optional
        Least value of every number.

    Raises
    ------
    ValueError
        Naming the first field with a value that is not a finite number (or below ``minimum``).
    """
    for field in fields(parameters):
        value = getattr(parameters, field.name)
        if isinstance(value, list):
            value = tuple(value)
            object.__setattr__(parameters, field.name, value)
        if value is None or isinstance(value, bool | str):
            continue
        values = value if isinstance(value, tuple) else (value,)
        if not all(
            isinstance(v, Real) and math.isfinite(v) and (minimum is None or float(v) >= minimum)
            for v in values
        ):
            bound = "" if minimum is None else f" and >= {minimum:g}"
            raise ValueError(f"{what} {field.name} must be finite{bound}, got {value!r}")

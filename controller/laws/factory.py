"""Build a learning law from its name and a parameter mapping as loaded from YAML.

Keys are the field names of :class:`UchailcParams` or :class:`MfailcParams`; a missing key takes
the default. YAML lists become tuples (per-joint gains, the weights ``alpha`` and ``mu``). Every
error is a ``ValueError`` whose message starts with the offending key.

Example (YAML)::

    law: uchailc
    params: {phi1: 1.0, psi1: 0.75, beta4: [0.9, 0.9, 0.9, 0.8, 0.9, 0.9, 0.9], shift: 1}
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from controller.laws.mfailc import Mfailc
from controller.laws.parameters import MfailcParams, UchailcParams, field_names
from controller.laws.state import LearningLaw
from controller.laws.uchailc import Uchailc

LAW_NAMES = ("uchailc", "mfailc")


def _as_field_value(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def params_from_config(name: str, params: Mapping[str, Any]) -> UchailcParams | MfailcParams:
    """The parameter set of the law ``name`` ("uchailc" or "mfailc") from a mapping.

    Raises
    ------
    ValueError
        If the name is unknown, a key is unknown, or a value is out of range; the message starts
        with the name of the key (or "law" for the name).
    """
    if name not in LAW_NAMES:
        raise ValueError(f"law: expected one of {', '.join(LAW_NAMES)}, got {name!r}")
    params_type = UchailcParams if name == "uchailc" else MfailcParams
    known = field_names(params_type)
    for key in params:
        if key not in known:
            raise ValueError(f"{key}: unknown parameter of {name}; known: {', '.join(known)}")
    values = {key: _as_field_value(value) for key, value in params.items()}
    return params_type(**values)


def law_from_config(name: str, params: Mapping[str, Any], n_joints: int) -> LearningLaw:
    """Make the law ``name`` ("uchailc" or "mfailc") with ``params`` for n_joints columns.

    Raises
    ------
    ValueError
        As :func:`params_from_config`, and if a per-joint value does not have n_joints entries.
    """
    if isinstance(n_joints, bool) or not isinstance(n_joints, int) or n_joints < 1:
        raise ValueError(f"n_joints: expected a positive integer, got {n_joints!r}")
    parsed = params_from_config(name, params)
    if isinstance(parsed, UchailcParams):
        return Uchailc(parsed, n_joints)
    return Mfailc(parsed, n_joints)

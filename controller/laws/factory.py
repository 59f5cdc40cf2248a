"""The registry of learning laws: name -> parameter type -> law type, and the one way to build one.

:data:`LAWS` is the only list of the laws the project knows. The configuration schema
(``session.law``, the ``laws:`` section), the choices of ``kst-ctl run --law`` and ``kst-demo
--law``, the daemon's ``run`` command, the start-up parameter check and the Theorem 1-2 report
all derive from it. Adding a law is its own module (a parameter dataclass that validates itself
in ``__post_init__`` and a class with the :class:`~controller.laws.state.LearningLaw` methods)
plus one entry here::

    "noilc": LawSpec(NoilcParams, Noilc, None, "norm-optimal ILC"),

Keys of a parameter mapping are the field names of the parameter type; a missing key takes the
default. YAML lists become tuples (per-joint gains, the weights ``alpha`` and ``mu``). Every error
is a ``ValueError`` whose message starts with the offending key.

Example (YAML)::

    law: uchailc
    params: {phi1: 1.0, psi1: 0.75, beta4: [0.9, 0.9, 0.9, 0.8, 0.9, 0.9, 0.9], shift: 1}
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, is_dataclass
from typing import Any

from controller.laws.mfailc import Mfailc
from controller.laws.noilc import Noilc, NoilcParams
from controller.laws.parameters import CompensatedUchailcParams, MfailcParams, UchailcParams
from controller.laws.state import LearningLaw
from controller.laws.theorems import (
    PlantBounds,
    TheoremCondition,
    mfailc_conditions,
    uchailc_conditions,
)
from controller.laws.uchailc import Uchailc

__all__ = [
    "LAWS",
    "LAW_NAMES",
    "LawSpec",
    "law_from_config",
    "law_parameters",
    "law_spec",
    "params_from_config",
    "params_to_config",
]


@dataclass(frozen=True)
class LawSpec:
    """One learning law of the registry.

    Attributes
    ----------
    params_type : type
        A frozen dataclass of the law's parameters; its fields are the configuration keys, its
        defaults the values a missing key takes, its ``__post_init__`` the range checks.
    law_type : callable
        ``law_type(params, n_joints)`` makes the law (a :class:`LearningLaw`).
    conditions : callable or None
        ``conditions(params, bounds)`` lists the conditions of the paper's Theorems 1-2 for
        these parameters (:func:`controller.laws.check_theorems`); None: the theorems say
        nothing about this law.
    summary : str
        One line for ``--help`` and the docs.
    """

    params_type: type[Any]
    law_type: Callable[[Any, int], LearningLaw]
    conditions: Callable[[Any, PlantBounds], list[TheoremCondition]] | None
    summary: str


LAWS: dict[str, LawSpec] = {
    "uchailc": LawSpec(
        CompensatedUchailcParams,
        Uchailc,
        uchailc_conditions,
        "UCHAILC with its compensation on, (12) and (16) through the identified response",
    ),
    "uchailc-paper": LawSpec(
        UchailcParams, Uchailc, uchailc_conditions, "UCHAILC as printed, eqs. (10)-(29)"
    ),
    "mfailc": LawSpec(MfailcParams, Mfailc, mfailc_conditions, "MFAILC, Hou's baseline"),
    "noilc": LawSpec(NoilcParams, Noilc, None, "norm-optimal ILC on the identified model"),
}
"""Every learning law by the name configs, ``kst-ctl run --law`` and the run store use."""

LAW_NAMES: tuple[str, ...] = tuple(LAWS)
"""The names of :data:`LAWS` (derived once at import, for ``choices=``); code that must see a
law registered later reads ``LAWS`` itself."""


def law_spec(name: str) -> LawSpec:
    """The registry entry of the law ``name``.

    Raises
    ------
    ValueError
        ``law: expected one of ..., got ...`` for a name that is not registered.
    """
    spec = LAWS.get(name)
    if spec is None:
        raise ValueError(f"law: expected one of {', '.join(LAWS)}, got {name!r}")
    return spec


def _as_field_value(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def params_from_config(name: str, params: Mapping[str, Any]) -> Any:
    """The parameter set of the law ``name`` (a key of :data:`LAWS`) from a mapping.

    Raises
    ------
    ValueError
        If the name is unknown, a key is unknown, or a value is out of range; the message starts
        with the name of the key (or "law" for the name).
    """
    params_type = law_spec(name).params_type
    known = tuple(f.name for f in fields(params_type))
    for key in params:
        if key not in known:
            raise ValueError(f"{key}: unknown parameter of {name}; known: {', '.join(known)}")
    values = {key: _as_field_value(value) for key, value in params.items()}
    return params_type(**values)


def params_to_config(params: object) -> dict[str, Any]:
    """A parameter set as the mapping :func:`params_from_config` reads (tuples become lists).

    ``params_from_config(name, params_to_config(p)) == p`` for every registered parameter type.
    """
    if not is_dataclass(params) or isinstance(params, type):
        raise TypeError(f"params: expected a parameter dataclass instance, got {params!r}")
    return {
        f.name: list(value) if isinstance(value, tuple) else value
        for f in fields(params)
        for value in (getattr(params, f.name),)
    }


def law_parameters(name: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """Every parameter of the law ``name`` that ``params`` sets or leaves at its default, by
    configuration key: the law's parameters as run (``summary.json``'s ``params``, a run
    record's ``params``).

    Raises
    ------
    ValueError
        As :func:`params_from_config` (unknown name or key, value out of range).
    """
    return params_to_config(params_from_config(name, params))


def law_from_config(name: str, params: Mapping[str, Any], n_joints: int) -> LearningLaw:
    """Make the law ``name`` (a key of :data:`LAWS`) with ``params`` for n_joints columns.

    Raises
    ------
    ValueError
        As :func:`params_from_config`, and if a per-joint value does not have n_joints entries.
    """
    if isinstance(n_joints, bool) or not isinstance(n_joints, int) or n_joints < 1:
        raise ValueError(f"n_joints: expected a positive integer, got {n_joints!r}")
    return law_spec(name).law_type(params_from_config(name, params), n_joints)

"""The law variants the robot experiments compare: a catalogue of named laws with parameters.

A variant is a law with its parameters by configuration key and the first input u_1. Every law
of the registry is a variant of its own name, run as configured (:func:`law_variants`), so a law
added to the registry joins the comparison (:func:`default_variants`) without an edit here;
:data:`VARIANTS` adds MFAILC at the gain the paper's Table I implies and the paper's own
setting.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from controller.laws import LAW_NAMES, MfailcParams, UchailcParams
from controller.laws.factory import params_to_config
from experiments.paper_gain import implied_phi1, paper_contraction

__all__ = [
    "PAPER_GAIN_PHI1",
    "REPLAY_VARIANT",
    "VARIANTS",
    "Variant",
    "catalogue",
    "default_variants",
    "law_variants",
]


@dataclass(frozen=True)
class Variant:
    """A learning law with its parameters and first input.

    Attributes
    ----------
    name : str
        Key in tables, files and figures (``uchailc``, ``mfailc_paper_gain``, ...).
    law : str
        A law of the registry (:data:`controller.laws.LAW_NAMES`).
    params : mapping
        Law parameters by configuration key (:func:`controller.laws.law_from_config`).
    initial_input : {"posture", "desired"}
        u_1: the paper's constant posture of the task, or the desired trajectory.
    label : str
        One line for tables and legends; it names no parameter value (the tables show the
        parameters each record ran with).
    """

    name: str
    law: str
    params: Mapping[str, Any]
    initial_input: str
    label: str


_UCHAILC_KEYS = ("beta1", "beta2", "beta3", "beta4", "delta1", "delta2", "delta3", "delta4")
_UCHAILC_PAPER: dict[str, Any] = {
    key: value
    for key, value in params_to_config(UchailcParams()).items()
    if key in (*_UCHAILC_KEYS, "alpha", "mu", "phi1", "psi1")
}
"""UCHAILC with the paper's robot parameters (Section IV-B: the defaults of UchailcParams)."""
_MFAILC_HOU: dict[str, Any] = {
    key: value
    for key, value in params_to_config(MfailcParams()).items()
    if key in ("eta", "mu", "rho", "lam", "phi1")
}
"""MFAILC with Hou-style steps (the defaults of MfailcParams): η 1, μ 1, ρ 0.6, λ 0.01, φ̂1 1."""
PAPER_GAIN_PHI1 = round(
    implied_phi1(paper_contraction(), rho=_MFAILC_HOU["rho"], lam=_MFAILC_HOU["lam"]), 2
)
"""φ̂1 at which MFAILC with Hou-style steps learns as fast as the paper's Table I decays (7.35)."""
_MFAILC_PAPER_GAIN: dict[str, Any] = {**_MFAILC_HOU, "phi1": PAPER_GAIN_PHI1, "shift": 0}

VARIANTS: dict[str, Variant] = {
    variant.name: variant
    for variant in (
        Variant(
            "mfailc_paper_gain",
            "mfailc",
            _MFAILC_PAPER_GAIN,
            "desired",
            "MFAILC, Hou-style steps at the gain Table I implies, u_1 = y_d",
        ),
        Variant(
            "mfailc_paper_gain_posture",
            "mfailc",
            _MFAILC_PAPER_GAIN,
            "posture",
            "MFAILC, Hou-style steps at the gain Table I implies, the paper's u_1 (Table I)",
        ),
        Variant(
            "uchailc_paper_posture",
            "uchailc-paper",
            {**_UCHAILC_PAPER, "shift": 0},
            "posture",
            "UCHAILC, the paper's parameters and its constant u_1",
        ),
    )
}
"""The variants beyond the registry's laws: MFAILC at the gain the paper's Table I implies (the
comparison, and Table I with the paper's u_1), and the paper's UCHAILC with its own u_1 (the
paper's setting exactly; ``uchailc-paper`` runs the same law from u_1 = y_d). Ablations of a
law's parameters are sweeps (``kst-experiments sweep --grid``)."""


def law_variants(laws: Mapping[str, Mapping[str, Any]]) -> dict[str, Variant]:
    """One variant per registered law, named as the law, run as the daemon runs it.

    Parameters
    ----------
    laws : the ``laws`` section of a configuration (law name -> parameters); a law missing
        from it runs at its defaults.

    Returns
    -------
    law name -> Variant with those parameters and u_1 = y_d (the daemon's default first input).
    """
    return {
        name: Variant(
            name,
            name,
            dict(laws.get(name, {})),
            "desired",
            f"{name} as configured, u_1 = y_d",
        )
        for name in LAW_NAMES
    }


def catalogue(laws: Mapping[str, Mapping[str, Any]]) -> dict[str, Variant]:
    """Every variant: one per registered law (:func:`law_variants`) and :data:`VARIANTS`."""
    return {**law_variants(laws), **VARIANTS}


def default_variants() -> tuple[str, ...]:
    """The comparison a run without ``--variants`` makes: every registered law as configured,
    and MFAILC at the gain the paper's Table I implies."""
    return (*LAW_NAMES, "mfailc_paper_gain")


REPLAY_VARIANT = "mfailc"
"""The variant whose final input is replayed to measure the fixed-input floor."""

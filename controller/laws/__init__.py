"""Learning laws: MFAILC, UCHAILC, NOILC on (T, n) arrays, delay identification, theorem checks.

The registry :data:`LAWS` (:mod:`controller.laws.factory`) is the one list of the laws; add a
law there.

Pure numpy and scipy, no I/O. A law is a small object with ``initial_state(u1, y_d)`` and
``update(state, y)``; everything it learns lives in the immutable :class:`LawState`, which
serialises to a dict of numpy arrays (``numpy.savez(file, **state.to_dict())``). The time
alignment of inputs and outputs is documented in :mod:`controller.laws.state`.
"""

from controller.laws.delay import DelayEstimate, identify_delay
from controller.laws.factory import (
    LAW_NAMES,
    LAWS,
    LawSpec,
    law_from_config,
    law_parameters,
    law_spec,
    params_from_config,
    params_to_config,
)
from controller.laws.filters import ZeroPhaseLowpass
from controller.laws.mfailc import Mfailc
from controller.laws.noilc import Noilc, NoilcParams
from controller.laws.parameters import MfailcParams, UchailcParams
from controller.laws.state import LawState, LearningLaw
from controller.laws.theorems import (
    PlantBounds,
    TheoremCondition,
    TheoremConditionWarning,
    TheoremReport,
    check_theorems,
)
from controller.laws.uchailc import Uchailc

__all__ = [
    "LAWS",
    "LAW_NAMES",
    "DelayEstimate",
    "LawSpec",
    "LawState",
    "LearningLaw",
    "Mfailc",
    "MfailcParams",
    "Noilc",
    "NoilcParams",
    "PlantBounds",
    "TheoremCondition",
    "TheoremConditionWarning",
    "TheoremReport",
    "Uchailc",
    "UchailcParams",
    "ZeroPhaseLowpass",
    "check_theorems",
    "identify_delay",
    "law_from_config",
    "law_parameters",
    "law_spec",
    "params_from_config",
    "params_to_config",
]

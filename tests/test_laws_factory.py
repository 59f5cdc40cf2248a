"""Laws built from YAML-shaped mappings, and the errors that name the bad key."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import yaml

from controller.laws import Mfailc, Uchailc, UchailcParams, law_from_config


def test_uchailc_from_yaml_with_per_joint_gains() -> None:
    text = """
    phi1: 1
    beta4: [0.9, 0.9, 0.9, 0.8, 0.9, 0.9, 0.9]
    alpha: [0.6, 0.4]
    shift: 1
    """
    law = law_from_config("uchailc", yaml.safe_load(text), n_joints=7)
    assert isinstance(law, Uchailc)
    assert law.params.beta4 == (0.9, 0.9, 0.9, 0.8, 0.9, 0.9, 0.9)
    assert law.params.alpha == (0.6, 0.4)
    assert law.params.shift == 1
    assert law.params.psi1 == UchailcParams().psi1


def test_mfailc_from_an_empty_mapping_takes_the_defaults() -> None:
    law = law_from_config("mfailc", {}, n_joints=7)
    assert isinstance(law, Mfailc)
    state = law.initial_state(np.zeros((10, 7)), np.zeros((10, 7)))
    assert state.to_dict()["phi"].shape == (1, 10, 7)


@pytest.mark.parametrize(
    ("name", "params", "key"),
    [
        ("pid", {}, "law"),
        ("uchailc", {"betta4": 0.5}, "betta4"),
        ("uchailc", {"beta4": 1.5}, "beta4"),
        ("uchailc", {"beta1": 0.0}, "beta1"),
        ("uchailc", {"delta4": -0.01}, "delta4"),
        ("uchailc", {"alpha": [0.5, 0.3]}, "alpha"),
        ("uchailc", {"mu": [1.2, -0.2]}, "mu"),
        ("uchailc", {"phi1": 0.0}, "phi1"),
        ("uchailc", {"psi1": "high"}, "psi1"),
        ("uchailc", {"shift": -1}, "shift"),
        ("uchailc", {"shift": 1.5}, "shift"),
        ("uchailc", {"omega_sign": "+"}, "omega_sign"),
        ("uchailc", {"phi_high_order_form": "literal"}, "phi_high_order_form"),
        ("uchailc", {"compensation": "yes"}, "compensation"),
        ("uchailc", {"filter_cutoff": 1.0}, "filter_cutoff"),
        ("uchailc", {"filter_order": 0}, "filter_order"),
        ("uchailc", {"phi1": [1.0, 1.0]}, "phi1"),
        ("mfailc", {"lam": 0.0}, "lam"),
        ("mfailc", {"rho": [0.5] * 6}, "rho"),
        ("mfailc", {"eta": float("nan")}, "eta"),
        ("mfailc", {"lambda": 0.01}, "lambda"),
    ],
)
def test_bad_values_raise_value_error_naming_the_key(
    name: str, params: dict[str, Any], key: str
) -> None:
    with pytest.raises(ValueError, match=rf"^{key}:"):
        law_from_config(name, params, n_joints=7)


def test_a_bad_joint_count_is_refused() -> None:
    with pytest.raises(ValueError, match=r"^n_joints:"):
        law_from_config("mfailc", {}, n_joints=0)

"""`kst-experiments table-i`: the gain Table I implies, and a tiny run through the real stack.

The run: seed 0, 10 iterations of the first 60 samples of the circle, MFAILC at the paper-implied
gain, on a lockstep simulator subprocess over TCP. The tests check the JSON against the contract
and against what the recorded arrays and the paper's numbers give.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from controller.metrics import iteration_metrics
from experiments import table_i
from experiments.paper_gain import (
    contraction,
    decay_contraction,
    implied_phi1,
    learning_gain,
    paper_contraction,
    paper_decay_contraction,
)
from experiments.paper_tables import JOINTS, TABLE_I
from experiments.robot_runs import RunRecord
from experiments.variants import PAPER_GAIN_PHI1, VARIANTS

# the fixture's real runs take minutes on a loaded machine (simulator start-up, lockstep physics)
pytestmark = pytest.mark.timeout(1800)
ITERATIONS = 10
SAMPLES = 60
RATE_FLOOR = 0.05


def test_contraction_of_a_geometric_decay_is_its_factor() -> None:
    rates = {k: 0.3 * 0.87**k for k in (5, 10, 20, 30, 40)}
    assert contraction(rates) == pytest.approx(0.87, rel=1e-12)


def test_paper_table_i_decays_by_about_0_92_per_iteration() -> None:
    per_joint = [contraction(rates) for rates in TABLE_I["circle"].values()]
    assert min(per_joint) == pytest.approx(0.905, abs=5e-4)
    assert max(per_joint) == pytest.approx(0.920, abs=5e-4)
    assert paper_contraction() == pytest.approx(0.9183, abs=1e-4)


def test_decay_contraction_is_anchored_at_the_first_iteration() -> None:
    rates = {k: 0.3 * 0.87**k for k in (5, 10, 20, 30, 40)}
    assert decay_contraction(rates) == pytest.approx(0.87, rel=1e-12)
    # a first rate above the line: the free fit keeps the slope, the anchored one is faster
    rates[5] *= 1.5
    assert contraction(rates) > decay_contraction(rates)
    # steps 5, 15, 25, 35: slope log 0.87 - log 1.5 * 80 / 2100
    assert decay_contraction(rates) == pytest.approx(0.87 * 1.5 ** (-80 / 2100), rel=1e-12)


def test_paper_decay_through_k5_is_0_914_per_iteration() -> None:
    per_joint = [decay_contraction(rates) for rates in TABLE_I["circle"].values()]
    assert min(per_joint) == pytest.approx(0.9037, abs=5e-4)
    assert max(per_joint) == pytest.approx(0.9198, abs=5e-4)
    assert paper_decay_contraction() == pytest.approx(0.9144, abs=1e-4)
    assert implied_phi1(paper_decay_contraction(), rho=0.6, lam=0.01) == pytest.approx(
        7.01, abs=0.01
    )


def test_no_single_geometric_decay_matches_more_than_4_joints_of_table_i() -> None:
    """One gain on a unit-gain plant decays every joint as c^(k - 5): docs/fake-robot-physics.md,
    "Calibration against Table I", says no c gets 5 of 7 joints within ±30 % at every k."""
    factors = np.linspace(0.85, 0.95, 20001)
    matched = {
        joint: np.all(
            [
                np.abs(factors ** (k - 5) / (rates[k] / rates[5]) - 1.0) <= table_i.TOLERANCE
                for k in (10, 20, 30, 40)
            ],
            axis=0,
        )
        for joint, rates in TABLE_I["circle"].items()
    }
    count = np.sum(list(matched.values()), axis=0)
    assert count.max() == 4
    assert not matched["A2"].any()
    assert not matched["A6"].any()
    best = factors[count == 4]
    assert best.min() == pytest.approx(0.9119, abs=2e-4)
    assert best.max() == pytest.approx(0.9148, abs=2e-4)


def test_per_joint_phi1_gives_each_joint_its_decay_in_table_i() -> None:
    params = VARIANTS[table_i.VARIANT].params
    phi1 = table_i.per_joint_phi1(params)
    assert len(phi1) == 7
    for joint, phi in zip(JOINTS, phi1, strict=True):
        gain = learning_gain(phi, rho=float(params["rho"]), lam=float(params["lam"]))
        assert 1.0 - gain == pytest.approx(decay_contraction(TABLE_I["circle"][joint]), rel=1e-12)
    # A4 decays slowest in the paper, so it gets the largest phi1 (the smallest gain)
    assert max(phi1) == phi1[JOINTS.index("A4")]


def test_joint_vector_rate_divides_by_the_norm_of_the_desired_joints() -> None:
    y_d = np.array([[3.0, 4.0, 0, 0, 0, 0, 0], [0.0, 1.0, 0, 0, 0, 0, 0]])
    y = y_d[None] + np.array([[[0.5, 0, 0, 0, 0, 0, 0], [0.2, 0, 0, 0, 0, 0, -0.3]]])
    rates = table_i.joint_vector_rate(y, y_d)
    assert rates.shape == (1, 7)
    np.testing.assert_allclose(rates[0], [0.2, 0, 0, 0, 0, 0, 0.3])


def test_implied_phi1_gives_the_gain_of_the_contraction() -> None:
    phi1 = implied_phi1(0.9183, rho=0.6, lam=0.01)
    assert learning_gain(phi1, rho=0.6, lam=0.01) == pytest.approx(1.0 - 0.9183, rel=1e-12)
    assert phi1 == pytest.approx(7.35, abs=0.01)
    assert PAPER_GAIN_PHI1 == 7.35
    assert VARIANTS[table_i.VARIANT].params["phi1"] == PAPER_GAIN_PHI1


def test_an_unreachable_contraction_is_refused() -> None:
    with pytest.raises(ValueError, match="cannot reach a gain"):
        implied_phi1(1.2, rho=0.6, lam=0.01)
    with pytest.raises(ValueError, match="cannot reach a gain"):
        implied_phi1(-5.0, rho=0.6, lam=0.01)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("table_i")
    path = root / "table_i.json"
    status = table_i.main(
        [
            "--seeds",
            "1",
            "--iterations",
            str(ITERATIONS),
            "--samples",
            str(SAMPLES),
            "--work-dir",
            str(root / "work"),
            "--json",
            str(path),
        ]
    )
    assert status == 0
    record = RunRecord.load(root / "work" / f"circle-{table_i.VARIANT}-seed0.npz")
    return {"doc": json.loads(path.read_text()), "record": record}


def test_json_has_the_contract_shape(run: dict[str, Any]) -> None:
    doc = run["doc"]
    assert doc["format"] == "table-i/1"
    assert doc["law"] == "mfailc"
    assert doc["params"] == {**VARIANTS[table_i.VARIANT].params}
    assert list(doc["circle"]) == list(JOINTS)
    assert all(list(by_k) == ["5", "10"] for by_k in doc["circle"].values())
    assert doc["settings"]["seeds"] == [0]


def test_rates_are_the_recorded_iterations_metrics(run: dict[str, Any]) -> None:
    record: RunRecord = run["record"]
    assert record.aborted == ""
    assert record.y.shape == (ITERATIONS, SAMPLES, 7)
    for k in (5, 10):
        metrics = iteration_metrics(record.y[k - 1], record.y_d, rate_floor=RATE_FLOOR)
        rates = [run["doc"]["circle"][joint][str(k)] for joint in JOINTS]
        np.testing.assert_allclose(rates, metrics.max_error_rate, rtol=1e-12)
        errors = [run["doc"]["max_abs_error_rad"][joint][str(k)] for joint in JOINTS]
        np.testing.assert_allclose(errors, metrics.max_abs_error_rad, rtol=1e-12)


def test_decay_and_levels_are_against_the_paper(run: dict[str, Any]) -> None:
    doc = run["doc"]
    for joint in JOINTS:
        ours = doc["circle"][joint]
        paper = TABLE_I["circle"][joint]
        assert doc["decay"][joint]["10"] == pytest.approx(ours["10"] / ours["5"], rel=1e-12)
        assert doc["paper"]["decay"][joint]["10"] == pytest.approx(paper[10] / paper[5])
        assert doc["level_ratio"][joint]["5"] == pytest.approx(ours["5"] / paper[5])
        within = abs(doc["decay"][joint]["10"] / doc["paper"]["decay"][joint]["10"] - 1.0) <= 0.3
        assert doc["decay_within_30_percent"][joint] is within
        errors = doc["max_abs_error_rad"][joint]
        implied = np.median([errors["5"] / paper[5], errors["10"] / paper[10]])
        assert doc["implied_denominator_rad"][joint] == pytest.approx(implied)
    assert doc["joints_within_30_percent"] == sum(doc["decay_within_30_percent"].values())
    assert doc["joints_within_30_percent_by_k"] == {"10": doc["joints_within_30_percent"]}


def test_the_joint_vector_reading_is_the_recorded_errors_over_the_norm(
    run: dict[str, Any],
) -> None:
    record: RunRecord = run["record"]
    by_norm = run["doc"]["joint_vector_norm"]
    norms = np.linalg.norm(record.y_d, axis=1)
    for k in (5, 10):
        expected = (np.abs(record.y[k - 1] - record.y_d) / norms[:, None]).max(axis=0)
        rates = [by_norm["circle"][joint][str(k)] for joint in JOINTS]
        np.testing.assert_allclose(rates, expected, rtol=1e-12)
    for joint in JOINTS:
        ours = by_norm["circle"][joint]
        assert by_norm["decay"][joint]["10"] == pytest.approx(ours["10"] / ours["5"], rel=1e-12)
        assert by_norm["level_ratio"][joint]["5"] == pytest.approx(
            ours["5"] / TABLE_I["circle"][joint][5]
        )
    assert by_norm["joints_within_30_percent"] == sum(by_norm["decay_within_30_percent"].values())


def test_the_norm_of_the_desired_joint_vector_is_reported(run: dict[str, Any]) -> None:
    norms = np.linalg.norm(run["record"].y_d, axis=1)
    assert run["doc"]["y_d_norm_rad"] == {
        "min": pytest.approx(norms.min()),
        "median": pytest.approx(np.median(norms)),
        "max": pytest.approx(norms.max()),
    }


def test_the_learning_contracts_the_error(run: dict[str, Any]) -> None:
    decay = run["doc"]["decay"]
    assert all(0.5 < decay[joint]["10"] < 0.9 for joint in JOINTS)


def test_paper_numbers_are_table_i() -> None:
    assert TABLE_I["circle"]["A4"] == {5: 0.2795, 10: 0.1834, 20: 0.0769, 30: 0.0328, 40: 0.0158}
    assert TABLE_I["drinking"]["A5"][5] == 0.8295

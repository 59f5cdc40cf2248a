"""`kst-experiments tables` (experiments.robot_tables) on a tiny run through the real stack.

One module-wide run: seed 0, 3 iterations of the first 120 samples of both trajectories, the
paper's UCHAILC with its u_1, the registry's MFAILC as configured (2 replays) and MFAILC at the
paper-implied gain, each on its own lockstep simulator subprocess over TCP. The tests check that
what it writes is what the recorded arrays say, and that the predicted growth recorded is the
daemon's (the session's) prediction.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.laws.identification import binary_dither
from controller.metrics import iteration_metrics
from experiments import robot_tables
from experiments.robot_runs import RunRecord
from experiments.statistics import run_growth
from experiments.variants import REPLAY_VARIANT

VARIANTS = ("uchailc_paper_posture", "mfailc", "mfailc_paper_gain")
# the fixture's real runs take minutes on a loaded machine (simulator start-up, lockstep physics)
pytestmark = pytest.mark.timeout(1800)
ITERATIONS = 3
SAMPLES = 120  # the identification needs more samples than its 40 taps with margin
RATE_FLOOR = 0.05


@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("robot_tables")
    out, work = root / "out", root / "work"
    status = robot_tables.main(
        [
            "--seeds",
            "1",
            "--iterations",
            str(ITERATIONS),
            "--samples",
            str(SAMPLES),
            "--replay",
            "2",
            "--variants",
            *VARIANTS,
            "--out",
            str(out),
            "--work-dir",
            str(work),
            "--no-figures",
        ]
    )
    assert status == 0
    return {
        "out": out,
        "work": work,
        "json": json.loads((out / "tables.json").read_text()),
        "markdown": (out / "tables.md").read_text(),
    }


def _json(values: np.ndarray) -> list[float]:
    """Values as the JSON document holds them: 6 significant digits."""
    return [float(f"{v:.6g}") for v in values]


def _record(work: Path, trajectory: str, variant: str) -> RunRecord:
    return RunRecord.load(work / f"{trajectory}-{variant}-seed0.npz")


def test_every_run_is_recorded_with_its_inputs_and_outputs(experiment: dict[str, Any]) -> None:
    for trajectory in ("circle", "drinking"):
        for variant in VARIANTS:
            record = _record(experiment["work"], trajectory, variant)
            assert record.aborted == ""
            assert record.u.shape == record.y.shape == (ITERATIONS, SAMPLES, 7)
            assert record.y_d.shape == (SAMPLES, 7)
            expected_replays = 2 if variant == REPLAY_VARIANT else 0
            assert record.replay_y.shape == (expected_replays, SAMPLES, 7)


def test_json_metrics_equal_metrics_recomputed_from_the_records(
    experiment: dict[str, Any],
) -> None:
    runs = experiment["json"]["runs"]
    assert len(runs) == 6
    for entry in runs:
        record = _record(experiment["work"], entry["trajectory"], entry["variant"])
        for k in range(ITERATIONS):
            metrics = iteration_metrics(record.y[k], record.y_d, rate_floor=RATE_FLOOR)
            assert entry["max_error_rate"][k] == _json(metrics.max_error_rate)
            assert entry["max_abs_error_rad"][k] == _json(metrics.max_abs_error_rad)


def test_markdown_table_shows_the_recomputed_rates(experiment: dict[str, Any]) -> None:
    text = experiment["markdown"]
    for trajectory in ("circle", "drinking"):
        record = _record(experiment["work"], trajectory, "uchailc_paper_posture")
        rate = iteration_metrics(record.y[-1], record.y_d, rate_floor=RATE_FLOOR).max_error_rate
        section = text.split("#### uchailc_paper_posture: ")[1].split("####")[0]
        for joint in range(7):
            row = re.search(rf"\| {trajectory} \| j{joint + 1} \| ([0-9.]+) \|", section)
            assert row is not None
            assert row.group(1) == f"{rate[joint]:.4f}"


def test_iterations_to_reach_are_recomputed_from_the_records(experiment: dict[str, Any]) -> None:
    tables = experiment["json"]["tables"]
    for trajectory in ("circle", "drinking"):
        for variant in VARIANTS:
            record = _record(experiment["work"], trajectory, variant)
            metrics = [iteration_metrics(y, record.y_d, rate_floor=RATE_FLOOR) for y in record.y]
            below = [bool(np.all(m.max_abs_error_rad < np.deg2rad(0.5))) for m in metrics]
            expected = below.index(True) + 1 if True in below else None
            entry = tables[trajectory][variant]
            assert entry["iterations_to_abs"]["per_seed"] == [expected]
            from_1 = [
                iteration_metrics(y[1:], record.y_d[1:], rate_floor=RATE_FLOOR) for y in record.y
            ]
            below_1 = [bool(np.all(m.max_error_rate <= 0.01)) for m in from_1]
            expected_1 = below_1.index(True) + 1 if True in below_1 else None
            assert entry["iterations_to_rate_from_t1"]["per_seed"] == [expected_1]
            assert entry["median_rate_from_t1_per_iteration"][-1] == _json(
                from_1[-1].max_error_rate
            )
            assert entry["max_error_rate_median"][str(ITERATIONS)] == _json(
                metrics[-1].max_error_rate
            )


def test_floor_is_the_replays_spread_about_their_mean(experiment: dict[str, Any]) -> None:
    tables = experiment["json"]["tables"]
    for trajectory in ("circle", "drinking"):
        record = _record(experiment["work"], trajectory, REPLAY_VARIANT)
        mean = record.replay_y.mean(axis=0)
        errors = [np.abs(np.sqrt(2.0) * (y - mean)).max(axis=0) for y in record.replay_y]
        expected = np.median(errors, axis=0)
        floor = tables[trajectory][REPLAY_VARIANT]["floor_abs_rad"]
        assert floor == _json(expected)
        assert tables[trajectory]["uchailc_paper_posture"]["floor_abs_rad"] is None


def test_json_schema_is_as_documented(experiment: dict[str, Any]) -> None:
    doc = experiment["json"]
    assert doc["format"] == "robot-tables/2"
    assert set(doc) == {
        "format",
        "settings",
        "thresholds",
        "table_iterations",
        "variants",
        "runs",
        "tables",
    }
    assert set(doc["settings"]) == {
        "command",
        "git_commit",
        "finished",
        "rendered_by",
        "rendered",
        "seeds",
        "iterations",
        "replay_iterations",
        "replay_variant",
        "samples",
        "patient",
        "simulator",
        "rate_floor_rad",
        "run_time_s",
        "run_cpu_s",
    }
    assert doc["thresholds"] == {"max_error_rate": 0.01, "max_abs_error_deg": 0.5}
    assert doc["table_iterations"] == [ITERATIONS]
    assert set(doc["variants"]) == set(VARIANTS)
    assert set(doc["variants"]["uchailc_paper_posture"]) == {
        "law",
        "params",
        "initial_input",
        "label",
    }
    assert set(doc["runs"][0]) == {
        "trajectory",
        "variant",
        "seed",
        "completed",
        "aborted",
        "shift",
        "saturated_samples",
        "wall_time_s",
        "max_error_rate",
        "max_abs_error_rad",
        "identified_at",
        "predicted_growth",
    }
    assert set(doc["tables"]) == {"circle", "drinking"}
    assert set(doc["tables"]["circle"]["uchailc_paper_posture"]) == {
        "seeds",
        "completed",
        "max_error_rate_median",
        "max_abs_error_rad_median",
        "median_rate_per_iteration",
        "median_abs_error_rad_per_iteration",
        "iterations_to_rate",
        "iterations_to_abs",
        "median_rate_from_t1_per_iteration",
        "iterations_to_rate_from_t1",
        "shifts",
        "saturated_samples",
        "aborted",
        "floor_rate",
        "floor_abs_rad",
        "measured_growth",
        "comparison",
    }
    rates = doc["tables"]["circle"]["uchailc_paper_posture"]["median_rate_per_iteration"]
    assert np.shape(rates) == (ITERATIONS, 7)


def test_the_recorded_prediction_is_the_sessions_and_the_tables_read_it(
    experiment: dict[str, Any],
) -> None:
    tables = experiment["json"]["tables"]
    for trajectory in ("circle", "drinking"):
        for variant in VARIANTS:
            record = _record(experiment["work"], trajectory, variant)
            seed = tables[trajectory][variant]["comparison"]["per_seed"][0]
            assert record.predicted_growth.shape == (ITERATIONS, 7)
            # u_1 = y_d moves: identified from iteration 1; the paper's constant u_1 does not
            # move, so from the learned u_2
            expected_at = 2 if variant == "uchailc_paper_posture" else 1
            assert record.identified_at == expected_at
            assert np.isnan(record.predicted_growth[: expected_at - 1]).all()
            assert np.isfinite(record.predicted_growth[expected_at - 1 :]).all()
            first = record.predicted_growth[expected_at - 1]
            last = record.predicted_growth[-1]
            assert seed["identified_at"] == expected_at
            assert seed["predicted_first"] == {
                "growth": _json(first[[int(np.argmax(first))]])[0],
                "joint": int(np.argmax(first)) + 1,
            }
            assert seed["predicted_last"]["growth"] == _json(last[[int(np.argmax(last))]])[0]
            over = [
                k + 1 for k in range(ITERATIONS) if np.nanmax(record.predicted_growth[k]) > 1.05
            ]
            assert seed["stopped_at"] == (over[0] if over else None)
            # 3 iterations: the early growth window (from k = 2) is not complete
            assert run_growth(record, (2, 12)) is None
            assert seed["measured_growth"]["2-12"] is None


def test_the_comparison_table_shows_the_per_seed_first_iteration(
    experiment: dict[str, Any],
) -> None:
    text = experiment["markdown"]
    assert text.startswith("#### circle: worst joint's r (eq. (46), all samples)")
    for trajectory, first_sample in (("circle", 0), ("drinking", 1)):
        record = _record(experiment["work"], trajectory, "mfailc")
        rates = [
            iteration_metrics(
                y[first_sample:], record.y_d[first_sample:], rate_floor=RATE_FLOOR
            ).max_error_rate.max()
            for y in record.y
        ]
        section = text.split(f"#### {trajectory}: ")[1].split("####")[0]
        # k = 1 and 3 of the comparison's iterations exist in a 3-iteration run
        row = re.search(r"\| `mfailc` \| ([0-9.]+) \| ([0-9.]+) \| ", section)
        assert row is not None
        assert [row.group(1), row.group(2)] == [f"{rates[0]:.4f}", f"{rates[2]:.4f}"]


def test_the_paper_input_starts_at_the_task_posture(experiment: dict[str, Any]) -> None:
    record = _record(experiment["work"], "circle", "uchailc_paper_posture")
    posture = np.array([0.0, 0.64, 0.0, -1.04, 0.0, 1.46, 0.0])
    np.testing.assert_array_equal(record.u[0], np.repeat(posture[None], SAMPLES, axis=0))
    # a moving u_1 carries the session's identification dither (controller/stability.py)
    dither = binary_dither(SAMPLES, 7, 0.002, seed=0)
    for variant in ("mfailc", "mfailc_paper_gain"):
        desired = _record(experiment["work"], "circle", variant)
        np.testing.assert_allclose(desired.u[0] - dither, desired.y_d, rtol=0, atol=1e-12)


def test_figures_render_from_the_records(experiment: dict[str, Any], tmp_path: Path) -> None:
    status = robot_tables.main(
        [
            "--seeds",
            "1",
            "--iterations",
            str(ITERATIONS),
            "--samples",
            str(SAMPLES),
            "--variants",
            *VARIANTS,
            "--out",
            str(tmp_path),
            "--work-dir",
            str(experiment["work"]),
            "--render-only",
        ]
    )
    assert status == 0
    names = sorted(path.name for path in tmp_path.glob("*.png"))
    assert names == [
        "fig10_drinking_joints.png",
        "fig3_gmr_drinking.png",
        "fig6_max_error.png",
        "fig7_circle_joints.png",
        "fig8_circle_input_a4.png",
        "fig9_circle_cartesian.png",
    ]
    assert all((tmp_path / name).stat().st_size < 300_000 for name in names)
    rendered = json.loads((tmp_path / "tables.json").read_text())
    assert rendered["runs"] == experiment["json"]["runs"]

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
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from controller.config import load_config
from controller.laws import params_from_config, params_to_config
from controller.laws.identification import binary_dither
from controller.metrics import iteration_metrics
from experiments import robot_tables
from experiments.rendering import MixedParametersError
from experiments.robot_runs import SIM_CONFIG, RunRecord, RunSpec
from experiments.statistics import run_growth
from experiments.variants import PAPER_GAIN_PHI1, REPLAY_VARIANT, catalogue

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
    assert doc["format"] == "robot-tables/3"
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
        "params_unrecorded",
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


def _render(work: Path, out: Path, *extra: str) -> dict[str, Any]:
    """``--render-only`` of the fixture's variants from ``work`` into ``out``; the JSON."""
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
            str(out),
            "--work-dir",
            str(work),
            "--render-only",
            *extra,
        ]
    )
    assert status == 0
    document: dict[str, Any] = json.loads((out / "tables.json").read_text())
    return document


def test_figures_render_from_the_records(experiment: dict[str, Any], tmp_path: Path) -> None:
    rendered = _render(experiment["work"], tmp_path)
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
    assert rendered["runs"] == experiment["json"]["runs"]


# --- the law parameters a record ran with -----------------------------------------------------


def _copy_records(experiment: dict[str, Any], work: Path) -> None:
    work.mkdir()
    for path in experiment["work"].glob("*.npz"):
        shutil.copy(path, work / path.name)


def _as_robot_run_2(path: Path) -> None:
    """Rewrite a record as a ``robot-run/2`` file wrote it: no law, no parameters."""
    with np.load(path) as data:
        arrays = {key: data[key] for key in data.files if key not in ("law", "params")}
    arrays["format"] = np.array("robot-run/2")
    np.savez_compressed(path, **arrays)


def test_every_record_carries_every_parameter_its_law_ran_with(
    experiment: dict[str, Any],
) -> None:
    known = catalogue(load_config(SIM_CONFIG).laws)
    for trajectory in ("circle", "drinking"):
        for name in VARIANTS:
            record = _record(experiment["work"], trajectory, name)
            variant = known[name]
            assert record.law == variant.law
            # as the daemon's summary.json reports them: the law's whole parameter set
            assert record.params == params_to_config(
                params_from_config(variant.law, variant.params)
            )
    paper_gain = _record(experiment["work"], "circle", "mfailc_paper_gain")
    assert paper_gain.params is not None
    assert paper_gain.params["phi1"] == PAPER_GAIN_PHI1 == 7.35
    configured = _record(experiment["work"], "circle", "mfailc")
    assert configured.params is not None
    assert configured.params["phi1"] == load_config(SIM_CONFIG).laws["mfailc"]["phi1"]


def test_the_tables_show_the_parameters_of_the_records(experiment: dict[str, Any]) -> None:
    doc = experiment["json"]
    for name in VARIANTS:
        record = _record(experiment["work"], "circle", name)
        assert doc["variants"][name]["law"] == record.law
        assert doc["variants"][name]["params"] == record.params
        assert doc["variants"][name]["params_unrecorded"] == 0
    assert (
        "| `mfailc_paper_gain` | `mfailc`: eta 1, mu 1, rho 0.6, lam 0.01, phi1 7.35,"
        in (experiment["markdown"])
    )


def test_render_only_takes_the_parameters_from_the_records_not_the_config(
    experiment: dict[str, Any], tmp_path: Path
) -> None:
    text = yaml.safe_load(SIM_CONFIG.read_text())
    ran_with = text["laws"]["mfailc"]["phi1"]
    text["laws"]["mfailc"]["phi1"] = ran_with * 3.0
    config = tmp_path / "later.yaml"
    config.write_text(yaml.safe_dump(text))
    doc = _render(experiment["work"], tmp_path / "out", "--no-figures", "--config", str(config))
    assert doc["variants"]["mfailc"]["params"]["phi1"] == ran_with
    assert doc["variants"]["mfailc"]["params"] == experiment["json"]["variants"]["mfailc"]["params"]
    markdown = (tmp_path / "out" / "tables.md").read_text()
    assert f"phi1 {ran_with:g}," in markdown
    assert f"phi1 {ran_with * 3.0:g}," not in markdown


def test_records_without_parameters_render_as_not_recorded(
    experiment: dict[str, Any], tmp_path: Path
) -> None:
    work = tmp_path / "work"
    _copy_records(experiment, work)
    for path in work.glob("*.npz"):
        _as_robot_run_2(path)
    old = RunRecord.load(work / "circle-mfailc-seed0.npz")
    assert (old.law, old.params) == (None, None)
    doc = _render(work, tmp_path / "out", "--no-figures")
    for name in VARIANTS:
        assert doc["variants"][name]["params"] is None
        assert doc["variants"][name]["params_unrecorded"] == 2
    markdown = (tmp_path / "out" / "tables.md").read_text()
    assert "| `mfailc` | parameters not recorded |" in markdown
    assert markdown.count("Parameters as run: parameters not recorded.") == len(VARIANTS)
    assert "phi1" not in markdown


def test_a_variant_whose_records_ran_with_other_parameters_is_refused(
    experiment: dict[str, Any], tmp_path: Path
) -> None:
    work, out = tmp_path / "work", tmp_path / "out"
    _copy_records(experiment, work)
    path = work / "drinking-mfailc-seed0.npz"
    record = RunRecord.load(path)
    assert record.params is not None
    replace(record, params={**record.params, "phi1": 2.0}).save(path)
    with pytest.raises(MixedParametersError, match=r"variant mfailc: .* \(phi1 1\.0 vs 2\.0\)"):
        _render(work, out, "--no-figures")
    assert not (out / "tables.json").exists()


def test_reuse_keeps_a_record_only_if_it_ran_with_the_same_parameters(
    experiment: dict[str, Any], tmp_path: Path
) -> None:
    variant = catalogue(load_config(SIM_CONFIG).laws)["mfailc"]
    spec = RunSpec(
        variant, "circle", 0, ITERATIONS, experiment["work"], samples=SAMPLES, replay_iterations=2
    )
    assert robot_tables._recorded(spec)
    other = replace(variant, params={**variant.params, "phi1": 2.0})
    assert not robot_tables._recorded(replace(spec, variant=other))
    work = tmp_path / "work"
    _copy_records(experiment, work)
    _as_robot_run_2(work / spec.path.name)
    assert not robot_tables._recorded(replace(spec, out_dir=work))

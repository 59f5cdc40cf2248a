"""The patient model: presets, reproducibility, variation across sessions, each force term."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.typing import NDArray

from fake_robot.patient import (
    PATIENT_PRESETS,
    Patient,
    PatientConfig,
    UnknownPatientError,
    patient_preset,
)

HAND = np.array([0.637, 0.0, 0.491])
DT = 1e-3


def forces_along_a_line(
    patient: Patient, steps: int = 3000, speed: float = 0.1
) -> NDArray[np.float64]:
    """Forces while the hand moves along -x at ``speed`` m/s from HAND, shape (steps, 3)."""
    velocity = np.array([-speed, 0.0, 0.0])
    out = np.zeros(3)
    result = np.empty((steps, 3))
    for step in range(steps):
        position = HAND + velocity * step * DT
        result[step] = patient.force(step, position, velocity, out)
    return result


def test_presets_are_none_healthy_mild_and_spastic() -> None:
    assert list(PATIENT_PRESETS) == ["none", "healthy", "stroke-mild", "stroke-spastic"]
    assert patient_preset("stroke-spastic").arm_mass == 3.5


def test_unknown_preset_is_rejected_with_the_known_names() -> None:
    with pytest.raises(UnknownPatientError, match="healthy"):
        patient_preset("athlete")
    assert issubclass(UnknownPatientError, ValueError)


def test_none_patient_exerts_no_force() -> None:
    patient = Patient(patient_preset("none"), seed=3)
    patient.start_session(HAND)
    np.testing.assert_array_equal(forces_along_a_line(patient, 500), 0.0)


@pytest.mark.parametrize("name", ["healthy", "stroke-mild", "stroke-spastic"])
def test_same_seed_gives_the_same_sessions(name: str) -> None:
    first, second = Patient(patient_preset(name), seed=11), Patient(patient_preset(name), seed=11)
    for _ in range(3):
        first.start_session(HAND)
        second.start_session(HAND)
        np.testing.assert_array_equal(forces_along_a_line(first), forces_along_a_line(second))


@pytest.mark.parametrize("name", ["healthy", "stroke-mild", "stroke-spastic"])
def test_each_session_differs_from_the_one_before(name: str) -> None:
    patient = Patient(patient_preset(name), seed=11)
    patient.start_session(HAND)
    session_1 = forces_along_a_line(patient)
    stiffness_1 = patient.stiffness
    patient.start_session(HAND)
    session_2 = forces_along_a_line(patient)
    assert patient.stiffness != stiffness_1
    assert np.max(np.abs(session_1 - session_2)) > 0.1


def test_different_seeds_give_different_patients() -> None:
    first, second = (
        Patient(patient_preset("stroke-mild"), 1),
        Patient(patient_preset("stroke-mild"), 2),
    )
    first.start_session(HAND)
    second.start_session(HAND)
    assert np.max(np.abs(forces_along_a_line(first) - forces_along_a_line(second))) > 0.1


def test_placing_again_replays_the_same_forces() -> None:
    patient = Patient(patient_preset("stroke-spastic"), seed=5)
    patient.start_session(HAND)
    first = forces_along_a_line(patient)
    patient.place(HAND)
    np.testing.assert_array_equal(forces_along_a_line(patient), first)


def test_muscle_tone_is_a_spring_damper_about_the_rest_position() -> None:
    config = PatientConfig(stiffness=400.0, rest_offset=(-0.02, 0.01, -0.03))
    patient = Patient(config, seed=0)
    patient.start_session(HAND)
    position, velocity = HAND + np.array([0.01, 0.0, 0.0]), np.array([0.0, 0.2, 0.0])
    force = patient.force(0, position, velocity, np.zeros(3))
    rest = HAND + np.array([-0.02, 0.01, -0.03])
    expected = 400.0 * (rest - position) - 0.05 * 400.0 * velocity  # B = 0.05 K
    np.testing.assert_allclose(force, expected, atol=1e-12)


def test_stiffness_walks_within_half_and_twice_the_nominal() -> None:
    config = PatientConfig(stiffness=300.0, stiffness_drift=0.5)
    patient = Patient(config, seed=4)
    stiffnesses = []
    for _ in range(200):
        patient.start_session(HAND)
        stiffnesses.append(patient.stiffness)
    assert min(stiffnesses) >= 150.0 - 1e-9
    assert max(stiffnesses) <= 600.0 + 1e-9
    assert len(set(stiffnesses)) > 100


def test_tremor_peaks_at_the_session_frequency_inside_the_band() -> None:
    config = PatientConfig(tremor_force=2.0, tremor_band=(4.0, 12.0))
    patient = Patient(config, seed=8)
    patient.start_session(HAND)
    force = np.array([patient.force(k, HAND, np.zeros(3), np.zeros(3)) for k in range(20000)])
    amplitude = np.linalg.norm(force, axis=1)
    assert 4.0 <= patient.tremor_frequency <= 12.0
    spectrum = np.abs(np.fft.rfft(force[:, np.argmax(np.std(force, axis=0))]))
    peak = np.fft.rfftfreq(len(force), DT)[np.argmax(spectrum)]
    assert peak == pytest.approx(patient.tremor_frequency, abs=0.1)
    assert np.mean(amplitude[amplitude > 0.5 * amplitude.max()]) == pytest.approx(2.0, rel=0.5)


def test_interaction_force_has_the_configured_spread_and_band() -> None:
    config = PatientConfig(interaction_force=3.0, interaction_cutoff=1.5)
    patient = Patient(config, seed=2)
    patient.start_session(HAND)
    force = np.array([patient.force(k, HAND, np.zeros(3), np.zeros(3)) for k in range(60000)])
    np.testing.assert_allclose(np.std(force, axis=0), 3.0, rtol=0.35)
    spectrum = np.abs(np.fft.rfft(force[:, 0])) ** 2
    frequency = np.fft.rfftfreq(len(force), DT)
    assert np.sum(spectrum[frequency > 10.0]) < 0.01 * np.sum(spectrum)


def spastic_config() -> PatientConfig:
    return dataclasses.replace(
        patient_preset("stroke-spastic"), stiffness=0.0, tremor_force=0.0, interaction_force=0.0
    )


def test_spastic_reflex_resists_fast_stretch_and_not_slow() -> None:
    """Moving -x takes the hand away from the shoulder (+x side): a stretch of the flexors."""
    patient = Patient(spastic_config(), seed=0)
    patient.start_session(HAND)
    slow = forces_along_a_line(patient, 300, speed=0.02)
    patient.place(HAND)
    fast = forces_along_a_line(patient, 300, speed=0.5)
    np.testing.assert_array_equal(slow, 0.0)
    shoulder = HAND + np.array(spastic_config().shoulder_offset)
    toward_shoulder = (shoulder - HAND) / np.linalg.norm(shoulder - HAND)
    # After the catch: B_r (r_dot - v_th) + K_r (r - r_th)+, pulling toward the shoulder.
    late = fast[250]
    assert late @ toward_shoulder > 40.0 * (0.5 * 0.8 - 0.05)
    assert abs(late @ toward_shoulder) == pytest.approx(np.linalg.norm(late), rel=0.05)


def test_spastic_catch_is_one_half_sine_bump_per_stretch() -> None:
    config = dataclasses.replace(spastic_config(), spastic_damping=0.0, spastic_stiffness=0.0)
    patient = Patient(config, seed=0)
    patient.start_session(HAND)
    magnitude = np.linalg.norm(forces_along_a_line(patient, 400, speed=0.3), axis=1)
    duration = round(config.catch_duration / DT)
    assert magnitude[duration // 2] == pytest.approx(config.catch_force, rel=1e-3)
    np.testing.assert_array_equal(magnitude[duration + 1 :], 0.0)


def test_wrench_has_zero_moment_and_the_force_of_force() -> None:
    config = PatientConfig(stiffness=200.0)
    patient = Patient(config, seed=0)
    patient.start_session(HAND)
    wrench = patient.wrench(0.0, HAND + np.array([0.0, 0.0, 0.01]), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(wrench, [0.0, 0.0, -2.0, 0.0, 0.0, 0.0], atol=1e-12)


def test_samples_must_come_in_time_order() -> None:
    patient = Patient(patient_preset("healthy"), seed=0)
    patient.start_session(HAND)
    patient.force(10000, HAND, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="time order"):
        patient.force(0, HAND, np.zeros(3), np.zeros(3))


@pytest.mark.parametrize(
    ("field", "value"),
    [("arm_mass", -1.0), ("stiffness", math.nan), ("catch_duration", 0.0), ("tremor_band", (9, 4))],
)
def test_bad_parameters_are_rejected_with_their_name(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        PatientConfig(**{field: value})  # type: ignore[arg-type]


def test_yaml_lists_become_tuples() -> None:
    config = PatientConfig(rest_offset=[0.0, 0.0, -0.01])  # type: ignore[arg-type]
    assert config.rest_offset == (0.0, 0.0, -0.01)


def _recorded_session(patient: Patient, velocity: NDArray[np.float64], steps: int) -> None:
    """Feed ``steps`` rows of a constant hand velocity to the recorder, as the kernel does."""
    for first in range(0, steps, 1000):
        terms = patient.terms(first, 1000)
        terms.record[first : first + 1000] = velocity


def test_clinic_effort_is_10_to_50_n_per_repetition_and_tires() -> None:
    config = patient_preset("stroke-spastic", "clinic")
    assert config.effort_range == (20.0, 50.0)
    patient = Patient(config, seed=3)
    efforts = []
    for _ in range(60):
        patient.start_session(HAND)
        efforts.append(patient.effort)
    magnitudes = np.abs(efforts)
    assert magnitudes.max() <= 50.0
    assert np.any(np.array(efforts) > 0)
    assert np.any(np.array(efforts) < 0)
    # fatigue: 2 % per repetition, the last ten well below the first ten
    assert magnitudes[-10:].mean() < 0.5 * magnitudes[:10].mean()
    assert patient_preset("stroke-spastic").effort_range == (0.0, 0.0)  # standard: off


def test_the_effort_anticipates_the_motion_of_the_last_repetition() -> None:
    config = dataclasses.replace(
        patient_preset("none"), effort_range=(30.0, 30.0), effort_help_share=1.0
    )
    patient = Patient(config, seed=0)
    patient.start_session(HAND)
    _recorded_session(patient, np.array([0.0, 0.2, 0.0]), 3000)
    patient.start_session(HAND)
    force = np.zeros(3)
    patient.force(100, HAND, np.zeros(3), force)
    # last repetition's hand moved along +y at 0.2 m/s: 30 N along +y, before this one moves
    np.testing.assert_allclose(force, [0.0, 30.0, 0.0], atol=1e-9)


def test_seeded_spasms_pull_toward_the_shoulder_with_a_catch() -> None:
    config = dataclasses.replace(
        patient_preset("none"), spasm_rate=0.5, spasm_force=40.0, spasm_duration=0.4
    )
    patient = Patient(config, seed=1)
    patient.start_session(HAND)
    onsets = patient.spasm_starts
    first = int(onsets[onsets < 50_000][0])
    forces = forces_along_a_line(patient, first + 400, speed=0.0)[first:]
    toward = np.asarray(config.shoulder_offset) / np.linalg.norm(config.shoulder_offset)
    along = forces @ toward
    assert along.max() == pytest.approx(40.0, rel=0.05)  # the catch at a tenth of the spasm
    assert int(np.argmax(along)) == pytest.approx(40, abs=2)
    assert 0.3 * 40.0 < along[200] < 0.5 * 40.0  # then a slower release
    again = Patient(config, seed=1)
    again.start_session(HAND)
    np.testing.assert_array_equal(again.spasm_starts, onsets)

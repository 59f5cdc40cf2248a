"""IK along a path and the shipped trajectories' feasibility (joint_space, tasks, library)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from controller.trajectories.joint_space import PathLimitError, UnreachablePoseError, joint_path
from controller.trajectories.library import DEFAULT_CONFIG_DIR, build
from controller.trajectories.tasks import BuiltTask, DrinkingTask, build_task, load_task
from kstpy.kinematics import forward_kinematics
from kstpy.models import RobotModel, load_model

TASKS = ("circle", "drinking")
REHAB = np.array([0.0, 0.64, 0.0, -1.04, 0.0, 1.46, 0.0])


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_model()


@pytest.fixture(scope="module", params=TASKS)
def built(request: pytest.FixtureRequest) -> BuiltTask:
    return build(str(request.param))


def test_fk_of_ik_matches_the_path_within_1e_5_m_and_1e_4_rad(
    robot: RobotModel, built: BuiltTask
) -> None:
    poses = np.array([forward_kinematics(robot, q) for q in built.trajectory.q])
    position = np.linalg.norm(poses[:, :3, 3] - built.flange_poses[:, :3, 3], axis=1)
    relative = np.einsum("nji,njk->nik", poses[:, :3, :3], built.flange_poses[:, :3, :3])
    orientation = Rotation.from_matrix(relative).magnitude()
    assert position.max() < 1e-5
    assert orientation.max() < 1e-4
    assert built.report.max_position_error_m == pytest.approx(position.max(), abs=1e-9)


def test_shipped_trajectory_keeps_5_deg_from_every_joint_limit(
    robot: RobotModel, built: BuiltTask
) -> None:
    q = built.trajectory.q
    margin = np.deg2rad(5.0)
    assert np.all(q >= robot.position_min + margin)
    assert np.all(q <= robot.position_max - margin)


def test_shipped_trajectory_stays_under_half_of_every_velocity_limit(
    robot: RobotModel, built: BuiltTask
) -> None:
    trajectory = built.trajectory
    speed = np.abs(np.diff(trajectory.q, axis=0)) * trajectory.rate
    assert np.all(speed < 0.5 * robot.velocity_max)
    np.testing.assert_allclose(built.report.velocity_share, speed.max(axis=0) / robot.velocity_max)


def test_shipped_trajectory_starts_and_ends_at_rest(built: BuiltTask) -> None:
    trajectory = built.trajectory
    speed = np.abs(np.diff(trajectory.q, axis=0)) * trajectory.rate
    assert trajectory.rate == 30.0
    assert speed[0].max() < 1e-3  # rad/s
    assert speed[-1].max() < 1e-3


def test_shipped_trajectory_starts_at_its_start_posture(built: BuiltTask) -> None:
    np.testing.assert_allclose(built.trajectory.q[0], built.task.start_posture, atol=1e-6)


def test_circle_is_three_loops_in_24_s_starting_at_the_papers_u1() -> None:
    circle = build("circle")
    assert circle.trajectory.duration == pytest.approx(24.0)
    np.testing.assert_allclose(circle.trajectory.q[0], REHAB, atol=1e-6)
    positions = circle.flange_poses[:, :3, 3]
    radius = np.linalg.norm(positions - [0.536696, 0.0, 0.491244], axis=1)
    np.testing.assert_allclose(radius, 0.10, atol=1e-4)


def test_drinking_lasts_9_s_and_lifts_the_hand_to_the_mouth() -> None:
    drinking = build("drinking")
    assert drinking.trajectory.duration == pytest.approx(9.0)
    height = drinking.flange_poses[:, 2, 3]
    assert 0.18 < height.max() - height[0] < 0.30
    assert drinking.learned is not None
    assert isinstance(drinking.task, DrinkingTask)
    assert drinking.learned.mixture.n_components in drinking.task.candidates


def test_building_a_task_twice_gives_the_same_trajectory() -> None:
    path = DEFAULT_CONFIG_DIR / "drinking.yaml"
    first = build_task(load_task(path)).trajectory
    np.testing.assert_array_equal(first.q, build("drinking").trajectory.q)


def _line(robot: RobotModel, count: int, step: float) -> tuple[np.ndarray, np.ndarray]:
    start = forward_kinematics(robot, REHAB)
    poses = np.repeat(start[None], count, axis=0)
    poses[:, 1, 3] += step * np.arange(count)
    return np.arange(count) / 30.0, poses


def test_unreachable_pose_is_reported_with_its_sample(robot: RobotModel) -> None:
    t, poses = _line(robot, 10, 0.001)
    poses[6, :3, 3] = [1.5, 0.0, 0.5]
    with pytest.raises(UnreachablePoseError, match=r"sample 6 \(t = 0.200 s\).*residual"):
        joint_path(robot, t, poses, REHAB, REHAB)


def test_too_fast_path_is_reported_with_its_sample_and_joint(robot: RobotModel) -> None:
    t, poses = _line(robot, 10, 0.001)
    poses[4:, 1, 3] += 0.05  # 5 cm in one period: 1.5 m/s
    with pytest.raises(PathLimitError, match=r"sample 4 \(t = 0.133 s\): joint A\d moves"):
        joint_path(robot, t, poses, REHAB, REHAB)


def test_slow_line_is_followed_and_reported(robot: RobotModel) -> None:
    t, poses = _line(robot, 30, 0.001)
    q, report = joint_path(robot, t, poses, REHAB, REHAB)
    assert q.shape == (30, 7)
    assert report.max_position_error_m < 1e-9
    assert report.velocity_share.max() < 0.1
    assert report.position_margin_rad.min() > np.deg2rad(5.0)

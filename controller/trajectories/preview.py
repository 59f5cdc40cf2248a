"""A one-page picture of a trajectory: the Cartesian path and the seven joints against limits.

Top left, the flange path in 3D in the robot's base frame, with (drinking task) the
demonstrations mapped the same way and the GMR 2-sigma band as a ribbon along the largest axis
of the position covariance. Top right, the flange position over time (with the 2-sigma band) and
the orientation (the hand's Euler angles with their band for the drinking task). Below, every
joint's angle against its range and the configured margin, and each joint's largest speed as a
share of its limit.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from controller.trajectories.joint_space import velocity_shares
from controller.trajectories.pose import euler_from_rotation
from controller.trajectories.tasks import BuiltTask
from controller.trajectories.trajectory import JointTrajectory
from kstpy.kinematics import forward_kinematics
from kstpy.models import RobotModel

__all__ = ["PreviewReport", "draw_preview", "flange_path"]


@dataclass(frozen=True)
class PreviewReport:
    """What a preview shows, in numbers.

    Attributes
    ----------
    name : str
        The trajectory's name or file.
    png : Path
        The written picture.
    samples : int
    rate : float, Hz
    duration : float, s
    velocity_share : ndarray, shape (7,)
        Each joint's largest speed as a share of its limit.
    max_velocity_share : float
        The largest of them.
    max_velocity_joint : str
        Which joint it is (``"A1"`` .. ``"A7"``).
    max_velocity : float, rad/s
        That joint's largest speed.
    position_margin_rad : ndarray, shape (7,), rad
        Each joint's smallest distance to its range's ends.
    max_position_error_m : float or None, m
        Largest IK position residual (None for a saved trajectory, which has no task).
    max_orientation_error_rad : float or None, rad
        Largest IK orientation residual.
    """

    name: str
    png: Path
    samples: int
    rate: float
    duration: float
    velocity_share: NDArray[np.float64]
    max_velocity_share: float
    max_velocity_joint: str
    max_velocity: float
    position_margin_rad: NDArray[np.float64]
    max_position_error_m: float | None
    max_orientation_error_rad: float | None


def flange_path(robot: RobotModel, trajectory: JointTrajectory) -> NDArray[np.float64]:
    """Flange poses of every sample, shape (T, 4, 4), by forward kinematics."""
    return np.array([forward_kinematics(robot, q) for q in trajectory.q])


def _ribbon(
    positions: NDArray[np.float64], covariance: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Edges p -+ 2 sigma e of the band along each sample's largest covariance axis e."""
    values, vectors = np.linalg.eigh(covariance)
    axis = vectors[:, :, -1]
    for k in range(1, axis.shape[0]):
        if axis[k] @ axis[k - 1] < 0.0:
            axis[k] = -axis[k]
    half = 2.0 * np.sqrt(np.clip(values[:, -1], 0.0, None))[:, None] * axis
    return positions - half, positions + half


def draw_preview(
    out: Path,
    name: str,
    robot: RobotModel,
    trajectory: JointTrajectory,
    poses: NDArray[np.float64],
    built: BuiltTask | None,
    position_margin: float,
) -> None:
    """Write the preview PNG.

    Parameters
    ----------
    out : Path
        PNG file to write.
    name : str
        Title.
    robot : RobotModel
    trajectory : JointTrajectory
    poses : ndarray, shape (T, 4, 4)
        Flange poses of the trajectory, base frame.
    built : BuiltTask or None
        The task it was built from, for demonstrations and the GMR band.
    position_margin : float, rad
        Margin drawn inside every joint range.
    """
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    t = trajectory.t
    positions = poses[:, :3, 3]
    covariance = None if built is None else built.position_covariance
    figure = Figure(figsize=(16.0, 11.0), layout="constrained")
    grid = figure.add_gridspec(4, 4)
    figure.suptitle(
        f"{name}: {t.size} samples at {trajectory.rate:g} Hz, {trajectory.duration:.2f} s"
    )

    space = figure.add_subplot(grid[0:2, 0:2], projection="3d")
    for demo in [] if built is None else built.demonstrations:
        space.plot(*demo.T, color="tab:green", linewidth=0.6, alpha=0.7)
    if covariance is not None:
        low, high = _ribbon(positions, covariance)
        quads = [[low[k], low[k + 1], high[k + 1], high[k]] for k in range(positions.shape[0] - 1)]
        space.add_collection3d(Poly3DCollection(quads, facecolor="tab:red", alpha=0.15))
    space.plot(*positions.T, color="tab:red", linewidth=2.0, label="desired flange path")
    space.scatter(*positions[0], color="black", s=20, label="start")
    space.set_xlabel("x [m]")
    space.set_ylabel("y [m]")
    space.set_zlabel("z [m]")
    space.set_title(
        "flange path, base frame" + (" (GMR mean, 2 sigma band)" if covariance is not None else "")
    )
    space.legend(loc="upper left")
    space.set_box_aspect(np.ptp(positions, axis=0) + 0.05)

    position_axes = figure.add_subplot(grid[0, 2:4])
    for j, label in enumerate("xyz"):
        (line,) = position_axes.plot(t, positions[:, j], label=f"p{label}")
        if covariance is not None:
            sigma = np.sqrt(covariance[:, j, j])
            position_axes.fill_between(
                t,
                positions[:, j] - 2.0 * sigma,
                positions[:, j] + 2.0 * sigma,
                color=line.get_color(),
                alpha=0.2,
            )
    position_axes.set_ylabel("flange position [m]")
    position_axes.legend(loc="upper right", ncols=3)

    angle_axes = figure.add_subplot(grid[1, 2:4], sharex=position_axes)
    if built is not None and built.learned is not None:
        learned = built.learned
        for j, label in enumerate(("alpha", "beta", "gamma")):
            (line,) = angle_axes.plot(learned.t, learned.pose[:, j], label=label)
            sigma = np.sqrt(learned.covariance[:, j, j])
            angle_axes.fill_between(
                learned.t,
                learned.pose[:, j] - 2.0 * sigma,
                learned.pose[:, j] + 2.0 * sigma,
                color=line.get_color(),
                alpha=0.2,
            )
        angle_axes.set_ylabel("hand angles, capture frame [rad]")
    else:
        angles = np.unwrap(euler_from_rotation(poses[:, :3, :3]), axis=0)
        for j, label in enumerate(("roll", "pitch", "yaw")):
            angle_axes.plot(t, angles[:, j], label=label)
        angle_axes.set_ylabel("flange angles, base frame [rad]")
    angle_axes.set_xlabel("t [s]")
    angle_axes.legend(loc="upper right", ncols=3)

    shares = velocity_shares(robot, trajectory.q, trajectory.rate)
    for j in range(robot.dof):
        axes = figure.add_subplot(grid[2 + j // 4, j % 4])
        low_limit, high_limit = np.rad2deg([robot.position_min[j], robot.position_max[j]])
        margin = np.rad2deg(position_margin)
        axes.axhspan(low_limit, low_limit + margin, color="tab:red", alpha=0.15)
        axes.axhspan(high_limit - margin, high_limit, color="tab:red", alpha=0.15)
        axes.axhline(low_limit, color="tab:red", linewidth=1.0)
        axes.axhline(high_limit, color="tab:red", linewidth=1.0)
        axes.plot(t, np.rad2deg(trajectory.q[:, j]), color="tab:blue")
        axes.set_ylim(low_limit * 1.05, high_limit * 1.05)
        axes.set_title(f"{robot.joint_names[j]}: speed up to {shares[j]:.0%} of limit")
        axes.set_ylabel("deg")
        axes.set_xlabel("t [s]")
    bars = figure.add_subplot(grid[3, 3])
    bars.bar(list(robot.joint_names), 100.0 * shares, color="tab:blue")
    bars.axhline(100.0, color="tab:red", linewidth=1.0)
    bars.set_ylabel("largest speed, % of limit")
    bars.set_ylim(0.0, 110.0)
    figure.savefig(out, dpi=100)

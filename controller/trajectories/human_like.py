"""Human-like task paths learned from demonstrations (Section II), and their placement.

:func:`learn_path` puts the demonstrations' Euler angles on one branch, resamples every
demonstration onto a common grid for fitting (10 Hz by default: the motion's content is below
2 Hz, and BIC assumes independent samples, which 100 Hz motion-capture samples are not), fits
the GMM of eq. (3) over (t, xi), regresses the mean and covariance of xi on t at the trajectory
rate (eqs. (4)-(7)) and blends the first and last moments into rest.

:func:`anchored_placement` puts the learned hand path into the robot's workspace. The rotation
from the capture frame to the base (how the patient faces the robot) is configuration; the
translation, and the flange's orientation relative to the hand, follow from an anchor: the
path's first pose puts the flange exactly at a given flange pose (the forward kinematics of the
task's start posture). The flange then reproduces the hand's motion from its start, rotating
about the point where the hand grips the handle.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.trajectories.demos import Demonstration, unwrap_demonstrations
from controller.trajectories.gmr import GaussianMixture, fit_gmm, regress
from controller.trajectories.pose import transform, transform_from_pose
from controller.trajectories.profiles import hold_ends
from controller.trajectories.trajectory import sample_times

__all__ = ["LearnedPath", "Placement", "anchored_placement", "learn_path"]


@dataclass(frozen=True)
class LearnedPath:
    """The GMR estimate of a demonstrated motion, in the capture frame.

    Attributes
    ----------
    t : ndarray, shape (T,), s
    pose : ndarray, shape (T, 6)
        Conditional mean ``(alpha, beta, gamma, px, py, pz)``, rad and m (eq. (5)), held at rest
        at both ends.
    covariance : ndarray, shape (T, 6, 6)
        Conditional covariance (eq. (6)), in the same units squared.
    mixture : GaussianMixture
        The fitted GMM (eq. (3)).
    demonstrations : list of Demonstration
        The demonstrations it was learned from, angles unwrapped.
    """

    t: NDArray[np.float64]
    pose: NDArray[np.float64]
    covariance: NDArray[np.float64]
    mixture: GaussianMixture
    demonstrations: list[Demonstration]


def learn_path(
    demonstrations: Sequence[Demonstration],
    rate: float = 30.0,
    n_components: int | None = None,
    candidates: Sequence[int] = tuple(range(2, 21)),
    random_state: int = 0,
    fit_rate: float = 10.0,
    rest_blend: float = 0.4,
) -> LearnedPath:
    """Learn the mean path of demonstrations by GMM/GMR.

    Parameters
    ----------
    demonstrations : sequence of Demonstration
        Poses over time, all starting at t = 0.
    rate : float, Hz
        Rate of the learned path.
    n_components : int, optional
        Number of Gaussians; chosen by BIC among ``candidates`` if not given.
    candidates : sequence of int
        Numbers of Gaussians BIC chooses from.
    random_state : int
        Seed of the EM fit.
    fit_rate : float, Hz
        Rate the demonstrations are resampled to for fitting.
    rest_blend : float, s
        Length of the blend into rest at each end (:func:`~controller.trajectories.profiles.
        hold_ends`).

    Returns
    -------
    LearnedPath
        Sampled at ``rate`` over the shortest demonstration's duration, rounded down to whole
        periods.
    """
    aligned = unwrap_demonstrations(demonstrations)
    span = min(float(demo.t[-1]) for demo in aligned)
    if any(abs(float(demo.t[0])) > 1e-9 for demo in aligned):
        raise ValueError("every demonstration must start at t = 0")
    fit_times = sample_times(np.floor(span * fit_rate + 1e-9) / fit_rate, fit_rate)
    stacked = np.concatenate(
        [
            np.column_stack([np.interp(fit_times, demo.t, column) for column in demo.pose.T])
            for demo in aligned
        ]
    )
    mixture = fit_gmm(
        np.tile(fit_times, len(aligned)),
        stacked,
        n_components=n_components,
        candidates=candidates,
        random_state=random_state,
    )
    t = sample_times(np.floor(span * rate + 1e-9) / rate, rate)
    mean, covariance = regress(mixture, t)
    return LearnedPath(
        t=t,
        pose=hold_ends(t, mean, rest_blend),
        covariance=covariance,
        mixture=mixture,
        demonstrations=aligned,
    )


@dataclass(frozen=True)
class Placement:
    """Where a capture-frame hand path goes in the robot's base frame.

    ``flange(t) = capture_to_base @ hand(t) @ hand_to_flange``.

    Attributes
    ----------
    capture_to_base : ndarray, shape (4, 4)
        Pose of the capture frame in the base frame; translation in m.
    hand_to_flange : ndarray, shape (4, 4)
        Pose of the flange in the hand frame; translation in m.
    """

    capture_to_base: NDArray[np.float64]
    hand_to_flange: NDArray[np.float64]

    def flange_poses(self, hand_poses: ArrayLike) -> NDArray[np.float64]:
        """Flange poses, shape (T, 4, 4), of hand poses, shape (T, 6) (eq. (2)) or (T, 4, 4)."""
        hand = np.asarray(hand_poses, dtype=np.float64)
        if hand.shape[-1] == 6:
            hand = transform_from_pose(hand)
        return np.asarray(self.capture_to_base @ hand @ self.hand_to_flange, dtype=np.float64)


def anchored_placement(
    start_hand_pose: ArrayLike,
    anchor: ArrayLike,
    capture_to_base_rotation: ArrayLike,
    grip_offset: ArrayLike,
) -> Placement:
    """The placement that maps the path's start onto an anchor pose of the flange.

    Parameters
    ----------
    start_hand_pose : array_like, shape (6,)
        First pose of the hand path, capture frame (eq. (2)).
    anchor : array_like, shape (4, 4)
        Flange pose, base frame, that the first hand pose must give.
    capture_to_base_rotation : array_like, shape (3, 3)
        Orientation of the capture frame in the base frame.
    grip_offset : array_like, shape (3,), m
        Where the hand's origin (the grip) sits in the flange frame, e.g. (0, 0, 0.08) for a
        handle 8 cm along the flange axis.

    Returns
    -------
    Placement
        ``flange_poses`` of the start pose equals ``anchor``.
    """
    hand_start = transform_from_pose(np.asarray(start_hand_pose, dtype=np.float64))
    anchor_pose = np.asarray(anchor, dtype=np.float64)
    rotation = np.asarray(capture_to_base_rotation, dtype=np.float64)
    flange_in_hand = hand_start[:3, :3].T @ rotation.T @ anchor_pose[:3, :3]
    hand_in_flange = transform(flange_in_hand.T, np.asarray(grip_offset, dtype=np.float64))
    hand_to_flange = np.asarray(np.linalg.inv(hand_in_flange), dtype=np.float64)
    capture_to_base = np.asarray(
        anchor_pose @ hand_in_flange @ np.linalg.inv(hand_start), dtype=np.float64
    )
    return Placement(capture_to_base=capture_to_base, hand_to_flange=hand_to_flange)

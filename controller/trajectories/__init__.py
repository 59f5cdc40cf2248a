"""Training trajectories: the 3-circle task and the human-like drinking motion, in joint space.

The pipeline (Section II and IV-B of the paper): demonstrations (:mod:`.demos`, synthetic ones
from :mod:`.synthetic_demos`) -> GMM/GMR (:mod:`.gmr`, :mod:`.human_like`) or the circle
(:mod:`.circle`) -> flange poses in the base frame -> IK along the path (:mod:`.joint_space`,
on :mod:`kstpy.kinematics`) -> :class:`JointTrajectory`. Task files are read by :mod:`.tasks`;
:func:`load_trajectory` and :func:`initial_input` are what the engine calls.
"""

from controller.trajectories.library import initial_input, load_trajectory
from controller.trajectories.trajectory import JointTrajectory

__all__ = ["JointTrajectory", "initial_input", "load_trajectory"]

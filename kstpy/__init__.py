"""kstpy: an asyncio client for the KUKA Sunrise Toolbox (KST 1.7) TCP protocol.

The driver knows the wire protocol (:mod:`kstpy.protocol`), the connection
(:mod:`kstpy.connection`), the robot API (:mod:`kstpy.robot`, :mod:`kstpy.servo`),
Cartesian poses (:mod:`kstpy.kinematics_frames`) and what the robot is
(:mod:`kstpy.models`). It knows nothing of learning control. A blocking facade
for scripts is :mod:`kstpy.sync`.

::

    import kstpy
    async with await kstpy.connect(host, port=30001, timeout=3.0) as robot:
        q = await robot.get_joint_positions()
"""

from kstpy.connection import Connection, ConnectionState
from kstpy.errors import (
    KstConnectError,
    KstConnectionLostError,
    KstError,
    KstProtocolError,
    KstRefusedError,
    KstStateError,
    KstTimeoutError,
)
from kstpy.kinematics_frames import FLANGE, Pose, abc_from_matrix, arc_via_points, matrix_from_abc
from kstpy.robot import MotionResult, Robot, TorqueCondition, connect
from kstpy.servo import CartesianServo, ImpedanceServo, JointServo, JointVelocityServo

__all__ = [
    "FLANGE",
    "CartesianServo",
    "Connection",
    "ConnectionState",
    "ImpedanceServo",
    "JointServo",
    "JointVelocityServo",
    "KstConnectError",
    "KstConnectionLostError",
    "KstError",
    "KstProtocolError",
    "KstRefusedError",
    "KstStateError",
    "KstTimeoutError",
    "MotionResult",
    "Pose",
    "Robot",
    "TorqueCondition",
    "abc_from_matrix",
    "arc_via_points",
    "connect",
    "matrix_from_abc",
]

"""The simulated arm's physics: the only integrator, compiled with Numba, one call per batch.

Every physics step of the simulator runs here: :func:`run_steps` for the dynamic arm
(:class:`fake_robot.dynamics.PinocchioArm`), :func:`run_ideal` for the ideal one
(:class:`fake_robot.arm.KinematicArm`). Per step (docs/fake-robot-physics.md has the model and
its sources):

1. the set-point law (:class:`SetpointLaw`, built by :mod:`fake_robot.motion`) advances its
   set-point: KST's DirectServo step shaping, raw target smoothing, the velocity mode's
   trapezoidal rule, a timed joint path with its torque stops, or a fixed set-point; a set-point
   outside the joint range stops the batch before it moves anything;
2. every ``slow_period`` steps the servo's gravity feed-forward (its own, deliberately imperfect
   model) and the patient's force at the flange (:func:`patient_force`, with ``J^T F``) are
   sampled and held;
3. the joint PD with gravity compensation, saturated at the datasheet torques; gear friction;
4. forward dynamics by the articulated-body algorithm, with the patient's passive arm mass on
   the flange;
5. semi-implicit Euler with the velocity and range limits.

The chain (joint placements, axes, link inertias with the patient's arm mass, armature) and the
servo's gravity model are read from the two Pinocchio models by :func:`chain_from_pinocchio`;
only a serial chain of revolute joints is accepted. The algorithms (Featherstone, *Rigid Body
Dynamics Algorithms*, 2008, tables 7.1 and 5.1) are written out for 6-vectors ``(angular,
linear)``: ABA in base coordinates, gravity in each joint's frame.

``tests/test_compiled_physics.py`` checks each part against Pinocchio and whole sessions against
a plain Pinocchio loop kept in the tests (``tests/physics_oracle.py``). A step costs about 2.5 us
(``bench/bench_physics.py``). Numba caches the machine code next to this file (``__pycache__``),
so only the first simulator on a machine pays the compilation (about 20 s; ``make``'s install
step does it).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin
from numba import njit, types
from numba.experimental import structref
from numba.extending import overload
from numpy.typing import NDArray

__all__ = [
    "MODE_FIXED",
    "MODE_PATH",
    "MODE_RAW",
    "MODE_SHAPED",
    "MODE_VELOCITY",
    "STOP_DONE",
    "STOP_FINISHED",
    "STOP_SETPOINT",
    "ArmState",
    "Chain",
    "Kernel",
    "PatientTerms",
    "Scratch",
    "Servo",
    "SetpointLaw",
    "aba",
    "chain_from_pinocchio",
    "flange_acceleration",
    "flange_jacobian",
    "gravity_torques",
    "make_kernel",
    "make_scratch",
    "no_patient",
    "patient_force",
    "run_ideal",
    "run_steps",
    "set_law",
    "set_patient",
]

MODE_SHAPED = 0
"""Set-point law: KST joint DirectServo with step shaping (ServoTracker, shaped)."""
MODE_RAW = 1
"""Set-point law: raw target smoothing (ServoTracker, Cartesian servo and impedance mode)."""
MODE_FIXED = 2
"""Set-point law: the same set-point every step (hold)."""
MODE_VELOCITY = 3
"""Set-point law: the integrated velocity register (VelocityIntegrator)."""
MODE_PATH = 4
"""Set-point law: a timed path through joint waypoints (JointPath: PTP, lines, circles)."""

STOP_DONE = 0
"""run_steps finished every step."""
STOP_SETPOINT = 1
"""run_steps stopped before a step whose set-point leaves the joint range (the arm unchanged)."""
STOP_FINISHED = 2
"""run_steps stopped before a step because the path had finished."""

Array = NDArray[np.float64]


class Chain(NamedTuple):
    """A serial chain of revolute joints, as plain arrays (``n`` joints).

    Attributes
    ----------
    rotation : ndarray, shape (n, 3, 3)
        Joint frame i at q_i = 0 in frame i - 1 (the base for joint 0).
    translation : ndarray, shape (n, 3), m
        Origin of joint frame i in frame i - 1.
    axis : ndarray, shape (n, 3)
        Unit rotation axis of joint i in its own frame.
    mass : ndarray, shape (n,), kg
        Link masses (the last with the patient's arm load).
    com : ndarray, shape (n, 3), m
        Centre of mass of link i in frame i.
    inertia_com : ndarray, shape (n, 3, 3), kg m^2
        Rotational inertia of link i about its centre of mass, frame i axes.
    servo_inertia : ndarray, shape (n, 6, 6)
        The same for the servo's gravity model (mass and COM errors).
    armature : ndarray, shape (n,), kg m^2
        Reflected rotor inertia.
    flange_translation : ndarray, shape (3,), m
        Flange origin in the last joint's frame.
    gravity : ndarray, shape (3,), m/s^2
        Gravity in the base frame.
    """

    rotation: Array
    translation: Array
    axis: Array
    mass: Array
    com: Array
    inertia_com: Array
    servo_inertia: Array
    armature: Array
    flange_translation: Array
    gravity: Array


class Scratch(NamedTuple):
    """Work arrays of the kernels for ``n`` joints (:func:`make_scratch`); contents undefined."""

    e: Array  # (n, 3, 3) coordinate rotations parent -> joint frame
    rotation: Array  # (n, 3, 3) joint frames' orientations in the base frame
    ia: Array  # (n, 6, 6) articulated inertias
    vectors: Array  # (n, 6, 6): v, c, pA, U, (D, u), S
    matrix: Array  # (2, 6, 6) temporaries (the flange Jacobian uses their 3x3 corners)
    small: Array  # (4, 6) temporaries
    jacobian: Array  # (3, n) flange linear Jacobian
    frames: Array  # (2, n, 3) joint origins and axes in the base frame


def make_scratch(n: int) -> Scratch:
    """Work arrays for a chain of ``n`` joints."""
    return Scratch(
        e=np.zeros((n, 3, 3)),
        rotation=np.zeros((n, 3, 3)),
        ia=np.zeros((n, 6, 6)),
        vectors=np.zeros((n, 6, 6)),
        matrix=np.zeros((2, 6, 6)),
        small=np.zeros((4, 6)),
        jacobian=np.zeros((3, n)),
        frames=np.zeros((2, n, 3)),
    )


def chain_from_pinocchio(model: pin.Model, servo_model: pin.Model, flange_id: int) -> Chain:
    """Read a :class:`Chain` from a Pinocchio model and the servo's gravity model.

    Raises
    ------
    ValueError
        If the model is not a serial chain of 1-dof revolute joints, or the flange frame is not
        on the last joint, or the two models differ in their kinematics.
    """
    n = model.njoints - 1
    if model.nq != n or model.nv != n or list(model.parents) != [0, *range(n)]:
        raise ValueError("the compiled arm needs a serial chain of 1-dof joints")
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    axis = np.zeros((n, 3))
    for i in range(n):
        subspace = np.asarray(data.joints[i + 1].S).reshape(6)  # linear, angular
        if np.any(subspace[:3] != 0.0) or not np.isclose(np.linalg.norm(subspace[3:]), 1.0):
            raise ValueError(f"joint {model.names[i + 1]} is not a revolute joint")
        axis[i] = subspace[3:]
    frame = model.frames[flange_id]
    if frame.parentJoint != n or not np.allclose(frame.placement.rotation, np.eye(3)):
        raise ValueError("the flange frame must sit on the last joint, not rotated")
    for i in range(1, n + 1):
        if not model.jointPlacements[i].isApprox(servo_model.jointPlacements[i]):
            raise ValueError("the servo model's kinematics differ from the arm's")
    return Chain(
        rotation=np.array([model.jointPlacements[i].rotation for i in range(1, n + 1)]),
        translation=np.array([model.jointPlacements[i].translation for i in range(1, n + 1)]),
        axis=axis,
        mass=np.array([model.inertias[i].mass for i in range(1, n + 1)]),
        com=np.array([model.inertias[i].lever for i in range(1, n + 1)]),
        inertia_com=np.array([model.inertias[i].inertia for i in range(1, n + 1)]),
        servo_inertia=np.array(
            [_spatial_inertia(servo_model.inertias[i]) for i in range(1, n + 1)]
        ),
        armature=np.array(model.armature, dtype=np.float64),
        flange_translation=np.array(frame.placement.translation, dtype=np.float64),
        gravity=np.array(model.gravity.linear, dtype=np.float64),
    )


def _spatial_inertia(inertia: pin.Inertia) -> Array:
    """6x6 spatial inertia about the frame origin, ``(angular, linear)`` order."""
    matrix = np.asarray(inertia.matrix())  # Pinocchio's order: (linear, angular)
    order = [3, 4, 5, 0, 1, 2]
    return np.ascontiguousarray(matrix[np.ix_(order, order)])


# --- spatial algebra on 6-vectors (angular, linear) in the joints' frames ----------------------


@njit(cache=True)
def _joint_transforms(
    chain_rotation: Array, chain_translation: Array, axis: Array, q: Array, out_e: Array
) -> None:
    """out_e[i] = coordinate rotation from frame i - 1 to frame i at q_i, (3, 3) each."""
    for i in range(q.shape[0]):
        x, y, z = axis[i, 0], axis[i, 1], axis[i, 2]
        c, s = np.cos(q[i]), np.sin(q[i])
        t = 1.0 - c
        # Rodrigues: rotation of the joint about its axis, in its frame.
        r00, r01, r02 = c + t * x * x, t * x * y - s * z, t * x * z + s * y
        r10, r11, r12 = t * x * y + s * z, c + t * y * y, t * y * z - s * x
        r20, r21, r22 = t * x * z - s * y, t * y * z + s * x, c + t * z * z
        p = chain_rotation[i]
        # pose of frame i in frame i - 1: P R; the coordinate map parent -> child is (P R)^T.
        for row in range(3):
            a0 = p[row, 0] * r00 + p[row, 1] * r10 + p[row, 2] * r20
            a1 = p[row, 0] * r01 + p[row, 1] * r11 + p[row, 2] * r21
            a2 = p[row, 0] * r02 + p[row, 1] * r12 + p[row, 2] * r22
            out_e[i, 0, row] = a0
            out_e[i, 1, row] = a1
            out_e[i, 2, row] = a2


@njit(cache=True)
def _to_child(e: Array, r: Array, m: Array, out: Array) -> None:
    """out = X m: motion vector m of the parent frame in the child frame (E, r)."""
    wx, wy, wz = m[0], m[1], m[2]
    vx = m[3] - (r[1] * wz - r[2] * wy)
    vy = m[4] - (r[2] * wx - r[0] * wz)
    vz = m[5] - (r[0] * wy - r[1] * wx)
    for k in range(3):
        out[k] = e[k, 0] * wx + e[k, 1] * wy + e[k, 2] * wz
        out[3 + k] = e[k, 0] * vx + e[k, 1] * vy + e[k, 2] * vz


@njit(cache=True)
def _to_parent_force(e: Array, r: Array, f: Array, out: Array) -> None:
    """out += X^T f: force vector f of the child frame added in the parent frame (E, r)."""
    nx = e[0, 0] * f[0] + e[1, 0] * f[1] + e[2, 0] * f[2]
    ny = e[0, 1] * f[0] + e[1, 1] * f[1] + e[2, 1] * f[2]
    nz = e[0, 2] * f[0] + e[1, 2] * f[1] + e[2, 2] * f[2]
    fx = e[0, 0] * f[3] + e[1, 0] * f[4] + e[2, 0] * f[5]
    fy = e[0, 1] * f[3] + e[1, 1] * f[4] + e[2, 1] * f[5]
    fz = e[0, 2] * f[3] + e[1, 2] * f[4] + e[2, 2] * f[5]
    out[0] += nx + r[1] * fz - r[2] * fy
    out[1] += ny + r[2] * fx - r[0] * fz
    out[2] += nz + r[0] * fy - r[1] * fx
    out[3] += fx
    out[4] += fy
    out[5] += fz


@njit(cache=True)
def aba(chain: Chain, q: Array, dq: Array, tau: Array, scratch: Scratch, ddq: Array) -> None:
    """Articulated-body forward dynamics: ``ddq = (M(q) + A)^-1 (tau - c(q, dq) - g(q))``.

    ``q``, ``dq``, ``tau`` and ``ddq`` have shape (n,): rad, rad/s, N m, rad/s^2 (the links are
    ``chain.mass``, ``chain.com``, ``chain.inertia_com``, with ``chain.armature``). Every
    quantity is expressed in the base frame, about its origin, so that passing an articulated
    inertia to the parent is an addition (Featherstone 2008, section 7.3, in ground coordinates).
    """
    n = q.shape[0]
    e, rot, ia, vec = scratch.e, scratch.rotation, scratch.ia, scratch.vectors
    _joint_transforms(chain.rotation, chain.translation, chain.axis, q, e)
    # Pass 1, base to tip: frames, joint axes S, velocities v, velocity products c, inertias
    # and bias forces pA = v x* (I v).
    ox = oy = oz = 0.0
    for i in range(n):
        t = chain.translation[i]
        if i == 0:
            for k in range(3):
                for j in range(3):
                    rot[i, k, j] = e[i, j, k]
            ox, oy, oz = t[0], t[1], t[2]
        else:
            p = rot[i - 1]
            ox += p[0, 0] * t[0] + p[0, 1] * t[1] + p[0, 2] * t[2]
            oy += p[1, 0] * t[0] + p[1, 1] * t[1] + p[1, 2] * t[2]
            oz += p[2, 0] * t[0] + p[2, 1] * t[1] + p[2, 2] * t[2]
            for k in range(3):
                for j in range(3):
                    rot[i, k, j] = (
                        p[k, 0] * e[i, j, 0] + p[k, 1] * e[i, j, 1] + p[k, 2] * e[i, j, 2]
                    )
        r = rot[i]
        a = chain.axis[i]
        zx = r[0, 0] * a[0] + r[0, 1] * a[1] + r[0, 2] * a[2]
        zy = r[1, 0] * a[0] + r[1, 1] * a[1] + r[1, 2] * a[2]
        zz = r[2, 0] * a[0] + r[2, 1] * a[1] + r[2, 2] * a[2]
        big_s, v, c, pa = vec[i, 5], vec[i, 0], vec[i, 1], vec[i, 2]
        # S = (z, o x z): a rotation about the axis line through o, seen at the base origin.
        big_s[0], big_s[1], big_s[2] = zx, zy, zz
        big_s[3] = oy * zz - oz * zy
        big_s[4] = oz * zx - ox * zz
        big_s[5] = ox * zy - oy * zx
        for k in range(6):
            v[k] = (vec[i - 1, 0, k] if i > 0 else 0.0) + big_s[k] * dq[i]
        w0, w1, w2, l0, l1, l2 = v[0], v[1], v[2], v[3], v[4], v[5]
        j0, j1, j2 = big_s[0] * dq[i], big_s[1] * dq[i], big_s[2] * dq[i]
        j3, j4, j5 = big_s[3] * dq[i], big_s[4] * dq[i], big_s[5] * dq[i]
        # c = v x (S dq): angular w x jw, linear w x jl + l x jw.
        c[0] = w1 * j2 - w2 * j1
        c[1] = w2 * j0 - w0 * j2
        c[2] = w0 * j1 - w1 * j0
        c[3] = w1 * j5 - w2 * j4 + l1 * j2 - l2 * j1
        c[4] = w2 * j3 - w0 * j5 + l2 * j0 - l0 * j2
        c[5] = w0 * j4 - w1 * j3 + l0 * j1 - l1 * j0
        # The link's spatial inertia about the base origin, from its mass, COM and inertia.
        m = chain.mass[i]
        cl = chain.com[i]
        cx = ox + r[0, 0] * cl[0] + r[0, 1] * cl[1] + r[0, 2] * cl[2]
        cy = oy + r[1, 0] * cl[0] + r[1, 1] * cl[1] + r[1, 2] * cl[2]
        cz = oz + r[2, 0] * cl[0] + r[2, 1] * cl[1] + r[2, 2] * cl[2]
        inertia = chain.inertia_com[i]
        link = ia[i]
        for k in range(3):
            # (R Ic R^T)[k, j]
            t0 = r[k, 0] * inertia[0, 0] + r[k, 1] * inertia[1, 0] + r[k, 2] * inertia[2, 0]
            t1 = r[k, 0] * inertia[0, 1] + r[k, 1] * inertia[1, 1] + r[k, 2] * inertia[2, 1]
            t2 = r[k, 0] * inertia[0, 2] + r[k, 1] * inertia[1, 2] + r[k, 2] * inertia[2, 2]
            for j in range(3):
                link[k, j] = t0 * r[j, 0] + t1 * r[j, 1] + t2 * r[j, 2]
        # + m (|c|^2 1 - c c^T); off-diagonal blocks m c^ and its transpose; m 1.
        c2 = cx * cx + cy * cy + cz * cz
        com = (cx, cy, cz)
        for k in range(3):
            for j in range(3):
                link[k, j] += m * ((c2 if k == j else 0.0) - com[k] * com[j])
                link[3 + k, 3 + j] = m if k == j else 0.0
        link[0, 3], link[0, 4], link[0, 5] = 0.0, -m * cz, m * cy
        link[1, 3], link[1, 4], link[1, 5] = m * cz, 0.0, -m * cx
        link[2, 3], link[2, 4], link[2, 5] = -m * cy, m * cx, 0.0
        for k in range(3):
            for j in range(3):
                link[3 + j, k] = link[k, 3 + j]
        # h = I v; pA = v x* h: angular w x h_w + l x h_l, linear w x h_l.
        h0 = h1 = h2 = h3 = h4 = h5 = 0.0
        for j in range(6):
            vj = v[j]
            h0 += link[0, j] * vj
            h1 += link[1, j] * vj
            h2 += link[2, j] * vj
            h3 += link[3, j] * vj
            h4 += link[4, j] * vj
            h5 += link[5, j] * vj
        pa[0] = w1 * h2 - w2 * h1 + l1 * h5 - l2 * h4
        pa[1] = w2 * h0 - w0 * h2 + l2 * h3 - l0 * h5
        pa[2] = w0 * h1 - w1 * h0 + l0 * h4 - l1 * h3
        pa[3] = w1 * h5 - w2 * h4
        pa[4] = w2 * h3 - w0 * h5
        pa[5] = w0 * h4 - w1 * h3
    # Pass 2, tip to base: U = IA S, D = S.U + armature, u = tau - S.pA; the parent gets
    # IA - U U^T / D and pA + (IA - U U^T / D) c + U u / D.
    for i in range(n - 1, -1, -1):
        big_s, c, pa, big_u = vec[i, 5], vec[i, 1], vec[i, 2], vec[i, 3]
        link = ia[i]
        d = chain.armature[i]
        u = tau[i]
        for k in range(6):
            acc = 0.0
            for j in range(6):
                acc += link[k, j] * big_s[j]
            big_u[k] = acc
            d += big_s[k] * acc
            u -= big_s[k] * pa[k]
        vec[i, 4, 0] = d
        vec[i, 4, 1] = u
        if i == 0:
            continue
        uc = 0.0
        for k in range(6):
            uc += big_u[k] * c[k]
        scale = (u - uc) / d
        parent, parent_pa = ia[i - 1], vec[i - 1, 2]
        for k in range(6):
            acc = pa[k] + big_u[k] * scale
            uk = big_u[k] / d
            for j in range(6):
                acc += link[k, j] * c[j]
                parent[k, j] += link[k, j] - uk * big_u[j]
            parent_pa[k] += acc
    # Pass 3, base to tip: a = a_parent + c, ddq = (u - U.a) / D, a += S ddq; the base
    # accelerates at -gravity.
    a = scratch.small[0]
    a[0] = a[1] = a[2] = 0.0
    a[3], a[4], a[5] = -chain.gravity[0], -chain.gravity[1], -chain.gravity[2]
    for i in range(n):
        big_s, c, big_u = vec[i, 5], vec[i, 1], vec[i, 3]
        acc = 0.0
        for k in range(6):
            a[k] += c[k]
            acc += big_u[k] * a[k]
        ddq[i] = (vec[i, 4, 1] - acc) / vec[i, 4, 0]
        for k in range(6):
            a[k] += big_s[k] * ddq[i]


@njit(cache=True)
def gravity_torques(chain: Chain, q: Array, scratch: Scratch, out: Array) -> None:
    """Gravity torques ``g(q)`` (n,) [N m] of the servo's model (``chain.servo_inertia``)."""
    n = q.shape[0]
    e, vec = scratch.e, scratch.vectors
    base = scratch.small[1]
    _joint_transforms(chain.rotation, chain.translation, chain.axis, q, e)
    base[:3] = 0.0
    base[3:] = -chain.gravity
    for i in range(n):
        a, f = vec[i, 4], vec[i, 2]
        _to_child(e[i], chain.translation[i], base if i == 0 else vec[i - 1, 4], a)
        inertia = chain.servo_inertia[i]
        for k in range(6):
            acc = 0.0
            for j in range(6):
                acc += inertia[k, j] * a[j]
            f[k] = acc
    for i in range(n - 1, -1, -1):
        s, f = chain.axis[i], vec[i, 2]
        out[i] = s[0] * f[0] + s[1] * f[1] + s[2] * f[2]
        if i > 0:
            _to_parent_force(e[i], chain.translation[i], f, vec[i - 1, 2])


@njit(cache=True)
def flange_jacobian(chain: Chain, q: Array, scratch: Scratch, position: Array) -> None:
    """Flange position (3,) [m], base frame, into ``position``; its linear Jacobian (3, n)
    [m/rad] into ``scratch.jacobian`` (Pinocchio's LOCAL_WORLD_ALIGNED, linear rows)."""
    n = q.shape[0]
    e = scratch.e
    origins, axes = scratch.frames[0], scratch.frames[1]
    linear = scratch.jacobian
    rotation, product = scratch.matrix[0, :3, :3], scratch.matrix[1, :3, :3]
    origin = scratch.small[2, :3]
    _joint_transforms(chain.rotation, chain.translation, chain.axis, q, e)
    rotation[:, :] = 0.0
    for k in range(3):
        rotation[k, k] = 1.0
    origin[:] = 0.0
    for i in range(n):
        t, ei, s = chain.translation[i], e[i], chain.axis[i]
        for k in range(3):
            origin[k] += rotation[k, 0] * t[0] + rotation[k, 1] * t[1] + rotation[k, 2] * t[2]
        # base orientation of frame i: rotation E_i^T
        for k in range(3):
            for j in range(3):
                product[k, j] = (
                    rotation[k, 0] * ei[j, 0]
                    + rotation[k, 1] * ei[j, 1]
                    + rotation[k, 2] * ei[j, 2]
                )
        rotation[:, :] = product
        for k in range(3):
            origins[i, k] = origin[k]
            axes[i, k] = rotation[k, 0] * s[0] + rotation[k, 1] * s[1] + rotation[k, 2] * s[2]
    t = chain.flange_translation
    for k in range(3):
        position[k] = origin[k] + (
            rotation[k, 0] * t[0] + rotation[k, 1] * t[1] + rotation[k, 2] * t[2]
        )
    for i in range(n):
        r0 = position[0] - origins[i, 0]
        r1 = position[1] - origins[i, 1]
        r2 = position[2] - origins[i, 2]
        z = axes[i]
        linear[0, i] = z[1] * r2 - z[2] * r1
        linear[1, i] = z[2] * r0 - z[0] * r2
        linear[2, i] = z[0] * r1 - z[1] * r0


@njit(cache=True)
def flange_acceleration(chain: Chain, scratch: Scratch, out: Array) -> None:
    """The flange origin's classical acceleration minus gravity, ``a - g`` (3,) [m/s^2], base
    frame, from the state :func:`aba` leaves in ``scratch`` (its last call).

    ABA's third pass leaves the last link's spatial acceleration about the base origin with the
    base accelerating at ``-g``; the flange point ``p`` then accelerates at
    ``a_o + alpha x p + omega x v_p``, ``v_p = v_o + omega x p`` (Featherstone 2008, section 2.11).
    """
    n = chain.mass.shape[0]
    rot, vec = scratch.rotation, scratch.vectors
    ox = oy = oz = 0.0
    for i in range(n):
        t = chain.translation[i]
        if i == 0:
            ox, oy, oz = t[0], t[1], t[2]
        else:
            p = rot[i - 1]
            ox += p[0, 0] * t[0] + p[0, 1] * t[1] + p[0, 2] * t[2]
            oy += p[1, 0] * t[0] + p[1, 1] * t[1] + p[1, 2] * t[2]
            oz += p[2, 0] * t[0] + p[2, 1] * t[1] + p[2, 2] * t[2]
    r, f = rot[n - 1], chain.flange_translation
    px = ox + r[0, 0] * f[0] + r[0, 1] * f[1] + r[0, 2] * f[2]
    py = oy + r[1, 0] * f[0] + r[1, 1] * f[1] + r[1, 2] * f[2]
    pz = oz + r[2, 0] * f[0] + r[2, 1] * f[1] + r[2, 2] * f[2]
    v, a = vec[n - 1, 0], scratch.small[0]
    w0, w1, w2 = v[0], v[1], v[2]
    vx = v[3] + w1 * pz - w2 * py
    vy = v[4] + w2 * px - w0 * pz
    vz = v[5] + w0 * py - w1 * px
    out[0] = a[3] + a[1] * pz - a[2] * py + w1 * vz - w2 * vy
    out[1] = a[4] + a[2] * px - a[0] * pz + w2 * vx - w0 * vz
    out[2] = a[5] + a[0] * py - a[1] * px + w0 * vy - w1 * vx


class Servo(NamedTuple):
    """The arm's servo, friction and limits (constants of :func:`run_steps`), ``n`` joints.

    ``kp`` [N m/rad], ``kd`` [N m s/rad], ``tau_max`` [N m], ``viscous`` [N m s/rad],
    ``coulomb`` [N m], ``q_min``/``q_max`` [rad], ``v_max`` [rad/s]: shape (n,) each;
    ``servo_on`` 1.0 or 0.0; ``inverse_coulomb_velocity`` [s/rad]; ``h`` the step [s];
    ``slow_period`` steps between two samples of the gravity feed-forward and the patient;
    ``load_mass`` [kg] the patient's passive arm carried at the flange (part of the chain's last
    link), whose weight and inertial reaction count as external force; ``compliance`` (n,)
    [rad/(N m)] the joints' elasticity, ``elastic`` whether any is non-zero.
    """

    kp: Array
    kd: Array
    servo_on: float
    tau_max: Array
    viscous: Array
    coulomb: Array
    inverse_coulomb_velocity: float
    h: float
    q_min: Array
    q_max: Array
    v_max: Array
    slow_period: int
    load_mass: float
    compliance: Array
    elastic: bool


class ArmState(NamedTuple):
    """The arm's live arrays, updated in place by :func:`run_steps` (shape (n,) unless noted).

    ``q`` [rad], ``dq`` [rad/s], ``ddq`` [rad/s^2]; ``feedforward`` (the held g_hat),
    ``tau_motor``, ``tau_net``, ``tau_ext`` (``J^T`` of the held patient force) [N m];
    ``patient_force`` (3,) [N], ``flange_position`` (3,) [m], ``flange_velocity`` (3,) [m/s], as
    last sampled; ``load_force`` (3,) [N]: the passive arm's ``m (g - a)`` at the last step;
    ``deflection`` [rad]: link minus motor position, the compliance times the external joint
    torques, as last sampled (the servo reads and regulates ``q - deflection``).
    """

    q: Array
    dq: Array
    ddq: Array
    feedforward: Array
    tau_motor: Array
    tau_net: Array
    tau_ext: Array
    patient_force: Array
    flange_position: Array
    flange_velocity: Array
    load_force: Array
    deflection: Array


class SetpointLaw(NamedTuple):
    """The set-point law of a batch (:mod:`fake_robot.motion`): a ``MODE_*`` and its numbers.

    Every law advances ``setpoint`` (n,) [rad] in place, once per step, and the arm tracks it
    (``target`` for ``MODE_FIXED``). Fields a mode does not use are empty or zero.

    * ``MODE_SHAPED`` / ``MODE_RAW``: ``target`` (n,) [rad] the servo's target register;
      ``gain`` = dt / horizon; ``neg_gain_a`` = -gain a, ``neg_inv_b2`` = -1 / b^2 [1/rad^2]
      (step shaping); ``step_max`` (n,) [rad] the largest set-point move per step.
    * ``MODE_FIXED``: ``target`` (n,) [rad], the same set-point every step.
    * ``MODE_VELOCITY``: ``target`` (n,) [rad/s] the velocity register, ``previous`` (n,) the
      velocity of the step before, ``gain`` = dt / 2, ``step_max`` as above.
    * ``MODE_PATH``: ``waypoints`` (N, n) [rad] joined linearly, the quintic time law at
      ``step_tau`` = dt / duration per step; ``progress`` (3,) int64: steps taken, finished
      (0/1), interrupted (0/1); ``stops`` (m, 3): torque-stop triples (joint index, low, high
      [N m]) on the external joint torques, checked before every step.
    """

    mode: int
    target: Array
    setpoint: Array
    gain: float
    neg_gain_a: float
    neg_inv_b2: float
    step_max: Array
    previous: Array
    waypoints: Array
    progress: NDArray[np.int64]
    step_tau: float
    stops: Array


class PatientTerms(NamedTuple):
    """What :func:`run_steps` needs of the patient (:meth:`fake_robot.patient.Patient.terms`).

    ``present`` False: no patient (no force, no sampling). ``series`` (m, 3) [N]: the
    time-dependent force rows of session steps ``first_step ... first_step + m - 1``;
    ``damping``, ``stiffness``: B / K [s] and K [N/m]; ``spastic`` with ``shoulder`` (3,) [m],
    ``stretch_at_start`` [m], ``velocity`` [m/s], ``reflex_damping`` [N s/m],
    ``reflex_stiffness`` [N/m], ``threshold`` [m], ``threshold_slope`` [s], ``catch_force``
    [N], ``catch_duration`` [s], ``dt`` [s]; ``catch`` (2,) int64: armed (0/1) and the start
    step of the catch (-1: none), updated in place; ``record`` (r, 3) [m/s]: row ``k``
    receives the flange velocity the patient last felt at session step ``k`` (``k < r``; its
    next repetition anticipates with it).
    """

    present: bool
    series: Array
    first_step: int
    damping: float
    stiffness: float
    spastic: bool
    shoulder: Array
    stretch_at_start: float
    velocity: float
    reflex_damping: float
    reflex_stiffness: float
    threshold: float
    threshold_slope: float
    catch_force: float
    catch_duration: float
    dt: float
    catch: NDArray[np.int64]
    record: Array


def no_patient(dt: float) -> PatientTerms:
    """The :class:`PatientTerms` of a free flange (``present`` False) at physics step ``dt``."""
    return PatientTerms(
        False, np.zeros((1, 3)), 0, 0.0, 0.0, False, np.zeros(3), 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 1.0, dt, np.array([1, -1], dtype=np.int64), np.zeros((1, 3)),
    )  # fmt: skip


# --- the kernel's state: one object per arm -------------------------------------------------


@structref.register
class KernelType(types.StructRef):  # type: ignore[misc]
    """Numba's type of a :class:`Kernel`: its six parts, typed by the NamedTuples they hold."""

    def preprocess_fields(self, fields: Any) -> tuple[tuple[str, Any], ...]:
        unliteral: Any = types.unliteral
        return tuple((name, unliteral(typ)) for name, typ in fields)


class Kernel(structref.StructRefProxy):  # type: ignore[misc]
    """An arm's whole kernel state in one native object (:func:`make_kernel`).

    It holds a :class:`Chain`, :class:`Servo`, :class:`ArmState`, :class:`SetpointLaw`,
    :class:`PatientTerms` and :class:`Scratch` by reference to their arrays, so the arm reads
    and writes those arrays from Python as before, while a kernel call passes one object
    instead of some 75 arrays (a call costs a few microseconds instead of about 40). Python
    never reads its fields: it swaps the law (:func:`set_law`) and the patient's rows
    (:func:`set_patient`) when they change. The fields, as compiled code sees them:
    """

    chain: Chain
    servo: Servo
    state: ArmState
    law: SetpointLaw
    patient: PatientTerms
    scratch: Scratch


structref.define_boxing(KernelType, Kernel)  # type: ignore[no-untyped-call]


def _new_kernel(
    chain: Chain,
    servo: Servo,
    state: ArmState,
    law: SetpointLaw,
    patient: PatientTerms,
    scratch: Scratch,
) -> Kernel:
    """Compiled code only (:func:`make_kernel`)."""
    raise NotImplementedError


@overload(_new_kernel)
def _new_kernel_typed(
    chain: Any, servo: Any, state: Any, law: Any, patient: Any, scratch: Any
) -> Any:
    kernel_type = KernelType(  # type: ignore[no-untyped-call]
        [
            ("chain", chain),
            ("servo", servo),
            ("state", state),
            ("law", law),
            ("patient", patient),
            ("scratch", scratch),
        ]
    )

    # Numba wants the same annotations on the typing and the implementation function.
    def build(chain: Any, servo: Any, state: Any, law: Any, patient: Any, scratch: Any) -> Any:
        kernel: Any = structref.new(kernel_type)  # type: ignore[call-arg]
        kernel.chain = chain
        kernel.servo = servo
        kernel.state = state
        kernel.law = law
        kernel.patient = patient
        kernel.scratch = scratch
        return kernel

    return build


@njit(cache=True)
def make_kernel(
    chain: Chain,
    servo: Servo,
    state: ArmState,
    law: SetpointLaw,
    patient: PatientTerms,
    scratch: Scratch,
) -> Kernel:
    """The :class:`Kernel` of an arm: its parts, their arrays shared, not copied."""
    return _new_kernel(chain, servo, state, law, patient, scratch)


@njit(cache=True)
def set_law(kernel: Kernel, law: SetpointLaw) -> None:
    """Make ``law`` the set-point law of the kernel's next steps."""
    kernel.law = law


@njit(cache=True)
def set_patient(kernel: Kernel, patient: PatientTerms) -> None:
    """Give the kernel the patient's terms (new rows, a new session's numbers)."""
    kernel.patient = patient


@njit(cache=True)
def patient_force(
    patient: PatientTerms, step: int, position: Array, velocity: Array, out: Array
) -> None:
    """The patient's force (3,) [N] at session ``step`` (:class:`fake_robot.patient.Patient`).

    Muscle tone ``K (rest - p) - B v`` (the ``K rest`` term is in the series row with the tremor
    and the interaction noise) and the spastic stretch reflex with its catch
    (docs/fake-robot-physics.md, "Patient").
    """
    row = patient.series[step - patient.first_step]
    for k in range(3):
        out[k] = row[k] - (velocity[k] * patient.damping + position[k]) * patient.stiffness
    if not patient.spastic:
        return
    ux = position[0] - patient.shoulder[0]
    uy = position[1] - patient.shoulder[1]
    uz = position[2] - patient.shoulder[2]
    length = np.sqrt(ux * ux + uy * uy + uz * uz)
    if length == 0.0:
        return
    stretch_speed = (ux * velocity[0] + uy * velocity[1] + uz * velocity[2]) / length
    catch = patient.catch
    magnitude = 0.0
    if stretch_speed > patient.velocity:
        threshold_length = (
            patient.stretch_at_start + patient.threshold - patient.threshold_slope * stretch_speed
        )
        magnitude = patient.reflex_damping * (stretch_speed - patient.velocity) + (
            patient.reflex_stiffness * max(0.0, length - threshold_length)
        )
        if catch[0] == 1:
            catch[0] = 0
            catch[1] = step
    elif stretch_speed < 0.0:
        catch[0] = 1
    if catch[1] >= 0:
        elapsed = (step - catch[1]) * patient.dt
        if elapsed < patient.catch_duration:
            magnitude += patient.catch_force * np.sin(np.pi * elapsed / patient.catch_duration)
        else:
            catch[1] = -1
    if magnitude != 0.0:
        scale = magnitude / length
        out[0] -= scale * ux
        out[1] -= scale * uy
        out[2] -= scale * uz


@njit(cache=True)
def _sample_patient(
    chain: Chain, state: ArmState, patient: PatientTerms, scratch: Scratch, step: int
) -> None:
    """Sample the patient's force at the flange's pose and velocity; its torques ``J^T F``."""
    n = state.q.shape[0]
    flange_jacobian(chain, state.q, scratch, state.flange_position)
    linear = scratch.jacobian
    for k in range(3):
        acc = 0.0
        for j in range(n):
            acc += linear[k, j] * state.dq[j]
        state.flange_velocity[k] = acc
    patient_force(patient, step, state.flange_position, state.flange_velocity, state.patient_force)
    force = state.patient_force
    for j in range(n):
        state.tau_ext[j] = (
            force[0] * linear[0, j] + force[1] * linear[1, j] + force[2] * linear[2, j]
        )


@njit(cache=True)
def _sample_deflection(chain: Chain, servo: Servo, state: ArmState, scratch: Scratch) -> None:
    """The joints' deflection under the external force: compliance times ``J(q)^T F``."""
    n = state.q.shape[0]
    flange_jacobian(chain, state.q, scratch, scratch.small[3, :3])
    linear = scratch.jacobian
    for j in range(n):
        tau = 0.0
        for k in range(3):
            tau += linear[k, j] * (state.patient_force[k] + state.load_force[k])
        state.deflection[j] = servo.compliance[j] * tau


@njit(cache=True)
def _stopped_by_torque(chain: Chain, state: ArmState, law: SetpointLaw, scratch: Scratch) -> bool:
    """Whether a torque stop of ``law`` is breached: ``J(q)^T (F_patient + F_load)``, as
    :meth:`fake_robot.dynamics.PinocchioArm.external_torques` reads it between steps."""
    flange_jacobian(chain, state.q, scratch, scratch.small[3, :3])
    linear = scratch.jacobian
    force = state.patient_force
    load = state.load_force
    for i in range(law.stops.shape[0]):
        j = int(law.stops[i, 0])
        tau = 0.0
        for k in range(3):
            tau += linear[k, j] * (force[k] + load[k])
        if not (law.stops[i, 1] <= tau <= law.stops[i, 2]):
            return True
    return False


@njit(cache=True)
def _advance_setpoint(
    law: SetpointLaw, q: Array, deflection: Array, q_min: Array, q_max: Array, stopped: bool
) -> bool:
    """Advance ``law.setpoint`` one step from the measured ``q - deflection``; False once a path
    is over (no step to take). ``stopped``: a torque stop of a path fired before this step."""
    n = q.shape[0]
    sp = law.setpoint
    mode = law.mode
    if mode == MODE_FIXED:
        return True
    if mode == MODE_PATH:
        progress = law.progress
        if progress[1] == 1:
            return False
        if stopped:
            # Sunrise breakWhen: the motion ends where its set-point is.
            progress[1] = 1
            progress[2] = 1
            return True
        progress[0] += 1
        tau = progress[0] * law.step_tau
        points = law.waypoints
        if tau >= 1.0:
            progress[1] = 1
            for j in range(n):
                sp[j] = points[points.shape[0] - 1, j]
            return True
        segments = points.shape[0] - 1
        s = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        position = s * segments
        segment = min(int(position), segments - 1)
        fraction = position - segment
        for j in range(n):
            start = points[segment, j]
            sp[j] = (points[segment + 1, j] - start) * fraction + start
        return True
    for j in range(n):
        bound = law.step_max[j]
        if mode == MODE_SHAPED:
            # KST's step shaping (docs/fake-robot-physics.md, "Servo modes"):
            # u = gain (q_m + s(e) - sp), gain s(e) = -sign(e) gain a expm1(-(e/b)^2).
            measured = q[j] - deflection[j]
            e = law.target[j] - measured
            u = (
                np.copysign(np.expm1(e * e * law.neg_inv_b2) * law.neg_gain_a, e)
                + (measured - sp[j]) * law.gain
            )
        elif mode == MODE_RAW:
            u = (law.target[j] - sp[j]) * law.gain
        else:  # MODE_VELOCITY: the trapezoidal rule
            u = (law.target[j] + law.previous[j]) * law.gain
            law.previous[j] = law.target[j]
        u = bound if u > bound else u
        sp[j] = sp[j] + (-bound if u < -bound else u)
        if mode == MODE_VELOCITY:
            sp[j] = min(max(sp[j], q_min[j]), q_max[j])
    return True


@njit(cache=True)
def _begin_step(
    chain: Chain,
    servo: Servo,
    state: ArmState,
    law: SetpointLaw,
    patient: PatientTerms,
    scratch: Scratch,
    session_step: int,
    resample: bool,
) -> int:
    """The start of a step in both kernels: a path's torque stops, the set-point law, the range
    check of the set-point. -1 to take the step, else the ``STOP_*`` code. ``resample``: sample
    the patient's force for the torque stops first (the ideal arm holds none)."""
    stopped = False
    if law.mode == MODE_PATH and law.stops.shape[0] > 0 and law.progress[1] == 0:
        if resample and patient.present:
            _sample_patient(chain, state, patient, scratch, session_step)
        stopped = _stopped_by_torque(chain, state, law, scratch)
    if not _advance_setpoint(law, state.q, state.deflection, servo.q_min, servo.q_max, stopped):
        return STOP_FINISHED
    q_dest = law.target if law.mode == MODE_FIXED else law.setpoint
    for j in range(q_dest.shape[0]):
        if not (servo.q_min[j] <= q_dest[j] <= servo.q_max[j]):
            return STOP_SETPOINT
    return -1


@njit(cache=True)
def run_steps(kernel: Kernel, session_step: int, steps: int) -> tuple[int, int, int]:
    """Advance up to ``steps`` physics steps of the dynamic arm; see :meth:`Arm.run`.

    Returns
    -------
    (taken, stop, session_step) : tuple of int
        Steps taken; ``STOP_DONE``; ``STOP_SETPOINT`` when step ``taken``'s set-point (left in
        ``law.setpoint``, or ``law.target`` for ``MODE_FIXED``) is outside the joint range and
        the arm is unchanged; ``STOP_FINISHED`` when a path ended before step ``taken``; the
        session step counter after the batch.
    """
    chain, servo, state, scratch = kernel.chain, kernel.servo, kernel.state, kernel.scratch
    law, patient = kernel.law, kernel.patient
    n = state.q.shape[0]
    q, dq, ddq = state.q, state.dq, state.ddq
    q_dest = law.target if law.mode == MODE_FIXED else law.setpoint
    h = servo.h
    for taken in range(steps):
        # 1. the set-point law and its check
        stop = _begin_step(chain, servo, state, law, patient, scratch, session_step, False)
        if stop >= 0:
            return taken, stop, session_step
        # 6. the slowly varying torques, sampled and held
        if session_step % servo.slow_period == 0:
            if servo.servo_on != 0.0:
                gravity_torques(chain, q, scratch, state.feedforward)
            if patient.present:
                _sample_patient(chain, state, patient, scratch, session_step)
            if servo.elastic:
                _sample_deflection(chain, servo, state, scratch)
        if patient.present and session_step < patient.record.shape[0]:
            row = patient.record[session_step]
            for k in range(3):
                row[k] = state.flange_velocity[k]
        session_step += 1
        # 2.-3. servo torque, saturated; friction; the net joint torque
        for j in range(n):
            measured = q[j] - state.deflection[j]
            tau = servo.servo_on * (
                state.feedforward[j] + servo.kp[j] * (q_dest[j] - measured) - servo.kd[j] * dq[j]
            )
            tau = min(tau, servo.tau_max[j])
            tau = max(tau, -servo.tau_max[j])
            state.tau_motor[j] = tau
            shape = np.tanh(dq[j] * servo.inverse_coulomb_velocity)
            state.tau_net[j] = (
                -servo.viscous[j] * dq[j] - servo.coulomb[j] * shape + state.tau_ext[j] + tau
            )
        # 4. forward dynamics (and the passive arm's reaction); 5. semi-implicit Euler with the
        # velocity and range limits
        aba(chain, q, dq, state.tau_net, scratch, ddq)
        if servo.load_mass > 0.0:
            flange_acceleration(chain, scratch, state.load_force)
            for k in range(3):
                state.load_force[k] *= -servo.load_mass
        for j in range(n):
            q[j] += h * dq[j] + h * h * ddq[j]
            dq[j] += h * ddq[j]
            if dq[j] > servo.v_max[j] or dq[j] < -servo.v_max[j]:
                clamped = min(max(dq[j], -servo.v_max[j]), servo.v_max[j])
                q[j] -= h * (dq[j] - clamped)
                dq[j] = clamped
            if q[j] > servo.q_max[j]:
                q[j] = servo.q_max[j]
                dq[j] = 0.0
            elif q[j] < servo.q_min[j]:
                q[j] = servo.q_min[j]
                dq[j] = 0.0
    return steps, STOP_DONE, session_step


@njit(cache=True)
def run_ideal(kernel: Kernel, session_step: int, steps: int) -> tuple[int, int, int]:
    """Advance up to ``steps`` steps of the ideal arm (:class:`fake_robot.arm.KinematicArm`).

    Each step the arm moves to the set-point, by at most ``v_max h`` per joint; ``dq`` is the
    last step's velocity. The patient does not move it; with torque stops, the patient's force
    is sampled every step at the flange (``state.load_force`` holds the arm's weight). Returns
    as :func:`run_steps`.
    """
    chain, servo, state, scratch = kernel.chain, kernel.servo, kernel.state, kernel.scratch
    law, patient = kernel.law, kernel.patient
    n = state.q.shape[0]
    q, dq = state.q, state.dq
    q_dest = law.target if law.mode == MODE_FIXED else law.setpoint
    h = servo.h
    for taken in range(steps):
        stop = _begin_step(chain, servo, state, law, patient, scratch, session_step, True)
        if stop >= 0:
            return taken, stop, session_step
        session_step += 1
        for j in range(n):
            bound = servo.v_max[j] * h
            step = q_dest[j] - q[j]
            step = bound if step > bound else step
            step = -bound if step < -bound else step
            q[j] += step
            dq[j] = step / h
    return steps, STOP_DONE, session_step

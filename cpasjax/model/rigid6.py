"""Six-degree-of-freedom rigid bodies (issue 16, step 1): attitude, kinematics, Euler's equations.

Frames. Earth: x forward (flight direction), y right, z down, ft - the planar model's x-z plane
with y added so that the frame is right-handed; gravity +z. Body: x forward along the vehicle
axis, y right, z down (MODEL.md Sec. 1 in the plane). Attitude: the unit quaternion
``quat = (w, x, y, z)`` (scalar first) of the body-to-earth rotation, v_earth = R(quat) v_body;
singularity-free (Euler angles are outputs only, :func:`euler_deg`). Body rates
``omega_rps = (p, q, r)`` about body x, y, z, rad/s. A pitch angle theta is the rotation about
+y by theta: R_y(theta) maps body x to earth (cos theta, 0, -sin theta), which is the planar
model's ``body_axes(theta)`` (nose up positive), and the planar pitch rate is omega_y.

Equations (per body; ``f(t, y, args)`` form in :func:`rigid_body_rhs`):

- translation, earth frame: d pos / dt = vel; m d vel / dt = F_earth + m g e_z;
- attitude: d quat / dt = 0.5 quat (x) (0, omega) + k_norm (1 - |quat|^2) quat (the second term,
  zero on the unit sphere, pulls an integration's drift of |quat| back: Baumgarte stabilisation,
  ``NORM_GAIN_PER_S``);
- rotation, body frame (Euler): I d omega / dt = M_body - omega x (I omega), I the full 3x3
  inertia tensor about the CG in body axes (products of inertia where the reference gives none:
  zero).

With a force in the x-z plane, a moment about y only, zero y position/velocity and zero roll and
yaw, every out-of-plane derivative is exactly zero and the in-plane ones are the planar body
equations (:func:`to_planar`, :func:`from_planar`; tested in tests/test_rigid6.py).
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax.numpy as jnp

from ..physics.lines import segment_tension_lbf

__all__ = [
    "NORM_GAIN_PER_S",
    "Body6",
    "RigidBody6",
    "angular_momentum_earth",
    "body_point",
    "dcm",
    "euler_deg",
    "from_planar",
    "kinetic_energy",
    "quat_from_euler",
    "quat_mul",
    "rigid_body_rhs",
    "segment_force_lbf",
    "to_planar",
]

NORM_GAIN_PER_S = 10.0
"""Gain k_norm of the quaternion-norm stabilisation term, 1/s (well below the rate
dynamics of interest, well above the drift an adaptive solver leaves)."""


class Body6(eqx.Module):
    """The state of one rigid body (or a batch: leading axes broadcast)."""

    pos_ft: Any
    """(..., 3) CG position, earth frame (x forward, y right, z down), ft."""
    vel_fps: Any
    """(..., 3) CG velocity, earth frame, ft/s."""
    quat: Any
    """(..., 4) body-to-earth attitude quaternion (w, x, y, z), unit norm."""
    omega_rps: Any
    """(..., 3) body rates (p, q, r) about body x, y, z, rad/s."""


class RigidBody6(eqx.Module):
    """Mass properties of one body: ``mass_slug`` (slug = lbf s^2/ft) and ``inertia_slug_ft2``,
    the (3, 3) symmetric inertia tensor about the CG in body axes, slug ft^2 (the products of
    inertia enter with their sign:
    I = [[Ixx, -Ixy, -Ixz], [-Ixy, Iyy, -Iyz], [-Ixz, -Iyz, Izz]])."""

    mass_slug: Any
    inertia_slug_ft2: Any

    @staticmethod
    def from_principal(mass_slug, ixx, iyy, izz, ixy=0.0, ixz=0.0, iyz=0.0) -> RigidBody6:
        """A body from its moments (slug ft^2) and products of inertia (zero unless given).

        Arguments:
            mass_slug: mass, slug.
            ixx, iyy, izz: moments of inertia about the body axes through the CG, slug ft^2.
            ixy, ixz, iyz: products of inertia (e.g. Ixy = int x y dm), slug ft^2, entered in
                the tensor with a minus sign (class doc); default 0.

        Returns:
            The :class:`RigidBody6` (float arrays).
        """
        i_t = jnp.array([[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]], dtype=float)
        return RigidBody6(jnp.asarray(mass_slug, dtype=float), i_t)


def quat_mul(a, b):
    """Hamilton product a (x) b of quaternions (w, x, y, z); shapes (..., 4).

    Arguments:
        a: left factor(s), (..., 4), scalar first.
        b: right factor(s), (..., 4), scalar first (broadcast against ``a``).

    Returns:
        The product(s), (..., 4), scalar first.
    """
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def dcm(quat):
    """Body-to-earth rotation matrix R(quat), (..., 3, 3): v_earth = R v_body. The quaternion is
    normalised first (a drifted norm does not scale vectors).

    Arguments:
        quat: body-to-earth attitude quaternion(s) (w, x, y, z), (..., 4), any non-zero norm.

    Returns:
        R, (..., 3, 3): column j is body axis j in the earth frame.
    """
    q = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quat_from_euler(roll_rad, pitch_rad, yaw_rad):
    """The attitude of the aerospace 3-2-1 sequence (yaw about z, then pitch about y, then roll
    about x), (..., 4). Pitch alone (roll = yaw = 0) is the planar theta. The angles are
    scalars or arrays that broadcast against each other.

    Arguments:
        roll_rad: roll angle(s) about body x, rad.
        pitch_rad: pitch angle(s) about y, rad (nose up positive).
        yaw_rad: yaw angle(s) about z, rad (nose right positive).

    Returns:
        The unit body-to-earth quaternion(s) (w, x, y, z), (..., 4).
    """
    cr, sr = jnp.cos(roll_rad / 2), jnp.sin(roll_rad / 2)
    cp, sp = jnp.cos(pitch_rad / 2), jnp.sin(pitch_rad / 2)
    cy, sy = jnp.cos(yaw_rad / 2), jnp.sin(yaw_rad / 2)
    return jnp.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def _roll_yaw_rad(R):
    """Roll and yaw (rad) of the 3-2-1 sequence from the rotation matrix R (..., 3, 3)."""
    return jnp.arctan2(R[..., 2, 1], R[..., 2, 2]), jnp.arctan2(R[..., 1, 0], R[..., 0, 0])


def euler_deg(quat):
    """(roll, pitch, yaw) of the 3-2-1 sequence, deg, (..., 3): an output only (singular at
    pitch +-90 deg, where the attitude itself stays well defined in the quaternion).

    Arguments:
        quat: body-to-earth attitude quaternion(s) (w, x, y, z), (..., 4).

    Returns:
        (..., 3) roll (-180..180), pitch (-90..90) and yaw (-180..180), deg.
    """
    R = dcm(quat)
    pitch = jnp.arcsin(jnp.clip(-R[..., 2, 0], -1.0, 1.0))
    roll, yaw = _roll_yaw_rad(R)
    return jnp.degrees(jnp.stack([roll, pitch, yaw], axis=-1))


def rigid_body_rhs(
    y: Body6, body: RigidBody6, force_earth_lbf, moment_body_lbf_ft, g_fps2: Any = 32.174
) -> Body6:
    """Time derivative of one body's state under an applied force (earth frame, lbf; gravity is
    added here) and moment about the CG (body axes, lbf ft).

    Arguments:
        y: the state (:class:`Body6`).
        body: mass (slug) and inertia tensor (slug ft^2, body axes).
        force_earth_lbf: (3,) applied force, earth frame, lbf (without weight).
        moment_body_lbf_ft: (3,) applied moment about the CG, body axes, lbf ft.
        g_fps2: gravity, ft/s^2: a scalar (along earth +z) or the (3,) vector in the earth
            frame (a rolled frame's, :func:`cpasjax.model.dynamics6.gravity_fps2`).

    Returns:
        The derivative as a :class:`Body6` (pos: ft/s, vel: ft/s^2, quat: 1/s, omega: rad/s^2).
    """
    g = jnp.asarray(g_fps2)
    g_vec = jnp.stack([0.0 * g, 0.0 * g, g]) if g.ndim == 0 else g
    acc = force_earth_lbf / body.mass_slug + g_vec
    w = y.omega_rps
    n2 = jnp.sum(y.quat * y.quat)
    dquat = 0.5 * quat_mul(y.quat, jnp.concatenate([jnp.zeros(1), w])) + (
        NORM_GAIN_PER_S * (1.0 - n2) * y.quat
    )
    i_t = body.inertia_slug_ft2
    domega = jnp.linalg.solve(i_t, moment_body_lbf_ft - jnp.cross(w, i_t @ w))
    return Body6(pos_ft=y.vel_fps, vel_fps=acc, quat=dquat, omega_rps=domega)


def kinetic_energy(y: Body6, body: RigidBody6):
    """Translational + rotational kinetic energy, ft lbf.

    Arguments:
        y: the state of one body (no batch axes; velocity in the frame it is given in).
        body: its mass (slug) and inertia tensor (slug ft^2, body axes).

    Returns:
        0.5 m |v|^2 + 0.5 omega . I omega, ft lbf, a scalar.
    """
    w = y.omega_rps
    return 0.5 * body.mass_slug * jnp.sum(y.vel_fps**2) + 0.5 * w @ body.inertia_slug_ft2 @ w


def angular_momentum_earth(y: Body6, body: RigidBody6):
    """Angular momentum about the CG in the earth frame, (3,), slug ft^2/s (constant without a
    moment).

    Arguments:
        y: the state of one body (no batch axes).
        body: its inertia tensor (slug ft^2, body axes).

    Returns:
        R(quat) I omega, (3,), slug ft^2/s, earth frame.
    """
    return dcm(y.quat) @ (body.inertia_slug_ft2 @ y.omega_rps)


def from_planar(x_ft, z_ft, theta_rad, vx_fps, vz_fps, q_rps) -> Body6:
    """The 6-DOF state of a planar one (x-z plane, pitch theta about +y, pitch rate q): y = 0,
    no roll or yaw. The arguments are scalars or arrays of one shape (...).

    Arguments:
        x_ft, z_ft: CG position, earth frame (x forward, z down), ft.
        theta_rad: pitch angle, rad (nose up positive).
        vx_fps, vz_fps: CG velocity, earth frame, ft/s.
        q_rps: pitch rate, rad/s.

    Returns:
        The :class:`Body6`, leading shape (...).
    """
    zero = jnp.zeros_like(jnp.asarray(theta_rad, dtype=float))
    return Body6(
        pos_ft=jnp.stack([x_ft, zero, z_ft], -1),
        vel_fps=jnp.stack([vx_fps, zero, vz_fps], -1),
        quat=quat_from_euler(zero, theta_rad, zero),
        omega_rps=jnp.stack([zero, q_rps, zero], -1),
    )


def to_planar(y: Body6) -> dict[str, Any]:
    """The planar projection: x_ft, z_ft, theta_rad, vx_fps, vz_fps, q_rps, and the out-of-plane
    residue (y_ft, vy_fps, p_rps, r_rps, roll_rad, yaw_rad) that a planar run keeps at zero.

    Arguments:
        y: the state (:class:`Body6`, leading shape (...)).

    Returns:
        A dict of arrays of shape (...), ft, ft/s, rad and rad/s as the keys say (``theta_rad``
        the angle of the body x axis' projection on the earth x-z plane, nose up positive;
        ``roll_rad`` and ``yaw_rad`` those of :func:`euler_deg`).
    """
    R = dcm(y.quat)
    roll, yaw = _roll_yaw_rad(R)
    return {
        "x_ft": y.pos_ft[..., 0],
        "z_ft": y.pos_ft[..., 2],
        "theta_rad": jnp.arctan2(-R[..., 2, 0], R[..., 0, 0]),
        "vx_fps": y.vel_fps[..., 0],
        "vz_fps": y.vel_fps[..., 2],
        "q_rps": y.omega_rps[..., 1],
        "y_ft": y.pos_ft[..., 1],
        "vy_fps": y.vel_fps[..., 1],
        "p_rps": y.omega_rps[..., 0],
        "r_rps": y.omega_rps[..., 2],
        "roll_rad": roll,
        "yaw_rad": yaw,
    }


def body_point(y: Body6, r_body_ft):
    """Earth position (ft) and velocity (ft/s) of a body-fixed point ``r_body_ft`` (3,), given
    relative to the CG in body axes: p = pos + R r, v = vel + R (omega x r).

    Arguments:
        y: the state of one body (:class:`Body6`, no batch axes).
        r_body_ft: (3,) the point, body axes, ft from the CG.

    Returns:
        (p_ft, v_fps), each (3,), earth frame.
    """
    R = dcm(y.quat)
    return y.pos_ft + R @ r_body_ft, y.vel_fps + R @ jnp.cross(y.omega_rps, r_body_ft)


def segment_force_lbf(p_a, v_a, p_b, v_b, l0_ft, a_lbf_per_ft2, b_lbf_per_ft, c_lbf_s_per_ft):
    """Force on end ``a`` of a line segment from a to b in 3-D (earth frame, lbf): the planar
    model's tension-only law (paper Eqs. 15, 21; :func:`cpasjax.physics.lines.
    segment_tension_lbf`) of the stretch |b - a| - l0 and its rate, along the unit vector a -> b.
    End b takes the opposite force.

    Arguments:
        p_a, v_a: (3,) position (ft) and velocity (ft/s) of end a, earth frame.
        p_b, v_b: (3,) position (ft) and velocity (ft/s) of end b, earth frame.
        l0_ft: unstretched length, ft.
        a_lbf_per_ft2, b_lbf_per_ft, c_lbf_s_per_ft: the segment's A (lbf/ft^2), B (lbf/ft)
            and c (lbf s/ft) of Eqs. 15 and 21.

    Returns:
        (3,) force on end a, lbf, earth frame (the tension along a -> b).
    """
    d = p_b - p_a
    length = jnp.sqrt(jnp.sum(d * d) + 1e-12)
    u = d / length
    rate = jnp.dot(v_b - v_a, u)
    tension = segment_tension_lbf(length - l0_ft, rate, a_lbf_per_ft2, b_lbf_per_ft, c_lbf_s_per_ft)
    return tension * u

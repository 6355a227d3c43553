"""Candidate effects beyond the declared model (close-the-loop library) and a generic discrepancy.

Every effect is a smooth, differentiable term with physical units; all amplitudes 0 = the declared
model exactly. Times are on the flight t-RC axis (s). Phase gating uses the phase kind: "before ramp
clear" = locked/deck phases, "after ramp clear" = free_mated/separated phases.

Library (names used everywhere, CLI/JSON/API):
- ``tipoff_moment``: pitch moment on the mated body during tip-off and just after ramp clear,
  M(t) = M0 exp(-((t - tc)/w)^2 / 2) [lbf ft, nose-up +], deck and free mated phases; M0, tc and
  w are fitted (the duration is not known a priori).
- ``chute_axial_force``: extra force along the chute's drag direction after ramp clear,
  F(t) = F0 exp(-((t - tc)/w)^2 / 2) [lbf] (paper Sec. VI.D, Fig. 24 "post ramp clear").
- ``chute_downdraft``: vertical force on the chute Cp before ramp clear, +z (down) [lbf]
  (paper Sec. VI.D "pre ramp clear").
- ``line_of_action_offset``: the extraction-line attach point on the vehicle displaced by
  (dx, dz) [in, body frame] (paper Sec. II.C: the line of action varies from test to test).
- ``cg_offset``: mated CG error (dx, dz) [in, body frame] applied as a CPSS CG shift.
- ``rate_gyro_bias``: constant bias of the measured pitch rate [deg/s] (a sensor effect).
Outside the library (synthetic tests only): ``gust_vz_fps`` (a vertical gust pulse).
Generic discrepancy (``discrepancy`` in close-loop): ``moment_spline``: pitch moment on the body,
sum_k w_k B_k(t) over cubic B-splines on uniform knots [lbf ft]; ``force_spline``: normal force on
the body at its CG, body z (+ down), same basis [lbf]; both regularised when fitted.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

N_SPLINE = 10
SPLINE_SPAN_S = (-0.6, 3.4)


def _bump(t, center, width):
    z = (t - center) / width
    return jnp.exp(-0.5 * z * z)


def cubic_bspline_basis(t, t_lo, t_hi, n):
    """n uniform cubic B-splines with knot spacing h = (t_hi - t_lo)/(n - 3), centred at
    t_lo + h (k - 1), shape (n,); their sum is 1 on [t_lo, t_hi] and falls to 0 at t_lo - 3h and
    t_lo + h n (the edge functions reach past the span)."""
    h = (t_hi - t_lo) / (n - 3)
    centers = t_lo + h * (jnp.arange(n) - 1.0)
    u = jnp.abs((t - centers) / h)
    b = jnp.where(
        u < 1.0,
        (4.0 - 6.0 * u**2 + 3.0 * u**3) / 6.0,
        jnp.where(u < 2.0, (2.0 - u) ** 3 / 6.0, 0.0),
    )
    return b


class Effects(eqx.Module):
    """Parameters of the candidate effects. Default: all off (the declared model)."""

    tipoff_moment_lbf_ft: Any = 0.0
    tipoff_center_s: Any = 0.0
    tipoff_width_s: Any = 0.2
    chute_axial_force_lbf: Any = 0.0
    chute_axial_center_s: Any = 1.5
    chute_axial_width_s: Any = 0.4
    chute_downdraft_lbf: Any = 0.0
    line_offset_in: Any = eqx.field(default_factory=lambda: jnp.zeros(2))
    cg_offset_in: Any = eqx.field(default_factory=lambda: jnp.zeros(2))
    rate_gyro_bias_dps: Any = 0.0
    moment_spline_lbf_ft: Any = eqx.field(default_factory=lambda: jnp.zeros(N_SPLINE))
    force_spline_lbf: Any = eqx.field(default_factory=lambda: jnp.zeros(N_SPLINE))
    # Outside the library (never a close-the-loop candidate; used to make synthetic flights with
    # an effect the loop cannot name): a vertical gust w(t) = W0 exp(-((t - tc)/w)^2 / 2) [ft/s,
    # earth axes, + down] acting on the bodies and the chute.
    gust_vz_fps: Any = 0.0
    gust_center_s: Any = 1.5
    gust_width_s: Any = 0.4

    def body_moment(self, t, kind):
        """Extra pitch moment on body 0 (mated, or PTV after separation), lbf ft."""
        m = jnp.zeros(())
        if kind in ("deck", "free_mated"):
            m = m + self.tipoff_moment_lbf_ft * _bump(t, self.tipoff_center_s, self.tipoff_width_s)
        if kind in ("deck", "free_mated", "separated"):
            w = jnp.asarray(self.moment_spline_lbf_ft)
            b = cubic_bspline_basis(t, SPLINE_SPAN_S[0], SPLINE_SPAN_S[1], w.shape[0])
            m = m + jnp.dot(w, b)
        return m

    def body_normal_force(self, t, kind):
        """Extra normal force on body 0 at its CG, body z (+ down), lbf."""
        if kind not in ("deck", "free_mated", "separated"):
            return jnp.zeros(())
        w = jnp.asarray(self.force_spline_lbf)
        return jnp.dot(w, cubic_bspline_basis(t, SPLINE_SPAN_S[0], SPLINE_SPAN_S[1], w.shape[0]))

    def chute_force(self, t, kind, drag_dir):
        """Extra force on the chute node, lbf (earth axes)."""
        f = jnp.zeros(2)
        if kind in ("free_mated", "separated"):
            amp = self.chute_axial_force_lbf * _bump(
                t, self.chute_axial_center_s, self.chute_axial_width_s
            )
            f = f + amp * drag_dir
        if kind in ("locked", "deck"):
            f = f + jnp.stack([0.0, 1.0]) * self.chute_downdraft_lbf
        return f

    def wind_fps(self, t):
        """Velocity of the air mass, earth axes (x forward, z down), ft/s."""
        w = self.gust_vz_fps * _bump(t, self.gust_center_s, self.gust_width_s)
        return jnp.stack([jnp.zeros_like(w), w])

    def attach_offset_ft(self):
        return jnp.asarray(self.line_offset_in) / 12.0

    def cg_offset_ft(self):
        return jnp.asarray(self.cg_offset_in) / 12.0


EFFECT_PARAMS = {
    # name -> (fields fitted, units, bounds, description)
    "tipoff_moment": (
        ("tipoff_moment_lbf_ft", "tipoff_center_s", "tipoff_width_s"),
        ("lbf ft", "s (t-RC)", "s"),
        ((-4.0e5, 4.0e5), (-0.6, 0.6), (0.05, 0.6)),
        "pitch moment on the mated vehicle during tip-off and just after ramp clear",
    ),
    "chute_axial_force": (
        ("chute_axial_force_lbf", "chute_axial_center_s"),
        ("lbf", "s (t-RC)"),
        ((-1.5e4, 1.5e4), (0.2, 3.0)),
        "time-varying axial force on the extraction chute Cp after ramp clear",
    ),
    "chute_downdraft": (
        ("chute_downdraft_lbf",),
        ("lbf",),
        ((-5.0e3, 1.0e4),),
        "vertical force on the chute Cp before ramp clear",
    ),
    "line_of_action_offset": (
        ("line_offset_in",),
        ("in",),
        ((-30.0, 30.0),),
        "extraction-line attach point displaced (dx, dz) in the body frame",
    ),
    "cg_offset": (
        ("cg_offset_in",),
        ("in",),
        ((-10.0, 10.0),),
        "mated CG displaced (dx, dz) in the body frame (mass-property error)",
    ),
    "rate_gyro_bias": (
        ("rate_gyro_bias_dps",),
        ("deg/s",),
        ((-5.0, 5.0),),
        "constant bias of the measured pitch rate (sensor)",
    ),
}
LIBRARY = tuple(EFFECT_PARAMS)


def spline_support_s(n=N_SPLINE):
    """Interval (t-RC, s) where the spline terms can be non-zero."""
    h = (SPLINE_SPAN_S[1] - SPLINE_SPAN_S[0]) / (n - 3)
    return SPLINE_SPAN_S[0] - 3.0 * h, SPLINE_SPAN_S[0] + h * n


def spline_centers_s(n=N_SPLINE):
    h = (SPLINE_SPAN_S[1] - SPLINE_SPAN_S[0]) / (n - 3)
    return SPLINE_SPAN_S[0] + h * (np.arange(n) - 1.0)

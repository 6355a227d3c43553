"""Candidate effects beyond the declared model (close-the-loop library) and a generic discrepancy.

Every effect is a smooth, differentiable term with physical units; all amplitudes 0 = the declared
model exactly. Times are on the flight t-RC axis (s). Phase gating uses the phase kind: "before ramp
clear" = locked/deck phases, "after ramp clear" = free_mated/separated phases.

Library (names used everywhere, CLI/JSON/API):
- ``tipoff_moment``: pitch moment on the mated body during tip-off and just after ramp clear,
  M(t) = M0 exp(-((t - tc)/w)^2 / 2) [lbf ft, nose-up +], deck and free mated phases; M0, tc and
  w are fitted (the duration is not known a priori).
- ``chute_axial_force``: extra force along the chute's drag direction after ramp clear,
  F(t) = F0 exp(-((t - tc)/w)^2 / 2) [lbf] (paper Sec. VI.D, Fig. 24 "post ramp clear"); F0, tc
  and w are fitted.
- ``chute_downdraft``: vertical force on the chute Cp before ramp clear, +z (down) [lbf]
  (paper Sec. VI.D "pre ramp clear").
- ``line_of_action_offset``: the extraction-line attach point on the vehicle displaced by
  (dx, dz) [in, body frame] (paper Sec. II.C: the line of action varies from test to test).
- ``cg_offset``: mated CG error (dx, dz) [in, body frame] applied as a CPSS CG shift.
- ``rate_gyro_bias``: constant bias of the measured pitch rate [deg/s] (a sensor effect).
- ``rate_gyro_lag``: the measured pitch rate lags the true one by tau [s]: q_meas(t) = q(t - tau),
  linear interpolation on the output grid (a sensor effect: filter or time-tag latency of the
  rate gyro; the attitude and the accelerometers are not delayed).
Outside the library (synthetic tests only): ``gust_vz_fps`` (a vertical gust pulse).
Generic discrepancy (``discrepancy`` in close-loop): ``moment_spline``: pitch moment on the body,
sum_k w_k B_k(t) over cubic B-splines on uniform knots [lbf ft]; ``force_spline``: normal force on
the body at its CG, body z (+ down), same basis [lbf]; both regularised when fitted.
"""

from __future__ import annotations

from dataclasses import dataclass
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
    t_lo + h n (the edge functions reach past the span).

    Arguments:
        t: time, s (a scalar).
        t_lo, t_hi: the span on which the basis sums to 1, s (t_hi > t_lo).
        n: number of basis functions (>= 4).

    Returns:
        (n,) values of the basis functions at ``t``, nondimensional.
    """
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
    rate_gyro_lag_s: Any = 0.0
    moment_spline_lbf_ft: Any = eqx.field(default_factory=lambda: jnp.zeros(N_SPLINE))
    force_spline_lbf: Any = eqx.field(default_factory=lambda: jnp.zeros(N_SPLINE))
    # Outside the library (never a close-the-loop candidate; used to make synthetic flights with
    # an effect the loop cannot name): a vertical gust w(t) = W0 exp(-((t - tc)/w)^2 / 2) [ft/s,
    # earth axes, + down] acting on the bodies and the chute.
    gust_vz_fps: Any = 0.0
    gust_center_s: Any = 1.5
    gust_width_s: Any = 0.4

    def body_moment(self, t, kind):
        """Extra pitch moment on body 0 (mated, or PTV after separation), lbf ft.

        Arguments:
            t: time, s (flight t-RC axis).
            kind: the phase kind (:data:`cpasjax.model.dynamics.PHASE_KINDS`).

        Returns:
            The moment, lbf ft (nose-up positive), a scalar: the tip-off pulse in the deck and
            free mated phases plus the moment spline in the deck, free mated and separated
            phases; 0 in the locked phase.
        """
        m = jnp.zeros(())
        if kind in ("deck", "free_mated"):
            m = m + self.tipoff_moment_lbf_ft * _bump(t, self.tipoff_center_s, self.tipoff_width_s)
        if kind in ("deck", "free_mated", "separated"):
            w = jnp.asarray(self.moment_spline_lbf_ft)
            b = cubic_bspline_basis(t, SPLINE_SPAN_S[0], SPLINE_SPAN_S[1], w.shape[0])
            m = m + jnp.dot(w, b)
        return m

    def body_normal_force(self, t, kind):
        """Extra normal force on body 0 at its CG, body z (+ down), lbf.

        Arguments:
            t: time, s (flight t-RC axis).
            kind: the phase kind (:data:`cpasjax.model.dynamics.PHASE_KINDS`).

        Returns:
            The force spline's value, lbf, a scalar (0 in the locked phase).
        """
        if kind not in ("deck", "free_mated", "separated"):
            return jnp.zeros(())
        w = jnp.asarray(self.force_spline_lbf)
        return jnp.dot(w, cubic_bspline_basis(t, SPLINE_SPAN_S[0], SPLINE_SPAN_S[1], w.shape[0]))

    def chute_force(self, t, kind, drag_dir):
        """Extra force on the chute node, lbf (earth axes).

        Arguments:
            t: time, s (flight t-RC axis).
            kind: the phase kind (:data:`cpasjax.model.dynamics.PHASE_KINDS`).
            drag_dir: (2,) unit vector of the chute drag, earth axes [x, z].

        Returns:
            (2,) force, lbf, earth axes [x, z]: the axial pulse along ``drag_dir`` after ramp
            clear (free mated, separated), the downdraft along +z (down) before it (locked,
            deck).
        """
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
        """Velocity of the air mass, earth axes (x forward, z down), ft/s.

        Arguments:
            t: time, s (flight t-RC axis), a scalar.

        Returns:
            (2,) the gust velocity [0, w(t)], ft/s.
        """
        w = self.gust_vz_fps * _bump(t, self.gust_center_s, self.gust_width_s)
        return jnp.stack([jnp.zeros_like(w), w])

    def measured_q_dps(self, t_s, q_dps):
        """Rate-gyro model on the output grid ``t_s`` (sorted): bias plus time lag.

        Arguments:
            t_s: (N,) output times, s (flight t-RC axis), increasing.
            q_dps: (N,) true pitch rate on ``t_s``, deg/s.

        Returns:
            (N,) measured pitch rate q(t - tau) + bias, deg/s (q linear on the grid, held at
            its end values outside it).
        """
        q_lag = jnp.interp(t_s - self.rate_gyro_lag_s, t_s, q_dps)
        return q_lag + self.rate_gyro_bias_dps

    def attach_offset_ft(self):
        """The line-of-action offset ``line_offset_in`` in ft, (2,) body frame [dx, dz].

        Returns:
            (2,) offset, ft, body frame [dx, dz].
        """
        return jnp.asarray(self.line_offset_in) / 12.0

    def cg_offset_ft(self):
        """The mated CG error ``cg_offset_in`` in ft, (2,) body frame [dx, dz].

        Returns:
            (2,) offset, ft, body frame [dx, dz].
        """
        return jnp.asarray(self.cg_offset_in) / 12.0


@dataclass(frozen=True)
class EffectField:
    """One fitted field of a library effect: the :class:`Effects` attribute, its unit, bounds,
    the physical size of one fit coordinate (``scale``), its number of components and whether
    it sizes the effect (``amplitude``: zero = off; the other fields shape it in time)."""

    name: str
    unit: str
    bounds: tuple[float, float]
    scale: float
    size: int = 1
    amplitude: bool = True


@dataclass(frozen=True)
class EffectSpec:
    """A library effect: its fitted fields, category and description. Adding an effect = one
    EffectSpec in :data:`SPECS` + its hook in :class:`Effects` (a term of a force, moment or
    measurement method)."""

    name: str
    fields: tuple[EffectField, ...]
    category: str
    description: str


SPECS: dict[str, EffectSpec] = {
    e.name: e
    for e in (
        EffectSpec(
            "tipoff_moment",
            (
                EffectField("tipoff_moment_lbf_ft", "lbf ft", (-4.0e5, 4.0e5), 2.0e4),
                EffectField("tipoff_center_s", "s (t-RC)", (-0.6, 0.6), 0.1, amplitude=False),
                EffectField("tipoff_width_s", "s", (0.05, 0.6), 0.1, amplitude=False),
            ),
            "moment",
            "pitch moment on the mated vehicle during tip-off and just after ramp clear",
        ),
        EffectSpec(
            "chute_axial_force",
            (
                EffectField("chute_axial_force_lbf", "lbf", (-1.5e4, 1.5e4), 1.0e3),
                EffectField("chute_axial_center_s", "s (t-RC)", (0.2, 3.0), 0.2, amplitude=False),
                EffectField("chute_axial_width_s", "s", (0.08, 1.2), 0.2, amplitude=False),
            ),
            "force",
            "time-varying axial force on the extraction chute Cp after ramp clear",
        ),
        EffectSpec(
            "chute_downdraft",
            (EffectField("chute_downdraft_lbf", "lbf", (-5.0e3, 1.0e4), 5.0e2),),
            "force",
            "vertical force on the chute Cp before ramp clear",
        ),
        EffectSpec(
            "line_of_action_offset",
            (EffectField("line_offset_in", "in", (-30.0, 30.0), 3.0, size=2),),
            "force (line geometry)",
            "extraction-line attach point displaced (dx, dz) in the body frame",
        ),
        EffectSpec(
            "cg_offset",
            (EffectField("cg_offset_in", "in", (-10.0, 10.0), 1.0, size=2),),
            "mass property",
            "mated CG displaced (dx, dz) in the body frame (mass-property error)",
        ),
        EffectSpec(
            "rate_gyro_bias",
            (EffectField("rate_gyro_bias_dps", "deg/s", (-5.0, 5.0), 0.2),),
            "sensor",
            "constant bias of the measured pitch rate (sensor)",
        ),
        EffectSpec(
            "rate_gyro_lag",
            (EffectField("rate_gyro_lag_s", "s", (-0.05, 0.25), 0.02),),
            "sensor",
            "time lag of the measured pitch rate behind the true rate (sensor)",
        ),
    )
}
#: name -> (fields, units, bounds, description), derived from :data:`SPECS`.
EFFECT_PARAMS = {
    n: (
        tuple(f.name for f in e.fields),
        tuple(f.unit for f in e.fields),
        tuple(f.bounds for f in e.fields),
        e.description,
    )
    for n, e in SPECS.items()
}
LIBRARY = tuple(EFFECT_PARAMS)


def spline_support_s(n=N_SPLINE):
    """Interval (t-RC, s) where the spline terms can be non-zero.

    Arguments:
        n: number of basis functions (default :data:`N_SPLINE`).

    Returns:
        (t_start, t_end), s t-RC (Python floats).
    """
    h = (SPLINE_SPAN_S[1] - SPLINE_SPAN_S[0]) / (n - 3)
    return SPLINE_SPAN_S[0] - 3.0 * h, SPLINE_SPAN_S[0] + h * n


def spline_centers_s(n=N_SPLINE):
    """Centres (s, t-RC) of the ``n`` cubic B-spline basis functions of the discrepancy terms.

    Arguments:
        n: number of basis functions (default :data:`N_SPLINE`).

    Returns:
        (n,) numpy array of the centres, s t-RC.
    """
    h = (SPLINE_SPAN_S[1] - SPLINE_SPAN_S[0]) / (n - 3)
    return SPLINE_SPAN_S[0] + h * (np.arange(n) - 1.0)

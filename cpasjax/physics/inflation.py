"""Extraction-parachute drag-area growth (paper Eqs. 27-31, as MODEL.md Sec. 6 states them).

Time ``t_s`` is measured from the inflation start t_i (bag strip). The curve is continuous in time
(value-continuous at t_fp and t_fp + t_k) and smooth in its parameters away from those instants.
"""

from __future__ import annotations

import jax.numpy as jnp


def fill_time_s(n_fill, d0_ft, v_i_fps):
    """Fill time t_f = n D0 / V_i of the extraction parachute (paper Eq. 28).

    Arguments:
        n_fill: fill constant n, nondimensional.
        d0_ft: nominal diameter D0, ft.
        v_i_fps: inflation velocity V_i, ft/s (the simulator gives the flight's velocity).

    Returns:
        t_f, s after the inflation start.
    """
    return n_fill * d0_ft / v_i_fps  # Eq. 28


def time_to_peak_s(t_f_s, ck, expopen, cds_ft2, cds_prev_ft2=0.0):
    """Time t_fp at which the growth of Eq. 27 reaches the peak Ck CdS (paper Eq. 31).

    t_fp = t_f ((Ck CdS - CdS_prev) / (CdS - CdS_prev))^(1 / expopen).

    Arguments:
        t_f_s: fill time t_f, s (:func:`fill_time_s`).
        ck: opening-load (overshoot) factor Ck, nondimensional.
        expopen: exponent of the drag-area growth, nondimensional.
        cds_ft2: fully open drag area CdS, ft^2.
        cds_prev_ft2: drag area at the inflation start, ft^2 (default 0).

    Returns:
        t_fp, s after the inflation start.
    """
    ratio = (ck * cds_ft2 - cds_prev_ft2) / (cds_ft2 - cds_prev_ft2)
    return t_f_s * ratio ** (1.0 / expopen)  # Eq. 31


def drag_area_ft2(
    t_s,
    cds_ft2,
    n_fill,
    expopen,
    ck,
    d0_ft,
    v_i_fps,
    t_k_s=0.25,
    cds_prev_ft2=0.0,
):
    """CdS(t) in ft^2, t_s = time since inflation start (s).

    Arguments:
        t_s: time since the inflation start t_i, s, scalar or array.
        cds_ft2: fully open drag area CdS, ft^2.
        n_fill: fill constant n, nondimensional (:func:`fill_time_s`).
        expopen: exponent of the drag-area growth, nondimensional.
        ck: opening-load (overshoot) factor Ck, nondimensional.
        d0_ft: nominal diameter D0, ft.
        v_i_fps: inflation velocity V_i, ft/s.
        t_k_s: duration t_k of the decay from the peak Ck CdS to CdS, s (Eq. 30; default 0.25).
        cds_prev_ft2: drag area at (and before) the inflation start, ft^2 (default 0).

    Returns:
        CdS(t), ft^2, of the shape of ``t_s``: ``cds_prev_ft2`` for t < 0, the growth of Eq. 27
        up to t_fp (:func:`time_to_peak_s`), the decay of Eq. 30 to t_fp + t_k, then CdS.
    """
    t_f = fill_time_s(n_fill, d0_ft, v_i_fps)
    t_fp = time_to_peak_s(t_f, ck, expopen, cds_ft2, cds_prev_ft2)
    tau_pos = jnp.where(t_s > 0.0, t_s, 1.0)  # keeps d/d(expopen) of 0**e finite
    growth = cds_prev_ft2 + (cds_ft2 - cds_prev_ft2) * jnp.where(
        t_s > 0.0, (tau_pos / t_f) ** expopen, 0.0
    )  # Eq. 27 (exponent on the normalised time)
    cds_peak = ck * cds_ft2  # Eq. 29
    ramp_down = cds_peak * ck ** ((t_fp - t_s) / t_k_s)  # Eq. 30
    out = jnp.where(t_s < t_fp, growth, jnp.where(t_s < t_fp + t_k_s, ramp_down, cds_ft2))
    return jnp.where(t_s < 0.0, cds_prev_ft2, out)

"""Line force laws (paper Eqs. 10-21) and the segment tension used by the lumped-mass lines.

Units: inch-based material constants as the paper prints them (A lbf/in^2, B lbf/in, c lbf*s/in) are
converted once to foot units (A lbf/ft^2, B lbf/ft, c lbf*s/ft) for the state equations.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

G_PAPER_FPS2 = 32.174
IN_PER_FT = 12.0


def linear_stiffness_lbf_per_in(rated_load_lbf, max_deflection_in):
    """Linear line stiffness k = rated load / maximum deflection (paper Eq. 10).

    Arguments:
        rated_load_lbf: rated load of the line, lbf.
        max_deflection_in: deflection at the rated load, in.

    Returns:
        Stiffness k, lbf/in.
    """
    return rated_load_lbf / max_deflection_in  # Eq. 10


def linear_force_lbf(k_linear_lbf_per_in, deflection_in):
    """Linear line force P = k d (paper Eq. 11).

    Arguments:
        k_linear_lbf_per_in: stiffness k, lbf/in (:func:`linear_stiffness_lbf_per_in`).
        deflection_in: line stretch d, in (scalar or array).

    Returns:
        Force P, lbf, of the shape of ``deflection_in``.
    """
    return k_linear_lbf_per_in * deflection_in  # Eq. 11


def nonlinear_coefficients(rated_load_lbf, max_deflection_in, n):
    """A(n) [lbf/in^2], B(n) [lbf/in] from P(dmax) = rated and (1/n) P dmax = int P (Eqs. 13-14).

    Arguments:
        rated_load_lbf: rated load of the line, lbf (the force at ``max_deflection_in``).
        max_deflection_in: deflection dmax at the rated load, in.
        n: shape constant n of the law, nondimensional: the work to dmax is 1/n of
            rated load x dmax (n = 2: linear, B alone).

    Returns:
        (A, B): A = rated (3 - 6/n) / dmax^2, lbf/in^2, and B = rated (6/n - 2) / dmax, lbf/in
        (:func:`nonlinear_force_lbf`).
    """
    a = rated_load_lbf * (3.0 - 6.0 / n) / max_deflection_in**2
    b = rated_load_lbf * (6.0 / n - 2.0) / max_deflection_in
    return a, b


def nonlinear_force_lbf(a, b, deflection):
    """Non-linear line force P = A d^2 + B d (paper Eq. 15).

    The units only need to agree: A lbf/in^2, B lbf/in and d in (as the paper prints them and
    :func:`nonlinear_coefficients` returns them), or A lbf/ft^2, B lbf/ft and d ft.

    Arguments:
        a: quadratic coefficient A, lbf/in^2 (or lbf/ft^2).
        b: linear coefficient B, lbf/in (or lbf/ft).
        deflection: line stretch d, in (or ft); scalar or array.

    Returns:
        Force P, lbf, of the shape of ``deflection``.
    """
    return a * deflection**2 + b * deflection  # Eq. 15


def nonlinear_stiffness(a, b, deflection):
    """Stiffness of the non-linear line k = A d + B (paper Eq. 16; the secant P / d of Eq. 15).

    Arguments:
        a: quadratic coefficient A, lbf/in^2 (or lbf/ft^2).
        b: linear coefficient B, lbf/in (or lbf/ft).
        deflection: line stretch d, in (or ft); scalar or array.

    Returns:
        Stiffness k, lbf/in (or lbf/ft), of the shape of ``deflection``.
    """
    return a * deflection + b  # Eq. 16


def natural_frequency_hz(k_lbf_per_in, mass_lbm, g_fps2=G_PAPER_FPS2):
    """Undamped natural frequency f_n = sqrt(k / m) / (2 pi) of a mass on a line (paper Eq. 17).

    Arguments:
        k_lbf_per_in: line stiffness k, lbf/in.
        mass_lbm: attached mass, lbm (m = mass_lbm / g / 12, lbf s^2/in).
        g_fps2: gravity of that conversion, ft/s^2 (default the paper's 32.174).

    Returns:
        f_n, Hz (a Python float).
    """
    m_lbf_s2_per_in = mass_lbm / g_fps2 / IN_PER_FT
    return math.sqrt(k_lbf_per_in / m_lbf_s2_per_in) / (2.0 * math.pi)  # Eq. 17


def log_decrement(alpha_per_s):
    """Logarithmic decrement delta = 1 / alpha (paper Eq. 19).

    Arguments:
        alpha_per_s: the paper's damping constant alpha of the line, 1/s (the reference file's
            ``damping_reference.alpha_per_s``).

    Returns:
        delta, nondimensional (Table 4's ``log_decrement_nd``).
    """
    return 1.0 / alpha_per_s  # Eq. 19


def damping_ratio(log_dec):
    """Damping ratio zeta = delta / (2 pi) from the logarithmic decrement delta (paper Eq. 20).

    Arguments:
        log_dec: logarithmic decrement delta, nondimensional (:func:`log_decrement`).

    Returns:
        zeta, nondimensional.
    """
    return log_dec / (2.0 * math.pi)  # Eq. 20


def critical_damping_lbf_s_per_in(k_lbf_per_in, mass_lbm, g_fps2=G_PAPER_FPS2):
    """Critical damping c_cr = 2 sqrt(k m) of a mass on a line (a column of paper Table 4).

    Arguments:
        k_lbf_per_in: line stiffness k, lbf/in.
        mass_lbm: attached mass, lbm (m = mass_lbm / g / 12, lbf s^2/in).
        g_fps2: gravity of that conversion, ft/s^2 (default the paper's 32.174).

    Returns:
        c_cr, lbf s/in (a Python float).
    """
    return 2.0 * math.sqrt(k_lbf_per_in * mass_lbm / g_fps2 / IN_PER_FT)


def damping_coefficient_lbf_s_per_in(zeta, k_lbf_per_in, mass_lbm, g_fps2=G_PAPER_FPS2):
    """Line damping coefficient c = 2 zeta sqrt(k m) (paper Eq. 21).

    Arguments:
        zeta: damping ratio, nondimensional (:func:`damping_ratio`).
        k_lbf_per_in: line stiffness k, lbf/in.
        mass_lbm: attached mass, lbm (m = mass_lbm / g / 12, lbf s^2/in).
        g_fps2: gravity of that conversion, ft/s^2 (default the paper's 32.174).

    Returns:
        c, lbf s/in (a Python float; the state equations use 12 c, lbf s/ft).
    """
    return 2.0 * zeta * math.sqrt(k_lbf_per_in * mass_lbm / g_fps2 / IN_PER_FT)  # Eq. 21


def damping_table_row(alpha_per_s, k_lbf_per_in, mass_lbm, g_fps2=G_PAPER_FPS2):
    """One row of paper Table 4 from its inputs.

    Arguments:
        alpha_per_s: the paper's damping constant alpha of the line, 1/s (:func:`log_decrement`).
        k_lbf_per_in: line stiffness k, lbf/in.
        mass_lbm: attached mass, lbm.
        g_fps2: gravity of the lbm conversion, ft/s^2 (default the paper's 32.174).

    Returns:
        A dict of Python floats: ``natural_frequency_hz`` (Hz), ``period_s`` (s),
        ``log_decrement_nd``, ``damping_ratio_nd`` (nondimensional),
        ``critical_damping_lbf_s_per_in`` and ``c_lbf_s_per_in`` (lbf s/in).
    """
    f_n = natural_frequency_hz(k_lbf_per_in, mass_lbm, g_fps2)
    dlog = log_decrement(alpha_per_s)
    zeta = damping_ratio(dlog)
    return {
        "natural_frequency_hz": f_n,
        "period_s": 1.0 / f_n,
        "log_decrement_nd": dlog,
        "damping_ratio_nd": zeta,
        "critical_damping_lbf_s_per_in": critical_damping_lbf_s_per_in(
            k_lbf_per_in, mass_lbm, g_fps2
        ),
        "c_lbf_s_per_in": damping_coefficient_lbf_s_per_in(zeta, k_lbf_per_in, mass_lbm, g_fps2),
    }


def smooth_relu(x, width):
    """0.5 (x + sqrt(x^2 + w^2)): C-infinity, -> max(x, 0) as w -> 0 (error <= w/2).

    Arguments:
        x: value(s), any unit, scalar or array.
        width: smoothing width w, the unit of ``x`` (> 0).

    Returns:
        The smoothed max(x, 0), positive, of the broadcast shape of the arguments (w/2 at x = 0).
    """
    return 0.5 * (x + jnp.sqrt(x * x + width * width))


def segment_tension_lbf(
    delta_ft,
    delta_rate_fps,
    a_lbf_per_ft2,
    b_lbf_per_ft,
    c_lbf_s_per_ft,
    slack_width_ft=1e-4,
    tension_width_lbf=1.0,
):
    """Tension-only non-linear spring-damper: T = A d^2 + B d + c d' for d > 0, else 0; T >= 0.

    Smooth at slack: the deflection enters through ``smooth_relu(d, slack_width_ft)``, the damping
    term is gated by a tanh step of the same width, and the total is floored smoothly at 0 with
    ``tension_width_lbf``. Both widths are far below anything the dynamics resolve (1e-4 ft of
    stretch is ~1 lbf on the extraction line).

    Arguments:
        delta_ft: stretch d = length - unstretched length, ft (negative: slack).
        delta_rate_fps: stretch rate d', ft/s.
        a_lbf_per_ft2: quadratic coefficient A of Eq. 15, lbf/ft^2.
        b_lbf_per_ft: linear coefficient B of Eq. 15, lbf/ft.
        c_lbf_s_per_ft: damping coefficient c of Eq. 21, lbf s/ft.
        slack_width_ft: smoothing width of the slack switch, ft (default 1e-4).
        tension_width_lbf: smoothing width of the floor at 0, lbf (default 1).

    Returns:
        T, lbf, of the broadcast shape of the arguments (e.g. (n_segments,)); positive: a slack
        segment keeps about ``tension_width_lbf`` / 2.
    """
    d_pos = smooth_relu(delta_ft, slack_width_ft)
    gate = 0.5 * (1.0 + jnp.tanh(delta_ft / slack_width_ft))
    raw = a_lbf_per_ft2 * d_pos**2 + b_lbf_per_ft * d_pos + gate * c_lbf_s_per_ft * delta_rate_fps
    return smooth_relu(raw, tension_width_lbf)  # Eqs. 15, 21 (tension only)

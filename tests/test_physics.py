"""Physics parts (cpasjax.physics.*) and the typed configuration (cpasjax.config).

Every check is against an independent number: the paper's printed tables (literals below, cited by
table), the published US Standard Atmosphere 1976, the reference JSON shipped as package data
(``cpasjax.load_reference()``) or an identity the physics must satisfy (energy condition, parallel
axis rule, continuity, finite-difference gradients).

Tolerances. The paper prints its tables rounded, sometimes to one or two significant digits (Table 4
period 0.0065 s). A printed value ``s`` is matched within ``max(rel * |s|, half a unit of the last
printed digit of s)`` (``_printed_tol``); ``rel`` is 0.5 % unless stated.
"""

from __future__ import annotations

import json
import math
from decimal import Decimal
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cpasjax
from cpasjax.config import LBM_PER_SLUG, PARAM_NAMES, mass_split, nominal_params
from cpasjax.errors import DataError
from cpasjax.physics import aero, atmosphere, chute, inflation, lines

FLIGHTS = Path(__file__).parent.parent / "flights"
REF = cpasjax.load_reference()
SYSTEM = cpasjax.System.from_reference(REF)
TEST_IDS = ("CDT33", "CDT35", "CDT37", "CDT39", "CDT310", "CDT311", "CDT315")
LBM_IN2_PER_SLUG_FT2 = 32.174 * 144.0


def _printed_tol(printed: str, rel: float = 5e-3) -> float:
    """max(rel * |value|, half a unit of the last printed digit) of a number as printed."""
    exponent = Decimal(printed).as_tuple().exponent
    return max(rel * abs(float(printed)), 0.5 * 10.0**exponent)


def _assert_printed(value: float, printed: str, rel: float = 5e-3, what: str = "") -> None:
    tol = _printed_tol(printed, rel)
    assert abs(value - float(printed)) <= tol, (
        f"{what}: {value!r} vs printed {printed} (tol {tol:g})"
    )


# =============================================================================================
# Lines: paper Tables 3 and 4, Eqs. 10-21
# =============================================================================================

# Paper Table 3 (CPAS Specific Line Material Properties), as printed. Rated load = plies x strength
# per ply (Sec. IV.A.1: Nylon 15,000 lbf, Kevlar 20,000 lbf per ply); max deflection = max strain x
# length. (The paper's prose swaps the two strains, "Nylon and Kevlar are 2.5% and 20%"; the table,
# used here, has Kevlar 2.5 % and Nylon 20 %.)
TABLE3 = {
    # row: (plies, strength/ply lbf, max strain, length in, deflection in, n, A, B, k, peak load)
    "Kevlar Accel (2000g)": (
        8,
        20000.0,
        0.025,
        36.0,
        0.35,
        2.6,
        "136752",
        "54701",
        "102564",
        "36375",
    ),
    "Nylon SEF PIN (STBD)": (8, 15000.0, 0.20, 96.0, 8.64, 2.6, "225", "1923", "3870", "33421"),
    "Nylon SEF PIN (PORT)": (8, 15000.0, 0.20, 96.0, 8.59, 2.6, "225", "1923", "3858", "33133"),
}

# Paper Table 4 (Damping coefficients), as printed: alpha, then the six derived columns.
TABLE4_ATTACHED_MASS_LBM = 43.0  # Sec. IV.B.1: 43 lbm confluence on the line
TABLE4 = {
    "Kevlar Accel (2000g)": (
        139.6,
        {
            "natural_frequency_hz": "152.7925",
            "period_s": "0.0065",
            "log_decrement_nd": "0.007163",
            "damping_ratio_nd": "0.001140",
            "critical_damping_lbf_s_per_in": "213.67",
            "c_lbf_s_per_in": "0.2436",
        },
    ),
    "Nylon SEF PIN (STBD)": (
        45.5,
        {
            "natural_frequency_hz": "29.6797",
            "period_s": "0.0337",
            "log_decrement_nd": "0.021978",
            "damping_ratio_nd": "0.003498",
            "critical_damping_lbf_s_per_in": "41.51",
            "c_lbf_s_per_in": "0.1452",
        },
    ),
    "Nylon SEF PIN (PORT)": (
        38.16,
        {
            "natural_frequency_hz": "29.6337",
            "period_s": "0.0337",
            "log_decrement_nd": "0.026205",
            "damping_ratio_nd": "0.004171",
            "critical_damping_lbf_s_per_in": "41.44",
            "c_lbf_s_per_in": "0.1728",
        },
    ),
}


def _table3_inputs(row: str):
    plies, per_ply, strain, length, defl, n, *_ = TABLE3[row]
    rated = plies * per_ply
    dmax = strain * length
    return rated, dmax, defl, n


def _table3_k(row: str) -> float:
    rated, dmax, defl, n = _table3_inputs(row)
    a, b = lines.nonlinear_coefficients(rated, dmax, n)
    return lines.nonlinear_stiffness(a, b, defl)


@pytest.mark.parametrize("row", list(TABLE3))
def test_table3_coefficients_and_stiffness(row):
    """A(n), B(n) (Eqs. 13-14) and k = A delta + B (Eq. 16) reproduce paper Table 3 within 0.5 %."""
    rated, dmax, defl, n = _table3_inputs(row)
    _, _, _, _, _, _, a_p, b_p, k_p, peak_p = TABLE3[row]
    a, b = lines.nonlinear_coefficients(rated, dmax, n)
    _assert_printed(a, a_p, what=f"{row} A")
    _assert_printed(b, b_p, what=f"{row} B")
    k = lines.nonlinear_stiffness(a, b, defl)
    _assert_printed(k, k_p, what=f"{row} k")
    assert k == pytest.approx(lines.nonlinear_force_lbf(a, b, defl) / defl, rel=1e-14)  # k = P / d
    # Peak Load column = P(delta) at the listed deflection. It holds for both Nylon rows; the
    # Kevlar row prints 36375 lbf where P(0.35 in) = 35897 lbf (1.3 % lower; 36375 lbf would need
    # delta = 0.3547 in) -- a paper inconsistency, not a package one, so the Kevlar peak is not
    # asserted.
    if row.startswith("Nylon"):
        _assert_printed(lines.nonlinear_force_lbf(a, b, defl), peak_p, what=f"{row} peak load")


@pytest.mark.parametrize("n", [2.0, 2.25, 2.5, 2.6, 2.8, 3.0])
@pytest.mark.parametrize("rated, dmax", [(160000.0, 0.9), (120000.0, 19.2), (120000.0, 336.0)])
def test_energy_condition_identity(n, rated, dmax):
    """P(dmax) = rated (Eq. 13) and (1/n) P(dmax) dmax = int_0^dmax P d(delta) (Eq. 14), 1e-9 rel.

    The integral is done with 8-point Gauss-Legendre quadrature, exact for the quadratic P.
    """
    a, b = lines.nonlinear_coefficients(rated, dmax, n)
    p_max = lines.nonlinear_force_lbf(a, b, dmax)
    assert p_max == pytest.approx(rated, rel=1e-12)
    x, w = np.polynomial.legendre.leggauss(8)
    delta = 0.5 * dmax * (x + 1.0)
    integral = 0.5 * dmax * float(np.sum(w * lines.nonlinear_force_lbf(a, b, delta)))
    assert p_max * dmax / n == pytest.approx(integral, rel=1e-9)
    # force law is non-negative and monotone on [0, dmax] for n in [2, 3] (A >= 0, B >= 0)
    assert a >= -1e-12 * rated and b >= -1e-12 * rated


def test_linear_law_eqs_10_11():
    """k_linear = rated / dmax (Eq. 10), F = k_linear delta (Eq. 11); n = 2 is the linear law."""
    for rated, dmax in [(160000.0, 0.9), (120000.0, 19.2)]:
        k_lin = lines.linear_stiffness_lbf_per_in(rated, dmax)
        assert k_lin == pytest.approx(rated / dmax, rel=1e-15)
        assert lines.linear_force_lbf(k_lin, dmax) == pytest.approx(rated, rel=1e-15)
        assert lines.linear_force_lbf(k_lin, 0.3 * dmax) == pytest.approx(0.3 * rated, rel=1e-15)
        a, b = lines.nonlinear_coefficients(rated, dmax, 2.0)  # triangle area: n = 2
        assert abs(a) <= 1e-12 * k_lin / dmax and b == pytest.approx(k_lin, rel=1e-12)


@pytest.mark.parametrize("row", list(TABLE4))
def test_table4_damping_row(row):
    """Paper Table 4 from Eqs. 17-21 with the package default g = 32.174 ft/s^2.

    Each column within max(0.5 %, half a unit of its last printed digit) -- the period is printed
    to two significant digits (0.0065 s vs 0.006547 s computed: 0.7 % but within 0.00005 s).
    """
    alpha, printed = TABLE4[row]
    k = _table3_k(row)
    got = lines.damping_table_row(alpha, k, TABLE4_ATTACHED_MASS_LBM)
    assert set(got) == set(printed)
    for key, p in printed.items():
        _assert_printed(got[key], p, what=f"{row} {key}")
    # internal consistency of the row
    assert got["period_s"] == pytest.approx(1.0 / got["natural_frequency_hz"], rel=1e-14)
    assert got["log_decrement_nd"] == pytest.approx(1.0 / alpha, rel=1e-14)  # Eq. 19 as printed
    assert got["damping_ratio_nd"] == pytest.approx(got["log_decrement_nd"] / (2 * math.pi))
    assert got["c_lbf_s_per_in"] == pytest.approx(
        got["damping_ratio_nd"] * got["critical_damping_lbf_s_per_in"], rel=1e-14
    )


@pytest.mark.parametrize("row", list(TABLE4))
def test_table4_paper_used_g_32_2(row):
    """Finding: the paper converts lbm to slug with g = 32.2 ft/s^2, not 32.174.

    With g = 32.2 the Table 4 natural frequency and critical damping agree with the printed values
    to <= 0.015 % (Kevlar to 4e-7), closer than with the package's 32.174 (0.04 %); both are inside
    the 0.5 % tolerance, so the package default (32.174, MODEL.md Sec. 1) is kept.
    """
    alpha, printed = TABLE4[row]
    k = _table3_k(row)
    pkg = lines.damping_table_row(alpha, k, TABLE4_ATTACHED_MASS_LBM)
    paper_g = lines.damping_table_row(alpha, k, TABLE4_ATTACHED_MASS_LBM, g_fps2=32.2)
    for key, p in printed.items():
        _assert_printed(paper_g[key], p, what=f"{row} {key} (g = 32.2)")
    for key in ("natural_frequency_hz", "critical_damping_lbf_s_per_in"):
        err_pkg = abs(pkg[key] / float(printed[key]) - 1.0)
        err_paper = abs(paper_g[key] / float(printed[key]) - 1.0)
        assert err_paper < err_pkg and err_paper < 1.5e-4, (key, err_paper, err_pkg)


def _line_ref_values(name):
    d = REF["lines"][name]
    return d["A_lbf_per_in2"], d["B_lbf_per_in"], d["damping_reference"]["c_lbf_s_per_in"]


def test_extraction_line_constants_from_reference():
    """Reference JSON extraction line A = 0.7359 lbf/in^2, B = 109.8901 lbf/in, c = 0.07606 lbf s/in
    are what System.from_reference() builds (LineSpec in ft units: A*144, B*12, c*12)."""
    assert _line_ref_values("extraction_line") == (0.7359, 109.8901, 0.07606)
    ln = SYSTEM.extraction_line
    _assert_printed(ln.a_lbf_per_ft2 / 144.0, "0.7359", rel=1e-6, what="A")
    _assert_printed(ln.b_lbf_per_ft / 12.0, "109.8901", rel=1e-6, what="B")
    _assert_printed(ln.c_lbf_s_per_ft / 12.0, "0.07606", rel=1e-6, what="c")


@pytest.mark.parametrize(
    "name, attr",
    [
        ("extraction_line", "extraction_line"),
        ("reposition_deployment_line", "kevlar_line"),
        ("backstop_bottom_slings", "sling_line"),
    ],
)
def test_line_specs_match_reference(name, attr):
    """All three LineSpecs reproduce the JSON's A, B, c (to its printed digits) and its damping
    reference block (Eqs. 16-21 with the line's own attached mass, g = 32.174)."""
    d = REF["lines"][name]
    ln = getattr(SYSTEM, attr)
    a_in, b_in, c_in = _line_ref_values(name)
    _assert_printed(ln.a_lbf_per_ft2 / 144.0, repr(a_in), rel=1e-6, what=f"{name} A")
    _assert_printed(ln.b_lbf_per_ft / 12.0, repr(b_in), rel=1e-6, what=f"{name} B")
    _assert_printed(ln.c_lbf_s_per_ft / 12.0, repr(c_in), rel=1e-6, what=f"{name} c")
    assert d["rated_load_lbf"] == d["plies_nd"] * d["strength_per_ply_lbf"]
    assert d["max_deflection_in"] == pytest.approx(d["max_strain_nd"] * d["length_ft"] * 12.0)
    dr = d["damping_reference"]
    k = (ln.a_lbf_per_ft2 / 144.0) * dr["deflection_in"] + ln.b_lbf_per_ft / 12.0
    _assert_printed(k, repr(dr["k_ref_lbf_per_in"]), rel=1e-6, what=f"{name} k_ref")
    row = lines.damping_table_row(dr["alpha_per_s"], k, dr["attached_mass_lbm"])
    for key, val in row.items():
        _assert_printed(val, repr(dr[key]), rel=1e-4, what=f"{name} {key}")
    assert ln.length_ft == d["length_ft"] and ln.mass_lbm == d["mass_lbm"]
    assert (ln.n_lumped, ln.n_parallel) == (d["lumped_masses_nd"], d["n_parallel_nd"])


# ---- segment tension (tension-only, smoothed) ------------------------------------------------

EXT = SYSTEM.extraction_line
KEV = SYSTEM.kevlar_line
LINE_CONSTS = [
    (EXT.a_lbf_per_ft2, EXT.b_lbf_per_ft, EXT.c_lbf_s_per_ft),
    (KEV.a_lbf_per_ft2, KEV.b_lbf_per_ft, KEV.c_lbf_s_per_ft),
]
SLACK_W = 1e-4  # segment_tension_lbf defaults
# jitted once (eager JAX compiles each primitive separately, which is what makes tests slow)
_tension = jax.jit(lines.segment_tension_lbf)
_tension_grad = jax.jit(jax.grad(lines.segment_tension_lbf, argnums=(0, 1)))
TENSION_W = 1.0


@pytest.mark.parametrize(
    "abc, min_slack_ft",
    [
        # extraction line (whole line, B = 1319 lbf/ft) and its 11-segment constants
        (LINE_CONSTS[0], 1e-3),
        ((121 * EXT.a_lbf_per_ft2, 11 * EXT.b_lbf_per_ft, 11 * EXT.c_lbf_s_per_ft), 1e-3),
        # Kevlar reposition line (B = 6.6e5 lbf/ft) and its 3-segment constants: see below
        (LINE_CONSTS[1], 1e-2),
        ((9 * KEV.a_lbf_per_ft2, 3 * KEV.b_lbf_per_ft, 3 * KEV.c_lbf_s_per_ft), 1e-2),
    ],
)
def test_segment_tension_zero_when_slack(abc, min_slack_ft):
    """Slack (delta < 0): tension <= 1 lbf, whatever the stretch rate (+-1000 ft/s).

    The slack smoothing leaks B w^2 / (4 |delta|) of tension (w = 1e-4 ft) on top of the 0.5 lbf of
    the smooth floor at 0. For the extraction line that is < 0.04 lbf from 1e-3 ft of slack on;
    the Kevlar line is 500x stiffer, so it reads 1.78 lbf (whole line) at delta = -1e-3 ft and
    stays <= 1 lbf only from 1e-2 ft of slack on (finding reported, not a failure of the law).
    """
    delta = -jnp.logspace(1.0, math.log10(min_slack_ft), 40)
    for rate in (-1000.0, -50.0, 0.0, 50.0, 1000.0):
        t = _tension(delta, jnp.full_like(delta, rate), *abc)
        assert bool(jnp.all(t >= 0.0)) and bool(jnp.all(t <= 1.0)), (rate, t)
    leak = _tension(-min_slack_ft, 0.0, *abc)
    assert float(leak) <= 0.5 + abc[1] * SLACK_W**2 / (4 * min_slack_ft) + 1e-9


@pytest.mark.parametrize("abc", LINE_CONSTS)
def test_segment_tension_stretched_matches_law(abc):
    """Stretched: T = A d^2 + B d + c d' (Eqs. 15, 21) within the smoothing error.

    Bound: (2 A d + B) w^2 / (2 d) from the slack smoothing (width w) plus W^2 / (4 T) from the
    smooth floor at 0 (width W = 1 lbf); the tanh gate is 1 to e^(-2 d / w) for d >> w.
    """
    a, b, c = abc
    for d in (0.01, 0.05, 0.5, 2.0):
        for rate in (-5.0, 0.0, 3.0, 40.0):
            exact = a * d * d + b * d + c * rate
            got = float(_tension(d, rate, a, b, c))
            bound = (2 * a * d + b) * SLACK_W**2 / (2 * d) + TENSION_W**2 / (4 * exact) + 1e-9
            assert exact > 5.0
            assert abs(got - exact) <= bound, (d, rate, got, exact, bound)


@pytest.mark.parametrize("abc", LINE_CONSTS)
def test_segment_tension_continuous_and_differentiable_at_slack(abc):
    a, b, c = abc
    f = lambda d, r: _tension(d, r, a, b, c)  # noqa: E731
    for rate in (-100.0, 0.0, 100.0):
        gaps = []
        for eps in (1e-5, 1e-7, 1e-9, 1e-11):
            gaps.append(abs(float(f(eps, rate) - f(-eps, rate))))
        assert gaps[-1] < 1e-4 * max(gaps[0], 1e-300) or gaps[-1] < 1e-8, gaps
        assert all(g2 <= g1 * 1.0001 for g1, g2 in zip(gaps, gaps[1:], strict=False)), gaps
        for d0 in (0.0, -SLACK_W, SLACK_W, -1e-2):
            gd, gr = _tension_grad(d0, rate, a, b, c)
            assert np.isfinite(float(gd)) and np.isfinite(float(gr)), (d0, rate, gd, gr)
            assert float(gr) >= 0.0  # more stretch rate never lowers the tension
    # gradient agrees with a central difference at slack
    h = 1e-8
    gd = float(_tension_grad(0.0, 0.0, a, b, c)[0])
    assert gd == pytest.approx(float(f(h, 0.0) - f(-h, 0.0)) / (2 * h), rel=1e-5)


@pytest.mark.parametrize("abc", LINE_CONSTS)
def test_segment_tension_never_negative(abc):
    d = jnp.concatenate([-jnp.logspace(-12, 1, 60), jnp.array([0.0]), jnp.logspace(-12, 1, 60)])
    r = jnp.array([-1e9, -1e6, -1e4, -100.0, -1.0, 0.0, 1.0, 100.0, 1e4])
    dd, rr = jnp.meshgrid(d, r)
    t = _tension(dd, rr, *abc)
    assert bool(jnp.all(jnp.isfinite(t))) and float(jnp.min(t)) >= 0.0


# =============================================================================================
# Inflation (Eqs. 27-31)
# =============================================================================================

D0_FT, V_FPS = 28.0, 360.0
NOM = {"cds_ft2": 460.0, "n_fill": 4.5, "expopen": 1.2, "ck": 1.2}
T_K = 0.25


def _cds_raw(t, cds_ft2=460.0, n_fill=4.5, expopen=1.2, ck=1.2):
    return inflation.drag_area_ft2(t, cds_ft2, n_fill, expopen, ck, D0_FT, V_FPS, t_k_s=T_K)


_cds = jax.jit(_cds_raw)
_cds_param_grad = jax.jit(jax.grad(_cds_raw, argnums=(1, 2, 3, 4)))


def _t_fp(cds_ft2=460.0, n_fill=4.5, expopen=1.2, ck=1.2):
    t_f = inflation.fill_time_s(n_fill, D0_FT, V_FPS)
    return float(inflation.time_to_peak_s(t_f, ck, expopen, cds_ft2))


def test_fill_time_and_time_to_peak():
    """t_f = n D0 / V (Eq. 28) = 0.35 s; t_fp = t_f Ck^(1/expopen) for CdS_{i-1} = 0 (Eq. 31)."""
    assert inflation.fill_time_s(4.5, 28.0, 360.0) == pytest.approx(0.35, rel=1e-15)
    assert inflation.fill_time_s(3.0, 28.0, 555.7) == pytest.approx(3.0 * 28.0 / 555.7, rel=1e-15)
    assert _t_fp() == pytest.approx(0.35 * 1.2 ** (1 / 1.2), rel=1e-14)
    # with a non-zero previous stage: growth from CdS_{i-1} reaches Ck CdS_i at t_fp
    t_fp = float(inflation.time_to_peak_s(0.35, 1.2, 1.2, 460.0, 100.0))
    grown = float(
        inflation.drag_area_ft2(
            t_fp * (1 - 1e-12), 460.0, 4.5, 1.2, 1.2, 28.0, 360.0, cds_prev_ft2=100.0
        )
    )
    assert grown == pytest.approx(1.2 * 460.0, rel=1e-10)


def test_inflation_piecewise_values():
    t_fp = _t_fp()
    assert float(_cds(-1.0)) == 0.0 and float(_cds(-1e-9)) == 0.0  # before t_i: CdS_{i-1} = 0
    assert float(_cds(0.0)) == 0.0
    assert float(_cds(t_fp)) == pytest.approx(1.2 * 460.0, rel=1e-14)  # peak, Eq. 29
    for t in (t_fp + T_K, t_fp + T_K + 1e-6, 1.0, 5.0, 100.0):
        assert float(_cds(t)) == 460.0  # steady CdS_i
    # growth Eq. 27 (exponent on t / t_f) and ramp-down Eq. 30
    assert float(_cds(0.2)) == pytest.approx(460.0 * (0.2 / 0.35) ** 1.2, rel=1e-14)
    t = t_fp + 0.1
    assert float(_cds(t)) == pytest.approx(552.0 * 1.2 ** ((t_fp - t) / T_K), rel=1e-14)


def test_inflation_continuous():
    """Value-continuous at t_i (t = 0), t_fp and t_fp + t_k: the jump -> 0 as the gap shrinks."""
    t_fp = _t_fp()
    for t0 in (0.0, t_fp, t_fp + T_K):
        gaps = [float(abs(_cds(t0 + e) - _cds(t0 - e))) for e in (1e-3, 1e-5, 1e-7, 1e-9)]
        assert gaps[-1] < 1e-5 and gaps[-1] < 1e-2 * gaps[0], (t0, gaps)
        assert all(g2 < g1 for g1, g2 in zip(gaps, gaps[1:], strict=False)), (t0, gaps)


def test_inflation_peak_is_maximum():
    t_fp = _t_fp()
    grid = jnp.concatenate([jnp.linspace(-0.5, 3.0, 350001), jnp.array([t_fp])])
    vals = _cds(grid)
    peak = 1.2 * 460.0
    assert float(jnp.max(vals)) <= peak * (1 + 1e-13)
    assert float(jnp.max(vals)) == pytest.approx(peak, rel=1e-14)
    i = int(jnp.argmax(vals[:-1]))
    assert abs(float(grid[i]) - t_fp) <= 2e-5  # grid step 1e-5 s
    assert float(jnp.min(vals)) >= 0.0


@pytest.mark.parametrize("t", [0.1, 0.3, 0.45, 0.6, 0.9, 2.0])
def test_inflation_parameter_gradients(t):
    """jax.grad w.r.t. cds, n, expopen, ck matches central differences (growth, ramp, steady)."""
    t_fp = _t_fp()
    assert min(abs(t - t_fp), abs(t - t_fp - T_K)) > 0.02  # away from the switching instants
    names = list(NOM)
    f = lambda *p: _cds(t, *p)  # noqa: E731
    grads = _cds_param_grad(t, *NOM.values())
    for i, name in enumerate(names):
        p = list(NOM.values())
        h = 1e-6 * p[i]
        hi, lo = list(p), list(p)
        hi[i] += h
        lo[i] -= h
        fd = float(f(*hi) - f(*lo)) / (2 * h)
        g = float(grads[i])
        assert np.isfinite(g)
        assert g == pytest.approx(fd, rel=1e-6, abs=1e-6), (name, t, g, fd)
    if t > t_fp + T_K:  # steady: d/dCdS = 1, nothing else matters
        assert float(grads[0]) == 1.0 and all(float(g) == 0.0 for g in grads[1:])


# =============================================================================================
# Atmosphere (US Standard Atmosphere 1976, geometric altitude)
# =============================================================================================

# U.S. Standard Atmosphere 1976, imperial-unit table at GEOMETRIC altitude: density slug/ft^3,
# pressure lbf/ft^2, temperature R, speed of sound ft/s.
# Note on 25,000 ft pressure: the task brief suggested 785.3 lbf/ft^2, but that is the 1976 value at
# 25,000 ft GEOPOTENTIAL (7620 m: 37,601 Pa). At 25,000 ft geometric (7610.9 m geopotential,
# T = 238.679 K) the 1976 table gives 37,650 Pa = 5.4607 psi = 786.33 lbf/ft^2, consistent with the
# 1.0663e-3 slug/ft^3 density of the same row; 785.3 would be 0.13 % off.
US1976 = {
    0.0: (2.3769e-3, 2116.22, 518.67, 1116.45),
    25000.0: (1.0663e-3, 786.33, 429.62, 1016.1),
    35000.0: (7.3820e-4, 499.34, 394.06, 973.14),
}
ATMOS_FUNCS = (
    atmosphere.density_slug_per_ft3,
    atmosphere.pressure_lbf_per_ft2,
    atmosphere.temperature_r,
    atmosphere.speed_of_sound_fps,
)
_JIT = {f: jax.jit(f) for f in ATMOS_FUNCS}
# 11 km geopotential tropopause at geometric altitude r h / (r - h), in ft
TROPOPAUSE_FT = 6356766.0 * 11000.0 / (6356766.0 - 11000.0) / 0.3048


@pytest.mark.parametrize("alt", list(US1976))
def test_us1976_table_values(alt):
    for func, expected in zip(ATMOS_FUNCS, US1976[alt], strict=True):
        got = float(_JIT[func](alt))
        assert got == pytest.approx(expected, rel=1e-3), (func.__name__, alt, got, expected)
    assert float(atmosphere.StandardDensity()(alt)) == float(atmosphere.density_slug_per_ft3(alt))
    assert REF["atmosphere"]["sea_level_density_slug_per_ft3"] == 0.0023769
    # ideal gas and a = sqrt(gamma R T) hold among the outputs (R = 1716.49 ft lbf/(slug R))
    rho, p, temp, a = (float(_JIT[f](alt)) for f in ATMOS_FUNCS)
    assert p / (rho * temp) == pytest.approx(1716.49, rel=1e-4)
    assert a == pytest.approx(math.sqrt(1.4 * 1716.49 * temp), rel=1e-4)


def test_atmosphere_continuous_at_tropopause():
    """Continuous across the 11 km (geopotential) tropopause, 36,151.8 ft geometric.

    Temperature and speed of sound are continuous to rounding. Pressure and density keep a
    residual step of -8.8e-7 relative (0.02 Pa, 4e-4 lbf/ft^2): the layer base pressures are the
    published 1976 values (22632.06 Pa), computed with R = 8314.32/28.9644 = 287.0531 J/(kg K),
    while atmosphere.py uses the ICAO R = 287.05287, whose lower layer reaches 22632.04 Pa at 11 km
    (the step at 20 km is -2.1e-6). Physically negligible; asserted here to stay below 1e-6.
    """
    assert 36151.0 < TROPOPAUSE_FT < 36153.0
    for func in ATMOS_FUNCS:
        jf = _JIT[func]
        lo, hi = float(jf(TROPOPAUSE_FT - 1e-6)), float(jf(TROPOPAUSE_FT + 1e-6))
        smooth = func in (atmosphere.temperature_r, atmosphere.speed_of_sound_fps)
        assert hi == pytest.approx(lo, rel=1e-9 if smooth else 1e-6), func.__name__
        lo, hi = float(jf(TROPOPAUSE_FT - 1.0)), float(jf(TROPOPAUSE_FT + 1.0))
        assert hi == pytest.approx(lo, rel=1e-4), func.__name__
    # isothermal above the tropopause (216.65 K = 389.97 R), lapse below
    temp = _JIT[atmosphere.temperature_r]
    assert float(temp(40000.0)) == pytest.approx(216.65 * 1.8, rel=1e-12)
    assert float(temp(30000.0)) > 216.65 * 1.8 + 1.0
    # the density slope has the physical kink: d ln(rho)/dh = -(g0/R + L)/T below (L = -6.5 K/km),
    # -g0/(R T) above, so the slope ratio below/above is (g0/R - 0.0065)/(g0/R) = 0.81
    g = jax.jit(jax.grad(atmosphere.density_slug_per_ft3))
    below, above = float(g(TROPOPAUSE_FT - 1e-3)), float(g(TROPOPAUSE_FT + 1e-3))
    g_over_r = 9.80665 / 287.05287
    assert below / above == pytest.approx((g_over_r - 0.0065) / g_over_r, rel=1e-5)


def test_atmosphere_vmappable_and_jittable():
    alts = jnp.linspace(-1000.0, 60000.0, 9)
    for func in ATMOS_FUNCS:
        batched = jax.jit(jax.vmap(func))(alts)
        loop = np.array([float(_JIT[func](float(h))) for h in alts])
        np.testing.assert_allclose(np.asarray(batched), loop, rtol=1e-14)
        np.testing.assert_allclose(np.asarray(_JIT[func](alts)), loop, rtol=1e-14)  # array input
    d = jax.jit(jax.vmap(jax.grad(atmosphere.density_slug_per_ft3)))(alts)
    assert bool(jnp.all(jnp.isfinite(d))) and bool(jnp.all(d < 0.0))  # density falls with height


def _cdt39_balloon():
    meta = json.loads((FLIGHTS / "CDT39" / "meta.json").read_text())
    tab = meta["day_of_flight_density"]
    return np.asarray(tab["altitude_ft"], float), np.asarray(tab["density_slug_per_ft3"], float)


def test_table_density_interpolates_and_clamps():
    alt, rho = _cdt39_balloon()
    td = jax.jit(lambda h: atmosphere.TableDensity(jnp.asarray(alt), jnp.asarray(rho))(h))
    np.testing.assert_allclose(np.asarray(td(jnp.asarray(alt))), rho, rtol=1e-15)
    mid = 0.5 * (alt[:-1] + alt[1:])
    np.testing.assert_allclose(
        np.asarray(td(jnp.asarray(mid))), 0.5 * (rho[:-1] + rho[1:]), rtol=1e-14
    )
    quarter = alt[3] + 0.25 * (alt[4] - alt[3])
    assert float(td(quarter)) == pytest.approx(0.75 * rho[3] + 0.25 * rho[4], rel=1e-14)
    assert float(td(alt[0] - 5000.0)) == rho[0] and float(td(alt[-1] + 5000.0)) == rho[-1]
    vm = jax.jit(jax.vmap(atmosphere.TableDensity(jnp.asarray(alt), jnp.asarray(rho))))
    np.testing.assert_allclose(
        np.asarray(vm(jnp.asarray(mid))), np.asarray(td(jnp.asarray(mid))), rtol=1e-15
    )
    # the balloon day is within a few percent of the standard day at the same heights
    std = np.asarray(_JIT[atmosphere.density_slug_per_ft3](jnp.asarray(alt)))
    assert np.all(np.abs(rho / std - 1.0) < 0.05)


def test_conditions_density_uses_flight_table():
    alt, rho = _cdt39_balloon()
    cond = cpasjax.conditions_from_flight(FLIGHTS / "CDT39")
    density = jax.jit(lambda c, h: c.density(h))
    np.testing.assert_allclose(np.asarray(density(cond, jnp.asarray(alt))), rho, rtol=1e-12)
    assert float(density(cond, alt[-1] + 1000.0)) == pytest.approx(rho[-1], rel=1e-15)  # clamped
    # without a table the conditions carry US 1976
    std = cpasjax.conditions_from_table1(REF, "CDT39")
    assert float(density(std, 25000.0)) == pytest.approx(1.0663e-3, rel=1e-3)


# =============================================================================================
# Chute geometry (Eqs. 23-26)
# =============================================================================================


def test_chute_geometry_matches_reference():
    ch = REF["extraction_parachute"]
    g = chute.chute_geometry(
        ch["nominal_diameter_D0_ft"],
        ch["suspension_line_length_ft"],
        ch["canopy_mass_lbm"],
        ch["suspension_line_mass_lbm"],
    )
    expected = ch["geometry_eqs_23_26"]
    assert expected.keys() <= g.keys()
    for key, val in expected.items():
        assert abs(g[key] - val) <= 1e-4, (key, g[key], val)
    assert g["projected_diameter_ft"] == pytest.approx(ch["projected_diameter_Dp_ft"], abs=1e-12)
    assert g["projected_diameter_ft"] == pytest.approx(0.70 * 28.0)  # Eq. 23
    assert g["cp_aft_of_skirt_ft"] == pytest.approx(0.163 * 19.6)  # Eq. 25
    assert chute.reefed_diameter_ft(math.pi * 10.0) == pytest.approx(10.0)  # Eq. 24
    assert SYSTEM.chute_cp_from_confluence_ft == expected["cp_from_confluence_ft"]


# =============================================================================================
# Aerodynamics
# =============================================================================================

TABLES = {"mated": SYSTEM.mated_aero, "ptv_alone": SYSTEM.ptv_aero, "cpss_alone": SYSTEM.cpss_aero}
_coefficients = jax.jit(lambda tab, a: tab.coefficients(a))
_qd = jax.jit(aero.wake_blend)
_dqd = jax.jit(jax.grad(aero.wake_blend))


@pytest.mark.parametrize("name", list(TABLES))
def test_aero_table_nodes_interpolation_periodic(name):
    tab = TABLES[name]
    raw = REF["aerodynamics"][name]
    nodes = np.asarray(raw["alpha_deg"], float)
    cols = [np.asarray(raw[k], float) for k in ("ca_nd", "cn_nd", "cm_nd")]
    for col in cols:  # the -180 and +180 rows agree, so periodic interpolation is continuous
        assert col[0] == col[-1]
    got = _coefficients(tab, jnp.asarray(nodes))
    for g, col in zip(got, cols, strict=True):
        np.testing.assert_allclose(np.asarray(g), col, rtol=0, atol=1e-15)
    # linear between nodes
    rng = np.random.default_rng(0)
    for frac in (0.25, 0.5, 0.9):
        a = nodes[:-1] + frac * np.diff(nodes)
        for g, col in zip(_coefficients(tab, jnp.asarray(a)), cols, strict=True):
            np.testing.assert_allclose(
                np.asarray(g), (1 - frac) * col[:-1] + frac * col[1:], rtol=0, atol=1e-13
            )
    # periodic: alpha, alpha +- 360 give the same coefficients
    alpha = jnp.asarray(rng.uniform(-180.0, 180.0, 200))
    base = _coefficients(tab, alpha)
    for shift in (360.0, -360.0, 720.0):
        for g0, g1 in zip(base, _coefficients(tab, alpha + shift), strict=True):
            np.testing.assert_allclose(np.asarray(g1), np.asarray(g0), rtol=0, atol=1e-11)
    for g0, g1 in zip(_coefficients(tab, 179.9999999), _coefficients(tab, -180.0), strict=True):
        assert float(g0) == pytest.approx(float(g1), abs=1e-8)


def test_wake_blend():
    D = 1000.0 / 12.0
    below = jnp.linspace(-10.0, 0.8 * D, 50)
    above = jnp.linspace(1.2 * D, 5 * D, 50)
    # (exactly at 0.8 D, (d/D - 0.8)/0.4 rounds to ~1e-16, hence the 1e-15 slack)
    assert bool(jnp.all(jnp.abs(_qd(below, D)) <= 1e-15))
    assert bool(jnp.all(jnp.abs(_qd(above, D) - 1.0) <= 1e-15))
    assert float(_qd(0.5 * D, D)) == 0.0 and float(_qd(2.0 * D, D)) == 1.0
    assert float(_qd(D, D)) == pytest.approx(0.5, abs=1e-15)
    d = jnp.linspace(0.7 * D, 1.3 * D, 2001)
    qd = _qd(d, D)
    assert bool(jnp.all(jnp.diff(qd) >= 0.0))
    # C1: the derivative is continuous (its steps on the grid stay within max|QD''| x step, no
    # jump at the ramp ends), 0 at both ends of the ramp, 1.5/(0.4 D) at its centre
    dq = jax.jit(jax.vmap(_dqd, in_axes=(0, None)))(d, D)
    step = float(d[1] - d[0])
    assert float(jnp.max(jnp.abs(jnp.diff(dq)))) <= 1.001 * 6.0 / (0.4 * D) ** 2 * step
    for edge in (0.8 * D, 1.2 * D):
        for e in (1e-6, -1e-6):
            assert abs(float(_dqd(edge + e, D))) < 1e-6
    assert float(_dqd(D, D)) == pytest.approx(1.5 / (0.4 * D), rel=1e-12)
    assert float(aero.effective_cmq(0.0, -0.3, 5.9)) == -0.3
    assert float(aero.effective_cmq(1.0, -0.3, 5.9)) == 5.9
    assert float(aero.effective_cmq(0.5, -0.3, 5.9)) == pytest.approx(2.8)


def test_body_aero_force_and_damping_sign():
    tab = SYSTEM.mated_aero
    s, l_ref = SYSTEM.sref_ft2, SYSTEM.lref_ft
    assert (s, l_ref) == (213.825, 16.5)
    rho = 1.0663e-3
    u, w = 300.0, 50.0
    v = math.hypot(u, w)
    qbar = 0.5 * rho * v * v
    force, m0, alpha, qb = aero.body_aero(tab, jnp.array([u, w]), rho, s, l_ref)
    assert float(alpha) == pytest.approx(math.degrees(math.atan2(w, u)), rel=1e-14)
    assert float(qb) == pytest.approx(qbar, rel=1e-14)
    ca, cn, cm = (float(c) for c in tab.coefficients(float(alpha)))
    np.testing.assert_allclose(np.asarray(force), [-qbar * s * ca, -qbar * s * cn], rtol=1e-13)
    assert float(m0) == pytest.approx(qbar * s * l_ref * cm, rel=1e-13)
    # Eq. 8 read literally (MODEL.md Sec. 5): M_damp = + qbar S L Cmq (q L / 2V)
    q = 0.3
    for cmq in (2.0, -2.0):
        _, m, _, _ = aero.body_aero(tab, jnp.array([u, w]), rho, s, l_ref, q_rps=q, cmq=cmq)
        damp = float(m - m0)
        assert damp == pytest.approx(qbar * s * l_ref * cmq * q * l_ref / (2 * v), rel=1e-9)
        assert (damp > 0.0) == (cmq > 0.0)  # positive cmq with positive q: nose-up
    _, m_scaled, _, _ = aero.body_aero(tab, jnp.array([u, w]), rho, s, l_ref, cm_scale=0.84)
    assert float(m_scaled) == pytest.approx(0.84 * float(m0), rel=1e-13)
    # head-on flow at alpha = 0: pure axial drag opposite +x (CA(0) = 0.8 > 0)
    force, _, alpha, _ = aero.body_aero(tab, jnp.array([400.0, 0.0]), rho, s, l_ref)
    assert float(alpha) == 0.0 and float(force[0]) < 0.0 and abs(float(force[1])) < 1e-9


# =============================================================================================
# Mass properties (MODEL.md Sec. 2)
# =============================================================================================


def _table1_conditions(test_id):
    # An explicit aircraft-rate table sidesteps the mean-profile bug at 35 kft (see
    # test_conditions_from_table1_default_rate_35kft); mass_split does not use the rate.
    return cpasjax.conditions_from_table1(
        REF, test_id, aircraft_rate=(np.array([-10.0, 10.0]), np.zeros(2))
    )


@pytest.mark.parametrize("test_id", TEST_IDS)
def test_mass_split_matches_reference(test_id):
    t = REF["tests"][test_id]
    ms = mass_split(SYSTEM, _table1_conditions(test_id))
    # The JSON prints mated_cg_in to 3 decimals (1e-6 relative is below its rounding, up to
    # 1.5e-5 relative), so the CG is matched within half a unit of that digit, 5e-4 in.
    # (CDT37/39 sit exactly on a tie: -32.3125 printed -32.312, hence the 1e-9 margin.)
    np.testing.assert_allclose(
        np.asarray(ms.mated_cg_ft) * 12.0, t["mated_cg_in"], rtol=0, atol=5e-4 * (1 + 1e-9)
    )
    # cpss_iyy_lbm_in2 is printed to 100 lbm in^2 (<= 5e-7 relative): 1e-6 relative holds
    iyy_c = float(ms.cpss_iyy_slug_ft2) * LBM_IN2_PER_SLUG_FT2
    assert iyy_c == pytest.approx(t["cpss_iyy_lbm_in2"], rel=1e-6)
    assert float(ms.cpss_mass_slug) * LBM_PER_SLUG == pytest.approx(t["cpss_mass_lbm"], rel=1e-12)
    assert float(ms.ptv_mass_slug) * LBM_PER_SLUG == pytest.approx(t["ptv_mass_lbm"], rel=1e-12)
    assert float(ms.ptv_iyy_slug_ft2) * LBM_IN2_PER_SLUG_FT2 == pytest.approx(
        t["ptv_iyy_lbm_in2"], rel=1e-12
    )
    # mated CG = mass-weighted PTV and CPSS CGs (inches, from the JSON directly)
    mp = REF["mass_properties"]
    m_p, m_c = mp["ptv_mass_lbm"], t["mated_mass_lbm"] - mp["ptv_mass_lbm"]
    cg = (m_p * np.asarray(mp["ptv_cg_in"]) + m_c * np.asarray(mp["cpss_cg_in"])) / (m_p + m_c)
    np.testing.assert_allclose(np.asarray(ms.mated_cg_ft) * 12.0, cg, rtol=1e-13)


@pytest.mark.parametrize("test_id", TEST_IDS)
def test_mass_split_parallel_axis(test_id):
    """Both bodies' Iyy transferred to the mated CG add up to the Table 1 Iyy."""
    t = REF["tests"][test_id]
    ms = mass_split(SYSTEM, _table1_conditions(test_id))
    total = 0.0
    for m, iyy, r in (
        (ms.ptv_mass_slug, ms.ptv_iyy_slug_ft2, ms.ptv_cg_ft),
        (ms.cpss_mass_slug, ms.cpss_iyy_slug_ft2, ms.cpss_cg_ft),
    ):
        total += float(iyy) + float(m) * float(jnp.sum((jnp.asarray(r) - ms.mated_cg_ft) ** 2))
    assert total * LBM_IN2_PER_SLUG_FT2 == pytest.approx(t["mated_iyy_lbm_in2"], rel=1e-12)
    assert float(ms.mated_mass_slug) == pytest.approx(
        float(ms.ptv_mass_slug + ms.cpss_mass_slug), rel=1e-14
    )
    assert float(ms.cpss_iyy_slug_ft2) > 0.0


def test_conditions_from_table1_default_rate_25kft():
    """Default prediction rate at 25 kft: 0 before first motion (bag strip + 0.3 s), then the mean
    profile anchored at first motion (REF aircraft.mean_pitch_rate_profile, anchor -2.2 s)."""
    cond = cpasjax.conditions_from_table1(REF, "CDT39")
    fm = -2.5 + 0.3
    assert float(cond.aircraft_rate_rps(fm - 0.1)) == 0.0
    assert float(cond.aircraft_rate_rps(fm + (0.0 - (-2.2)))) == pytest.approx(math.radians(2.4))


@pytest.mark.parametrize("test_id", ["CDT311", "CDT315"])
def test_conditions_from_table1_default_rate_35kft(test_id):
    cond = cpasjax.conditions_from_table1(REF, test_id)
    fm = -2.5 + 0.3
    assert float(cond.aircraft_rate_rps(fm - 0.1)) == 0.0
    assert float(cond.aircraft_rate_rps(fm + (0.0 - (-1.45)))) == pytest.approx(math.radians(2.4))
    # the profile value at the 35 kft anchor (-1.45 s on the profile axis) applies from first motion
    assert float(cond.aircraft_rate_rps(fm + 1e-9)) == pytest.approx(math.radians(0.475), rel=1e-3)


# =============================================================================================
# Params and nominal_params
# =============================================================================================

# Paper Table 2 (CPAS Reconstructed Aerodynamic Properties): Mated_cmq_wake, Mated_cmq, D (in),
# KCm_ptv.
TABLE2 = {
    "CDT33": (-0.30, 5.9, 1200, 0.84),
    "CDT35": (-3.80, 9.6, 1200, 0.95),
    "CDT37": (5.50, 0.2, 1000, 0.85),
    "CDT39": (5.60, 0.5, 1000, 1.0),
    "CDT310": (4.00, 0.2, 1000, 1.22),
    "CDT311": (3.5, -0.3, 1000, 1.0),
    "CDT315": (4.0, 0.2, 1000, 1.22),
}


@pytest.mark.parametrize("test_id", TEST_IDS)
def test_nominal_params_table2(test_id):
    alt = REF["tests"][test_id]["altitude_ft"]
    p = nominal_params(REF, alt, test_id, bag_strip_s=-2.446)
    cmq_wake, cmq, d_in, kcm = TABLE2[test_id]
    assert float(p.cmq_wake) == cmq_wake and float(p.cmq) == cmq
    assert float(p.wake_distance_in) == d_in and float(p.kcm_ptv) == kcm
    band = "nominal_35kft" if alt > 30000 else "nominal_25kft"
    assert float(p.cds_ft2) == {"nominal_35kft": 390.0, "nominal_25kft": 460.0}[band]
    assert (float(p.n_fill), float(p.expopen), float(p.ck)) == (4.5, 1.2, 1.2)
    assert float(p.t_inflation_s) == -2.446
    assert set(p.to_dict()) == set(PARAM_NAMES)


def test_nominal_params_unknown_test_is_table2_mean():
    p = nominal_params(REF, 25000.0, None)
    rows = np.asarray(list(TABLE2.values()), float)
    mean = rows.mean(axis=0)
    got = [float(p.cmq_wake), float(p.cmq), float(p.wake_distance_in), float(p.kcm_ptv)]
    np.testing.assert_allclose(got, mean, rtol=1e-12)
    assert float(nominal_params(REF, 25000.0, "CDT999").cmq) == pytest.approx(mean[1])


def test_params_from_dict_and_replace():
    base = nominal_params(REF, 24988.0, "CDT39")
    p = cpasjax.Params.from_dict({"cmq": 1.5, "n_fill": 5}, base)
    assert float(p.cmq) == 1.5 and float(p.n_fill) == 5.0
    assert {k: v for k, v in p.to_dict().items() if k not in ("cmq", "n_fill")} == {
        k: v for k, v in base.to_dict().items() if k not in ("cmq", "n_fill")
    }
    assert float(base.cmq) == 0.5  # base untouched
    for bad in ({"cmq_wak": 1.0}, {"CdS": 400.0}):
        with pytest.raises(DataError) as err:
            cpasjax.Params.from_dict(bad, base, source="fit.json")
        name = next(iter(bad))
        assert err.value.field == name and name in str(err.value) and "fit.json" in str(err.value)
    for value in ("1.5", None, True, float("nan"), float("inf"), [1.0]):
        with pytest.raises(DataError) as err:
            cpasjax.Params.from_dict({"expopen": value}, base)
        assert err.value.field == "expopen" and "expopen" in str(err.value)
    r = base.replace(ck=1.3, cds_ft2=400.0)
    assert float(r.ck) == 1.3 and float(r.cds_ft2) == 400.0 and float(base.ck) == 1.2
    assert float(r.cmq_wake) == float(base.cmq_wake)
    assert all(jnp.asarray(getattr(r, k)).dtype == jnp.float64 for k in PARAM_NAMES)
    with pytest.raises(KeyError):
        base.replace(not_a_param=1.0)
    # vmappable: a stacked batch of Params maps through a function of its leaves
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), base, r)
    out = jax.vmap(lambda q: q.cds_ft2 * q.ck)(batch)
    np.testing.assert_allclose(np.asarray(out), [460.0 * 1.2, 400.0 * 1.3], rtol=1e-15)

"""Extraction-parachute centre of pressure and centre of gravity (paper Eqs. 23-26), in ft."""

from __future__ import annotations

import math


def projected_diameter_ft(d0_ft):
    """Projected diameter Dp = 0.70 D0 of the extraction parachute (paper Eq. 23).

    Arguments:
        d0_ft: nominal diameter D0, ft.

    Returns:
        Dp, ft.
    """
    return 0.70 * d0_ft  # Eq. 23


def reefed_diameter_ft(reefing_line_length_ft):
    """Reefed diameter D_r = L / pi of a skirt held by a reefing line of length L (paper Eq. 24).

    Arguments:
        reefing_line_length_ft: reefing line length L, ft.

    Returns:
        D_r, ft.
    """
    return reefing_line_length_ft / math.pi  # Eq. 24


def cp_aft_of_skirt_ft(dp_ft):
    """Distance of the centre of pressure aft of the skirt, 0.163 Dp (paper Eq. 25).

    Arguments:
        dp_ft: projected diameter Dp, ft (:func:`projected_diameter_ft`).

    Returns:
        Distance along the chute centreline, ft (away from the confluence).
    """
    return 0.163 * dp_ft  # Eq. 25


def chute_geometry(d0_ft, suspension_line_length_ft, canopy_mass_lbm, suspension_line_mass_lbm):
    """Distances from the suspension-line confluence along the chute centreline (Fig. 16).

    Arguments:
        d0_ft: nominal diameter D0, ft.
        suspension_line_length_ft: suspension line length c, confluence to skirt, ft (at least
            Dp / 2).
        canopy_mass_lbm: canopy mass, lbm.
        suspension_line_mass_lbm: suspension line mass, lbm (only the ratio of the two masses
            enters).

    Returns:
        A dict of Python floats, ft: ``projected_diameter_ft`` (Dp, Eq. 23),
        ``a_half_projected_ft`` (a = Dp / 2), ``b_confluence_to_skirt_ft``
        (b = sqrt(c^2 - a^2)), ``cp_aft_of_skirt_ft`` (Eq. 25), ``cp_from_confluence_ft``
        (b + that), ``cg_sl_from_confluence_ft`` (c cos(theta) / 2, cos(theta) = b / c),
        ``cg_canopy_from_confluence_ft`` (b + Dp / 4) and ``cg_ext_from_confluence_ft`` (the
        mass-weighted CG of lines and canopy, Eq. 26).

    Raises:
        ValueError: ``suspension_line_length_ft`` < Dp / 2 (``math.sqrt`` of a negative).
    """
    dp = projected_diameter_ft(d0_ft)
    a = 0.5 * dp
    c = suspension_line_length_ft
    b = math.sqrt(c * c - a * a)
    cp_skirt = cp_aft_of_skirt_ft(dp)
    cos_theta = b / c
    cg_sl = c * cos_theta / 2.0  # Eq. 26
    cg_canopy = b + dp / 4.0  # Eq. 26
    m_total = canopy_mass_lbm + suspension_line_mass_lbm
    cg_ext = (cg_sl * suspension_line_mass_lbm + cg_canopy * canopy_mass_lbm) / m_total  # Eq. 26
    return {
        "projected_diameter_ft": dp,
        "a_half_projected_ft": a,
        "b_confluence_to_skirt_ft": b,
        "cp_aft_of_skirt_ft": cp_skirt,
        "cp_from_confluence_ft": b + cp_skirt,
        "cg_sl_from_confluence_ft": cg_sl,
        "cg_canopy_from_confluence_ft": cg_canopy,
        "cg_ext_from_confluence_ft": cg_ext,
    }

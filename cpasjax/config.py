"""Typed configuration: the reference file (vehicle, aero, chute, lines, ramp, window) as a pytree
``System``, per-flight ``Conditions`` (paper Table 1 plus the day-of-flight tables) and the fitted
``Params``. Units: inputs are imperial as in the files; ``System`` and ``Conditions`` hold the
state-equation units (ft, slug, lbf, s, rad) with the unit in every field name.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .errors import DataError
from .io.flight import CONFIGURATIONS  # noqa: F401  (re-exported: one definition, the flight format's)
from .params import PARAM_NAMES, PARAM_UNITS  # noqa: F401  (re-exported: the one parameter table)
from .physics import atmosphere, lines
from .physics.aero import AeroTable

G_FPS2 = 32.174
LBM_PER_SLUG = 32.174
IN_PER_FT = 12.0


def load_reference(path=None) -> dict[str, Any]:
    """The reference configuration (package data copy of cpas_reference.json) as a dict.

    Arguments:
        path: a reference JSON file to read instead; None (default): the package's copy.

    Returns:
        dict: the parsed JSON (a new dict on every call).

    Raises:
        DataError: the text is not valid JSON.
        OSError: ``path`` cannot be opened or read (e.g. FileNotFoundError).
    """
    if path is None:
        text = resources.files("cpasjax").joinpath("data/cpas_reference.json").read_text()
        name = "cpasjax/data/cpas_reference.json"
    else:
        with open(path) as fh:
            text = fh.read()
        name = str(path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(
            name, None, f"invalid JSON ({exc.msg}, line {exc.lineno})", "JSON"
        ) from None


def _pt_ft(p_in):
    return jnp.asarray(np.asarray(p_in, dtype=float) / IN_PER_FT)


# ----------------------------------------------------------------------------------------------
# Parameters
# ----------------------------------------------------------------------------------------------


class Params(eqx.Module):
    """Per-flight fitted parameters (MODEL.md Sec. 9). Every leaf is a float array (vmappable)."""

    cds_ft2: Any
    n_fill: Any
    expopen: Any
    ck: Any
    t_inflation_s: Any
    cmq_wake: Any
    cmq: Any
    wake_distance_in: Any
    kcm_ptv: Any

    def to_dict(self) -> dict[str, float]:
        """The parameters as {name: float}, in :data:`PARAM_NAMES` order and their units
        (:data:`PARAM_UNITS`).

        Returns:
            dict: parameter name -> Python float (the parameters must be concrete scalars).
        """
        return {k: float(getattr(self, k)) for k in PARAM_NAMES}

    def replace(self, **kw) -> Params:
        """A copy with the parameters given by keyword replaced (values as float arrays).

        Arguments:
            kw: parameter name (:data:`PARAM_NAMES`) -> new value in its unit
                (:data:`PARAM_UNITS`): a number or array.

        Returns:
            A new :class:`Params`, every leaf (replaced or kept) as a float jnp array.

        Raises:
            KeyError: a name that is not one of :data:`PARAM_NAMES`.
        """
        for k in kw:
            if k not in PARAM_NAMES:
                raise KeyError(f"unknown parameter {k!r}; expected one of {', '.join(PARAM_NAMES)}")
        vals = {k: kw.get(k, getattr(self, k)) for k in PARAM_NAMES}
        return Params(**{k: jnp.asarray(v, dtype=float) for k, v in vals.items()})

    @staticmethod
    def from_dict(d: dict[str, float], base: Params, source: str = "parameters") -> Params:
        """``base`` with the values of ``d`` replaced.

        Arguments:
            d: parameter name -> value, in the parameter's unit (:data:`PARAM_UNITS`).
            base: the values of the parameters not in ``d``.
            source: the file or option named in errors.

        Returns:
            A new :class:`Params` (:meth:`replace`).

        Raises:
            DataError: an unknown name, or a value that is not a finite number (bools refused).
        """
        out = {}
        for k, v in d.items():
            if k not in PARAM_NAMES:
                raise DataError(
                    source, k, "unknown parameter name", "one of " + ", ".join(PARAM_NAMES)
                )
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise DataError(source, k, f"value {v!r} is not a finite number", "a number")
            out[k] = v
        return base.replace(**out)


# ----------------------------------------------------------------------------------------------
# System (reference file)
# ----------------------------------------------------------------------------------------------


class LineSpec(eqx.Module):
    """One line (whole-line constants in ft units; per-segment values derive from n_lumped)."""

    length_ft: float
    a_lbf_per_ft2: float
    b_lbf_per_ft: float
    c_lbf_s_per_ft: float
    mass_lbm: float
    n_lumped: int = eqx.field(static=True)
    n_parallel: int = eqx.field(static=True)


def _line_spec(d: dict) -> LineSpec:
    a_in, b_in = lines.nonlinear_coefficients(
        d["rated_load_lbf"], d["max_deflection_in"], d["n_exponent_nd"]
    )
    ref = d["damping_reference"]
    k_ref = lines.nonlinear_stiffness(a_in, b_in, ref["deflection_in"])
    zeta = lines.damping_ratio(lines.log_decrement(ref["alpha_per_s"]))
    c_in = lines.damping_coefficient_lbf_s_per_in(zeta, k_ref, ref["attached_mass_lbm"], G_FPS2)
    return LineSpec(
        length_ft=float(d["length_ft"]),
        a_lbf_per_ft2=float(a_in * IN_PER_FT**2),
        b_lbf_per_ft=float(b_in * IN_PER_FT),
        c_lbf_s_per_ft=float(c_in * IN_PER_FT),
        mass_lbm=float(d["mass_lbm"]),
        n_lumped=int(d["lumped_masses_nd"]),
        n_parallel=int(d["n_parallel_nd"]),
    )


def _yaw_table(aero: dict, name: str) -> AeroTable | None:
    """The optional yaw-plane table ``aerodynamics.<name>_yaw_plane`` of a reference dict (the
    6-DOF model's non-axisymmetric switch; the package's reference has none): the pitch tables'
    format, its angle the yaw-plane sideslip atan2(v, u) in deg from -180 to 180, CN the side
    force coefficient (+ toward -y at + sideslip, as CN toward -z at + alpha) and Cm the yaw
    moment coefficient (+ nose left at + sideslip, as Cm nose up at + alpha). None if absent."""
    key = f"{name}_yaw_plane"
    if key not in aero:
        return None
    d = aero[key]
    field = f"aerodynamics.{key}"
    try:
        cols = {k: np.asarray(d[k], dtype=float) for k in ("alpha_deg", "ca_nd", "cn_nd", "cm_nd")}
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(
            "cpas_reference.json", field, f"unreadable table ({exc})",
            "lists alpha_deg, ca_nd, cn_nd, cm_nd of numbers",
        ) from None  # fmt: skip
    a = cols["alpha_deg"]
    if (
        a.ndim != 1
        or a.size < 2
        or any(c.shape != a.shape for c in cols.values())
        or not all(np.all(np.isfinite(c)) for c in cols.values())
        or np.any(np.diff(a) <= 0)
        or a[0] > -180.0
        or a[-1] < 180.0
    ):
        raise DataError(
            "cpas_reference.json", field, "not a table over -180..180 deg",
            "equal-length finite lists, alpha_deg strictly increasing from <= -180 to >= 180",
        )  # fmt: skip
    return _table(d)


def _table(d: dict) -> AeroTable:
    return AeroTable(
        alpha_deg=jnp.asarray(d["alpha_deg"], dtype=float),
        ca_nd=jnp.asarray(d["ca_nd"], dtype=float),
        cn_nd=jnp.asarray(d["cn_nd"], dtype=float),
        cm_nd=jnp.asarray(d["cm_nd"], dtype=float),
    )


class System(eqx.Module):
    """Everything fixed by the reference file. Points are body-frame [x, z] in ft from the CPSS
    origin (aft, bottom, centre of the platform)."""

    g_fps2: float
    sref_ft2: float
    lref_ft: float
    mated_aero: AeroTable
    ptv_aero: AeroTable
    cpss_aero: AeroTable
    mated_mrc_ft: Any
    ptv_mass_slug: float
    ptv_iyy_slug_ft2: float
    ptv_cg_ft: Any
    cpss_cg_ft: Any
    platform_length_ft: float
    aft_corner_ft: Any
    fwd_corner_ft: Any
    eftc_ft: Any
    backstop_attach_ft: Any
    confluence_stowed_ft: Any
    chute_mass_slug: float
    chute_d0_ft: float
    chute_cp_from_confluence_ft: float
    t_k_s: float
    extraction_line: LineSpec
    kevlar_line: LineSpec
    sling_line: LineSpec
    lumped_damping_ratio: float
    epjd_mass_slug: float
    confluence_mass_slug: float
    contact_k_lbf_per_ft: Any
    contact_c_lbf_s_per_ft: Any
    friction_mu: float
    friction_v_ref_fps: float
    ramp_edge_from_ac_cg_ft: Any
    cpss_origin_from_edge_ft: float
    window_open_s: float
    window_close_s: float
    pitch_box_deg: Any
    rate_box_dps: Any
    separation_lag_s: float
    programmer_distance_ft: float
    handover_duration_s: float
    release_fraction_of_weight: float
    mated_yaw_aero: AeroTable | None = None
    """Optional yaw-plane table of the mated vehicle (6-DOF only, :func:`_yaw_table`): with it
    the 6-DOF aerodynamics are two-plane (non-axisymmetric), without it axisymmetric."""
    ptv_yaw_aero: AeroTable | None = None
    """Optional yaw-plane table of the PTV alone (as ``mated_yaw_aero``)."""
    cpss_yaw_aero: AeroTable | None = None
    """Optional yaw-plane table of the CPSS alone (as ``mated_yaw_aero``)."""

    @staticmethod
    def from_reference(ref: dict | None = None) -> System:
        """The System of a reference dict (default :func:`load_reference`, the package's copy).

        Converts the file's units to the state-equation units (in -> ft, lbm -> slug, lbm in^2 ->
        slug ft^2; line constants by Eqs. 13-14, 16, 19-21, per ft) and sets the constants the file
        does not hold (lumped-mass damping ratio 0.3, friction reference speed 0.5 ft/s, hand-over
        duration 1.2 s, release at 0.5 x weight).

        Arguments:
            ref: the reference dict (as :func:`load_reference` returns it); None (default):
                :func:`load_reference` of the package's copy.

        Returns:
            The :class:`System`.

        Raises:
            DataError: an optional yaw-plane table (``aerodynamics.<body>_yaw_plane``) that is
                unreadable or not a table over -180..180 deg.
        """
        ref = load_reference() if ref is None else ref
        mp, geo, aero = ref["mass_properties"], ref["geometry"], ref["aerodynamics"]
        ch, ramp, logic = ref["extraction_parachute"], ref["ramp"], ref["separation_logic"]
        ln = ref["lines"]
        return System(
            g_fps2=float(ref["constants"]["g_fps2"]),
            sref_ft2=float(aero["sref_ft2"]),
            lref_ft=float(aero["lref_ft"]),
            mated_aero=_table(aero["mated"]),
            ptv_aero=_table(aero["ptv_alone"]),
            cpss_aero=_table(aero["cpss_alone"]),
            mated_yaw_aero=_yaw_table(aero, "mated"),
            ptv_yaw_aero=_yaw_table(aero, "ptv_alone"),
            cpss_yaw_aero=_yaw_table(aero, "cpss_alone"),
            mated_mrc_ft=_pt_ft(geo["mated_aero_mrc_in"]),
            ptv_mass_slug=mp["ptv_mass_lbm"] / LBM_PER_SLUG,
            ptv_iyy_slug_ft2=mp["ptv_iyy_lbm_in2"] / LBM_PER_SLUG / IN_PER_FT**2,
            ptv_cg_ft=_pt_ft(mp["ptv_cg_in"]),
            cpss_cg_ft=_pt_ft(mp["cpss_cg_in"]),
            platform_length_ft=geo["platform_length_in"] / IN_PER_FT,
            aft_corner_ft=_pt_ft(geo["platform_aft_bottom_corner_in"]),
            fwd_corner_ft=_pt_ft(geo["platform_forward_bottom_corner_in"]),
            eftc_ft=_pt_ft(geo["eftc_extraction_attach_in"]),
            backstop_attach_ft=_pt_ft(geo["backstop_sling_attach_in"]),
            confluence_stowed_ft=_pt_ft(geo["confluence_stowed_on_shelf_in"]),
            chute_mass_slug=ch["total_mass_lbm"] / LBM_PER_SLUG,
            chute_d0_ft=float(ch["nominal_diameter_D0_ft"]),
            chute_cp_from_confluence_ft=float(ch["geometry_eqs_23_26"]["cp_from_confluence_ft"]),
            t_k_s=float(ch["t_k_s"]),
            extraction_line=_line_spec(ln["extraction_line"]),
            kevlar_line=_line_spec(ln["reposition_deployment_line"]),
            sling_line=_line_spec(ln["backstop_bottom_slings"]),
            lumped_damping_ratio=0.3,
            epjd_mass_slug=ref["hardware_masses"]["epjd_mass_lbm"] / LBM_PER_SLUG,
            confluence_mass_slug=ref["hardware_masses"]["confluence_6to2_mass_lbm"] / LBM_PER_SLUG,
            # arrays, not floats: data of the compiled function (the model-form alternatives of
            # the contact constants reuse the fit's program)
            contact_k_lbf_per_ft=jnp.asarray(
                ramp["contact_stiffness_lbf_per_in"] * IN_PER_FT, dtype=float
            ),
            contact_c_lbf_s_per_ft=jnp.asarray(
                ramp["contact_damping_lbf_s_per_in"] * IN_PER_FT, dtype=float
            ),
            friction_mu=float(ramp["roller_friction_coefficient_nd"]),
            friction_v_ref_fps=0.5,
            ramp_edge_from_ac_cg_ft=jnp.asarray(
                ref["aircraft"]["ramp_edge_from_aircraft_cg_ft"], dtype=float
            ),
            cpss_origin_from_edge_ft=float(
                ref["aircraft"]["cpss_origin_initial_from_ramp_edge_along_deck_ft"]
            ),
            window_open_s=float(logic["window_open_t_rc_s"]),
            window_close_s=float(logic["window_close_t_rc_s"]),
            pitch_box_deg=jnp.asarray(logic["pitch_box_deg"], dtype=float),
            rate_box_dps=jnp.asarray(logic["pitch_rate_box_dps"], dtype=float),
            separation_lag_s=float(logic["separation_lag_s"]),
            programmer_distance_ft=float(logic["programmer_deploy_separation_distance_ft"]),
            handover_duration_s=1.2,
            release_fraction_of_weight=0.5,
        )


# ----------------------------------------------------------------------------------------------
# Conditions (per flight)
# ----------------------------------------------------------------------------------------------


class Conditions(eqx.Module):
    """Per-flight initial conditions and environment (paper Table 1 + day-of-flight tables).

    ``configuration`` is static (it changes the bodies and lines); everything else is a float array,
    so a batch of conditions of one configuration can be vmapped.
    """

    altitude_ft: Any
    velocity_fps: Any
    ramp_angle_deg: Any
    mated_mass_lbm: Any
    mated_iyy_lbm_in2: Any
    density_alt_ft: Any
    density_slug_per_ft3: Any
    ac_rate_t_rc_s: Any
    ac_rate_dps: Any
    bag_strip_s: Any
    cpss_cg_offset_ft: Any  # (2,) body-frame shift of the CPSS CG (mass-property dispersion)
    pitch_box_deg: Any  # (2,) logic-window pitch box
    rate_box_dps: Any  # (2,) logic-window pitch-rate box
    window_s: Any  # (2,) window open / close, s after ramp clear
    separation_lag_s: Any  # command -> physical separation
    command_frame: Any = float("nan")
    """Separation command frame (100 Hz avionics frames after ramp clear) held fixed; NaN: the
    first frame at or after window entry (the logic's). The fit holds it while it searches the
    neighbouring frames (:func:`cpasjax.fit.frame_search`)."""
    wind_fps: Any = eqx.field(default_factory=lambda: jnp.zeros(3))
    """(3,) steady wind: velocity of the air mass over the ground, ft/s, carried-frame axes (x
    forward along the aircraft heading, y right, z down). The carried frame moves at V0 e_x over
    the ground, so the air-relative velocity of a point moving at v in it is v + V0 e_x - W(t)
    (:meth:`wind_at`). An aircraft sideslip beta at release is the equivalent lateral air
    velocity W_y = -V0 tan(beta) (beta > 0: the relative wind from the right); a wind steady
    relative to a crabbed aircraft flying at V0 is no wind at all (only W relative to the
    aircraft's trim matters). The planar model takes the x and z components (y must be 0 there:
    :func:`check_planar`); the 6-DOF model all three."""
    gust_fps: Any = eqx.field(default_factory=lambda: jnp.zeros(3))
    """(3,) peak of a discrete 1-cosine gust added to ``wind_fps``, ft/s, same axes."""
    gust_start_s: Any = eqx.field(default_factory=lambda: jnp.zeros(()))
    """Start of the gust, s t-RC."""
    gust_length_s: Any = eqx.field(default_factory=lambda: jnp.zeros(()))
    """Whole duration of the gust, s (0: no gust); its peak at ``gust_start_s + L / 2``."""
    cpss_cg_y_ft: Any = eqx.field(default_factory=lambda: jnp.zeros(()))
    """Lateral (body y, right) shift of the CPSS CG, ft (6-DOF only: the mated CG moves by the
    CPSS mass fraction of it; the inertias stay diagonal, the products of inertia the shift adds
    neglected)."""
    attach_y_ft: Any = eqx.field(default_factory=lambda: jnp.zeros(()))
    """Lateral (body y, right) offset of the extraction-line attach points on the platform (EFTC,
    backstop), ft (6-DOF only)."""
    aircraft_roll_deg: Any = eqx.field(default_factory=lambda: jnp.zeros(()))
    """Aircraft roll (bank) angle at release, deg, + right wing down, held through the run (6-DOF
    only). The 6-DOF model then integrates in the aircraft's rolled carried frame (rotated by
    this angle about x, through the aircraft CG: the deck, rails and lines as at zero roll,
    gravity g (0, sin phi, cos phi), the wind rotated into it, altitudes from the level z) and
    reports attitudes, positions and velocities in the level carried frame
    (:func:`cpasjax.model.dynamics6.roll_dcm`)."""
    ac_roll_rate_t_rc_s: Any = eqx.field(default_factory=lambda: _zero_rate_table()[0])
    """(RATE_ROWS,) knot times of the aircraft roll-rate table, s t-RC (6-DOF only)."""
    ac_roll_rate_dps: Any = eqx.field(default_factory=lambda: _zero_rate_table()[1])
    """(RATE_ROWS,) aircraft body roll rate p at the knots, deg/s, + right wing going down
    (linear between the knots, 0 outside the table; 6-DOF only: :meth:`aircraft_rates_rps`)."""
    ac_yaw_rate_t_rc_s: Any = eqx.field(default_factory=lambda: _zero_rate_table()[0])
    """(RATE_ROWS,) knot times of the aircraft yaw-rate table, s t-RC (6-DOF only)."""
    ac_yaw_rate_dps: Any = eqx.field(default_factory=lambda: _zero_rate_table()[1])
    """(RATE_ROWS,) aircraft body yaw rate r at the knots, deg/s, + nose going right (6-DOF
    only)."""
    configuration: str = eqx.field(static=True, default="standard")

    def mated_mass_slug(self):
        """Mated mass, slug.

        Returns:
            ``mated_mass_lbm`` / 32.174, same shape (slug).
        """
        return self.mated_mass_lbm / LBM_PER_SLUG

    def density(self, alt_ft):
        """Air density at altitude ``alt_ft`` (ft), slug/ft^3: linear in the day-of-flight table
        (its end values outside it).

        Arguments:
            alt_ft: altitude(s) MSL, ft, any shape.

        Returns:
            Density, slug/ft^3, the shape of ``alt_ft``.
        """
        return jnp.interp(alt_ft, self.density_alt_ft, self.density_slug_per_ft3)

    def wind_at(self, t_s):
        """Air-mass velocity over the ground W(t), ft/s, carried-frame axes, shape (3,): the
        steady ``wind_fps`` plus the 1-cosine gust
        W_g(t) = gust_fps (1 - cos(2 pi (t - t_g) / L)) / 2 for t_g <= t <= t_g + L (0 outside,
        and everywhere for L = 0).

        Arguments:
            t_s: time, s (t-RC axis), shape ().

        Returns:
            W, ft/s, shape (3,).
        """
        length = self.gust_length_s
        safe = jnp.where(length > 0.0, length, 1.0)
        tau = (t_s - self.gust_start_s) / safe
        on = (length > 0.0) & (tau >= 0.0) & (tau <= 1.0)
        shape = jnp.where(on, 0.5 * (1.0 - jnp.cos(2.0 * jnp.pi * tau)), 0.0)
        return self.wind_fps + self.gust_fps * shape

    def aircraft_rate_rps(self, t_s):
        """Aircraft pitch rate at ``t_s`` (s, t-RC axis), rad/s: linear in the ``ac_rate_*``
        table (deg/s), 0 outside it.

        Arguments:
            t_s: time(s), s t-RC, any shape.

        Returns:
            Pitch rate q, rad/s (nose up +), the shape of ``t_s``.
        """
        q = jnp.interp(t_s, self.ac_rate_t_rc_s, self.ac_rate_dps, left=0.0, right=0.0)
        return jnp.radians(q)

    def aircraft_rates_rps(self, t_s):
        """Aircraft body rates (p, q, r) at ``t_s``, rad/s, aircraft body axes (x forward along
        the deck, y right, z down): the pitch rate of :meth:`aircraft_rate_rps` and the roll
        and yaw rates of the ``ac_roll_rate_*`` / ``ac_yaw_rate_*`` tables (0 outside them).
        The 6-DOF model turns the deck with them; the planar one reads q only.

        Arguments:
            t_s: time, s (t-RC axis), shape ().

        Returns:
            (3,) array (p, q, r), rad/s.
        """
        p = jnp.interp(t_s, self.ac_roll_rate_t_rc_s, self.ac_roll_rate_dps, left=0.0, right=0.0)
        r = jnp.interp(t_s, self.ac_yaw_rate_t_rc_s, self.ac_yaw_rate_dps, left=0.0, right=0.0)
        return jnp.stack([jnp.radians(p), self.aircraft_rate_rps(t_s), jnp.radians(r)])


def standard_density_table(alt_lo_ft=0.0, alt_hi_ft=60000.0, step_ft=250.0):
    """US 1976 standard-atmosphere density on a regular altitude grid.

    Arguments:
        alt_lo_ft: first altitude, ft.
        alt_hi_ft: last altitude, ft.
        step_ft: grid spacing, ft.

    Returns:
        (alt_ft, rho_slug_per_ft3): numpy arrays of shape (n,), ft and slug/ft^3.
    """
    alt = np.arange(alt_lo_ft, alt_hi_ft + step_ft, step_ft)
    rho = np.asarray(atmosphere.density_slug_per_ft3(jnp.asarray(alt)))
    return alt, rho


def conditions_from_table1(
    ref: dict,
    test_id: str,
    *,
    density_table=None,
    aircraft_rate=None,
    bag_strip_s: float = -2.5,
) -> Conditions:
    """Conditions for a reference test (Table 1 row) with optional day-of-flight tables.

    Arguments:
        ref: the reference dict (:func:`load_reference`).
        test_id: a key of ``ref["tests"]`` (e.g. "CDT39").
        density_table, aircraft_rate, bag_strip_s: as :func:`make_conditions`.

    Returns:
        The :class:`Conditions` of the test's Table 1 values and configuration.

    Raises:
        DataError: ``test_id`` is not a test of ``ref``, or its configuration is unknown
            (:func:`make_conditions`).
    """
    if test_id not in ref["tests"]:
        raise DataError(
            "cpas_reference.json", f"tests.{test_id}", "unknown test id", ", ".join(ref["tests"])
        )
    t = ref["tests"][test_id]
    return make_conditions(
        ref,
        altitude_ft=t["altitude_ft"],
        velocity_fps=t["velocity_fps"],
        ramp_angle_deg=t["ramp_angle_deg"],
        mated_mass_lbm=t["mated_mass_lbm"],
        mated_iyy_lbm_in2=t["mated_iyy_lbm_in2"],
        configuration=t["configuration"],
        density_table=density_table,
        aircraft_rate=aircraft_rate,
        bag_strip_s=bag_strip_s,
    )


def mean_aircraft_rate(ref: dict, altitude_ft: float, first_motion_s: float, factor: float = 1.0):
    """Prediction profile (REF aircraft.pitch_rate): mean profile x factor, anchored at first
    motion.

    Returned on the t-RC axis of a flight whose first motion is at ``first_motion_s``.

    Arguments:
        ref: the reference dict (:func:`load_reference`).
        altitude_ft: the flight's altitude, ft: above 30000 ft the 35 kft first-motion anchor of
            the profile, else the 25 kft one.
        first_motion_s: the flight's first motion, s t-RC (the profile's anchor is moved there).
        factor: scale of the profile's rates (default 1).

    Returns:
        (t_rc_s, q_dps): numpy arrays (n,), s t-RC and deg/s: a 0 knot 1e-6 s before first
        motion, the profile's value at first motion, then the profile's knots after it.
    """
    prof = ref["aircraft"]["mean_pitch_rate_profile"]
    anchor = prof["first_motion_anchor_t_rc_s"]["35kft" if altitude_ft > 30000.0 else "25kft"]
    t = np.asarray(prof["t_rc_s"], dtype=float) - anchor + first_motion_s
    q = np.asarray(prof["q_dps"], dtype=float) * factor
    q_fm = np.interp(first_motion_s, t, q)
    keep = t > first_motion_s
    t = np.concatenate([[first_motion_s - 1e-6, first_motion_s], t[keep]])
    q = np.concatenate([[0.0, q_fm], q[keep]])
    return t, q


#: Fixed table lengths of Conditions (day-of-flight density, aircraft pitch rate): every flight's
#: conditions then have the same shapes, so one compiled simulator serves all flights of a
#: configuration (tables of the shipped flights: 10 density rows, 61-74 rate knots).
DENSITY_ROWS = 256
RATE_ROWS = 128


def _zero_rate_table():
    """A rate table of :data:`RATE_ROWS` knots that is zero everywhere: (times s, rates deg/s)."""
    return jnp.arange(RATE_ROWS, dtype=float) * 1e-6, jnp.zeros(RATE_ROWS)


def with_aircraft_rates(cond: Conditions, roll_rate=None, yaw_rate=None) -> Conditions:
    """``cond`` with the aircraft's roll and / or yaw rate tables replaced (6-DOF only; the
    planar model refuses a non-zero one: :func:`check_planar`).

    Arguments:
        cond: the conditions.
        roll_rate: (times s t-RC, roll rates p deg/s) arrays of equal length (at least one
            knot, times strictly increasing), + right wing going down; None keeps the table.
        yaw_rate: (times s t-RC, yaw rates r deg/s), + nose going right; None keeps it.

    Returns:
        The new :class:`Conditions` (shorter tables padded to :data:`RATE_ROWS` knots, so that
        one compiled simulator serves them all; 0 outside the table).

    Raises:
        ValueError: a table that is not two equal-length 1-D arrays, is empty, has non-finite
            values or times not strictly increasing, naming it.
    """
    out = cond
    for name, table in (("roll", roll_rate), ("yaw", yaw_rate)):
        if table is None:
            continue
        try:
            t, v = (np.asarray(x, dtype=float) for x in table)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"aircraft {name} rate: expected (times s, rates deg/s), {exc}"
            ) from exc
        if t.ndim != 1 or t.shape != v.shape or t.size < 1:
            raise ValueError(
                f"aircraft {name} rate: times and rates must be 1-D of equal length >= 1, got "
                f"shapes {t.shape} and {v.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ValueError(f"aircraft {name} rate: the table must be finite")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError(f"aircraft {name} rate: times must be strictly increasing")
        t, v = _pad_table(t, v, RATE_ROWS, 1e-6, 0.0)
        out = eqx.tree_at(
            lambda c, n=name: (getattr(c, f"ac_{n}_rate_t_rc_s"), getattr(c, f"ac_{n}_rate_dps")),
            out,
            (jnp.asarray(t, dtype=float), jnp.asarray(v, dtype=float)),
        )
    return out


def _pad_table(x, y, rows: int, dx: float, fill):
    """Extend a table to ``rows`` knots past its end (x + k dx; y = last value, or ``fill``):
    interpolation inside the table is unchanged; past its end it differs only within the padding
    span (rows x dx: 256 ft of density held constant; 1e-4 s for the rate table, whose value
    outside is 0 anyway). Longer tables are returned as they are."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    n = x.size
    if n >= rows:
        return x, y
    k = np.arange(1, rows - n + 1)
    y_pad = np.full(k.size, y[-1] if fill is None else fill)
    return np.concatenate([x, x[-1] + dx * k]), np.concatenate([y, y_pad])


def make_conditions(
    ref: dict,
    *,
    altitude_ft,
    velocity_fps,
    ramp_angle_deg,
    mated_mass_lbm,
    mated_iyy_lbm_in2,
    configuration="standard",
    density_table=None,
    aircraft_rate=None,
    bag_strip_s=-2.5,
) -> Conditions:
    """Conditions of a flight from its Table 1 values and its day-of-flight tables.

    Tables are padded to :data:`DENSITY_ROWS` / :data:`RATE_ROWS` knots (one compiled simulator
    serves every flight); the logic window comes from the reference file's ``separation_logic``;
    no CPSS CG offset; the separation command frame is left to the logic (NaN).

    Arguments:
        ref: the reference dict (:func:`load_reference`).
        altitude_ft: altitude, ft.
        velocity_fps: velocity, ft/s.
        ramp_angle_deg: ramp angle, deg.
        mated_mass_lbm: mated mass, lbm.
        mated_iyy_lbm_in2: mated pitch inertia Iyy, lbm in^2.
        configuration: one of :data:`CONFIGURATIONS`.
        density_table: (altitudes ft, densities slug/ft^3) arrays; default
            :func:`standard_density_table`.
        aircraft_rate: (times s t-RC, pitch rates deg/s) arrays; default
            :func:`mean_aircraft_rate` with first motion 0.3 s after ``bag_strip_s``.
        bag_strip_s: bag strip (inflation start), s t-RC.

    Returns:
        The :class:`Conditions` (float jnp arrays; no wind, no lateral offsets, no aircraft
        roll or roll / yaw rates).

    Raises:
        DataError: an unknown ``configuration``.
    """
    if configuration not in CONFIGURATIONS:
        raise DataError(
            "conditions",
            "configuration",
            f"{configuration!r} is not known",
            " or ".join(CONFIGURATIONS),
        )
    if density_table is None:
        alt, rho = standard_density_table()
    else:
        alt, rho = (np.asarray(x, dtype=float) for x in density_table)
    if aircraft_rate is None:
        t_rate, q_rate = mean_aircraft_rate(ref, float(altitude_ft), bag_strip_s + 0.3)
    else:
        t_rate, q_rate = (np.asarray(x, dtype=float) for x in aircraft_rate)
    alt, rho = _pad_table(alt, rho, DENSITY_ROWS, 1.0, None)
    t_rate, q_rate = _pad_table(t_rate, q_rate, RATE_ROWS, 1e-6, 0.0)
    f = lambda x: jnp.asarray(x, dtype=float)  # noqa: E731
    logic = ref["separation_logic"]
    return Conditions(
        altitude_ft=f(altitude_ft),
        velocity_fps=f(velocity_fps),
        ramp_angle_deg=f(ramp_angle_deg),
        mated_mass_lbm=f(mated_mass_lbm),
        mated_iyy_lbm_in2=f(mated_iyy_lbm_in2),
        density_alt_ft=f(alt),
        density_slug_per_ft3=f(rho),
        ac_rate_t_rc_s=f(t_rate),
        ac_rate_dps=f(q_rate),
        bag_strip_s=f(bag_strip_s),
        cpss_cg_offset_ft=f(np.zeros(2)),
        pitch_box_deg=f(logic["pitch_box_deg"]),
        rate_box_dps=f(logic["pitch_rate_box_dps"]),
        window_s=f([logic["window_open_t_rc_s"], logic["window_close_t_rc_s"]]),
        separation_lag_s=f(logic["separation_lag_s"]),
        command_frame=f(np.nan),
        wind_fps=f(np.zeros(3)),
        gust_fps=f(np.zeros(3)),
        gust_start_s=f(0.0),
        gust_length_s=f(0.0),
        cpss_cg_y_ft=f(0.0),
        attach_y_ft=f(0.0),
        configuration=configuration,
    )


#: The wind fields of :class:`Conditions` (:func:`with_wind`).
WIND_FIELDS = ("wind_fps", "gust_fps", "gust_start_s", "gust_length_s")


def with_wind(
    cond: Conditions, wind_fps=None, gust_fps=None, gust_start_s=None, gust_length_s=None
) -> Conditions:
    """``cond`` with the wind fields given replaced (float arrays; None keeps the field).

    Arguments:
        cond: the conditions.
        wind_fps: (3,) steady wind, ft/s, carried-frame axes (:attr:`Conditions.wind_fps`).
        gust_fps: (3,) 1-cosine gust peak, ft/s.
        gust_start_s: gust start, s t-RC.
        gust_length_s: gust duration, s (>= 0).

    Returns:
        The new :class:`Conditions` (``cond`` itself where every argument is None).

    Raises:
        ValueError: a vector that is not of shape (3,), a non-finite value or a negative gust
            length, naming the field.
    """
    given = dict(
        wind_fps=wind_fps, gust_fps=gust_fps, gust_start_s=gust_start_s, gust_length_s=gust_length_s
    )
    out = cond
    for name, v in given.items():
        if v is None:
            continue
        a = np.asarray(v, dtype=float)
        shape = (3,) if name in ("wind_fps", "gust_fps") else ()
        if a.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite, got {a.tolist()}")
        if name == "gust_length_s" and a < 0:
            raise ValueError(f"gust_length_s must be >= 0 s, got {float(a)}")
        out = eqx.tree_at(lambda c, n=name: getattr(c, n), out, jnp.asarray(a))
    return out


def check_planar(cond: Conditions) -> None:
    """What the planar model cannot represent, refused: ValueError naming the field if ``cond``
    (concrete values) has a lateral (y) steady wind or gust, a lateral CPSS CG shift, a lateral
    line-attach offset, an aircraft roll or a non-zero aircraft roll or yaw rate table (the
    planar model takes the wind's x and z components and the aircraft's pitch rate, and ignores
    the lateral fields; the 6-DOF model takes them all).

    Arguments:
        cond: the conditions to check (concrete, not traced, values).

    Raises:
        ValueError: one of those fields is non-zero, naming it.
    """
    for name in ("wind_fps", "gust_fps"):
        v = np.asarray(getattr(cond, name), dtype=float)
        if np.any(v[..., 1] != 0.0):
            raise ValueError(
                f"{name}[1] (lateral wind, ft/s) is {v[..., 1].tolist()}: the planar model (dof=3) "
                "takes the x and z components only; use dof=6 for a lateral wind"
            )
    for name, what in (
        ("cpss_cg_y_ft", "lateral offset, ft"),
        ("attach_y_ft", "lateral offset, ft"),
        ("aircraft_roll_deg", "aircraft roll at release, deg"),
        ("ac_roll_rate_dps", "aircraft roll rate table, deg/s"),
        ("ac_yaw_rate_dps", "aircraft yaw rate table, deg/s"),
    ):
        v = np.asarray(getattr(cond, name), dtype=float)
        if np.any(v != 0.0):
            raise ValueError(
                f"{name} ({what}) is {v.tolist()}: the planar model (dof=3) cannot "
                "represent it; use dof=6"
            )


def nominal_params(ref: dict, altitude_ft: float, test_id: str | None = None, bag_strip_s=-2.5):
    """Reference nominal parameters: inflation nominals by altitude band, Table 2 aero if known.

    Arguments:
        ref: the reference dict (:func:`load_reference`).
        altitude_ft: the flight's altitude, ft: above 30000 ft the 35 kft inflation nominals
            (``extraction_parachute.nominal_35kft``), else the 25 kft ones.
        test_id: a test of ``ref["tests"]`` whose Table 2 aero values are taken; None or an
            unknown id: the mean over the reference's tests.
        bag_strip_s: the inflation start ``t_inflation_s``, s t-RC (default -2.5).

    Returns:
        The :class:`Params` (float jnp scalars).
    """
    ch = ref["extraction_parachute"]["nominal_35kft" if altitude_ft > 30000.0 else "nominal_25kft"]
    t2 = ref["tests"].get(test_id) if test_id else None
    if t2 is None:  # mean of Table 2 when the test is not one of the seven
        rows = list(ref["tests"].values())
        mean = lambda k: float(np.mean([r[k] for r in rows]))  # noqa: E731
        aero = {k: mean(k) for k in rows[0] if k.startswith("table2_")}
    else:
        aero = {k: t2[k] for k in t2 if k.startswith("table2_")}
    f = lambda x: jnp.asarray(x, dtype=float)  # noqa: E731
    return Params(
        cds_ft2=f(ch["cds_ft2"]),
        n_fill=f(ch["n_fill_constant_nd"]),
        expopen=f(ch["expopen_nd"]),
        ck=f(ch["ck_nd"]),
        t_inflation_s=f(bag_strip_s),
        cmq_wake=f(aero["table2_mated_cmq_wake_nd"]),
        cmq=f(aero["table2_mated_cmq_nd"]),
        wake_distance_in=f(aero["table2_wake_distance_in"]),
        kcm_ptv=f(aero["table2_kcm_ptv_nd"]),
    )


@dataclass(frozen=True)
class MassSplit:
    """Mated / PTV / CPSS mass properties in slug, slug ft^2 and body-frame ft."""

    mated_mass_slug: Any
    mated_iyy_slug_ft2: Any
    mated_cg_ft: Any
    ptv_mass_slug: Any
    ptv_iyy_slug_ft2: Any
    ptv_cg_ft: Any
    cpss_mass_slug: Any
    cpss_iyy_slug_ft2: Any
    cpss_cg_ft: Any


def mass_split(system: System, cond: Conditions) -> MassSplit:
    """MODEL.md Sec. 2: PTV fixed; CPSS = Table 1 - PTV; CPSS Iyy by the parallel-axis rule.

    Arguments:
        system: the reference-file constants (PTV mass, Iyy and CG, nominal CPSS CG).
        cond: the flight's conditions (Table 1 mated mass and Iyy, ``cpss_cg_offset_ft``; the
            lateral ``cpss_cg_y_ft`` is not taken here).

    Returns:
        The :class:`MassSplit`: masses slug, pitch inertias about each body's own CG slug ft^2,
        CGs body-frame [x, z] ft from the CPSS origin (the mated CG the mass-weighted mean).
    """
    m = cond.mated_mass_lbm / LBM_PER_SLUG
    iyy = cond.mated_iyy_lbm_in2 / LBM_PER_SLUG / IN_PER_FT**2
    m_p = system.ptv_mass_slug
    m_c = m - m_p
    cpss_cg = system.cpss_cg_ft + cond.cpss_cg_offset_ft
    cg = (m_p * system.ptv_cg_ft + m_c * cpss_cg) / m
    d_p = system.ptv_cg_ft - cg
    d_c = cpss_cg - cg
    iyy_c = iyy - system.ptv_iyy_slug_ft2 - m_p * jnp.sum(d_p**2) - m_c * jnp.sum(d_c**2)
    return MassSplit(
        m, iyy, cg, m_p, system.ptv_iyy_slug_ft2, system.ptv_cg_ft, m_c, iyy_c, cpss_cg
    )

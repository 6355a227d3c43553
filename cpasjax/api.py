"""Job-level entry points: flights -> conditions/parameters -> simulation."""

from __future__ import annotations

import functools
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .config import (
    Conditions,
    Params,
    System,
    check_planar,
    load_reference,
    make_conditions,
    nominal_params,
    with_aircraft_rates,
    with_wind,
)
from .io.flight import Flight, load_flight
from .model.effects import Effects
from .model.simulate import SimOptions, Simulator, Solution


@functools.lru_cache(maxsize=1)
def reference() -> dict:
    """The package's reference configuration (:func:`cpasjax.config.load_reference`), read once and
    cached: every call returns the same dict.

    Returns:
        dict: the parsed cpas_reference.json (the same object on every call: do not modify it).
    """
    return load_reference()


@functools.lru_cache(maxsize=1)
def system() -> System:
    """The :class:`System` of :func:`reference`, built once and cached.

    Returns:
        :class:`System`: the reference-file constants in state-equation units (the same object
        on every call).
    """
    return System.from_reference(reference())


def as_flight(flight: Flight | str | Path) -> Flight:
    """``flight`` itself if it is a :class:`Flight`, else the flight folder at that path read by
    :func:`cpasjax.io.flight.load_flight` (which raises FileNotFoundError, NotADirectoryError or
    DataError).

    Arguments:
        flight: a :class:`Flight`, or the path (str or Path) of a flight folder.

    Returns:
        The :class:`Flight` (``flight`` itself, not a copy, when it is one).

    Raises:
        FileNotFoundError: the path does not exist.
        NotADirectoryError: the path is not a folder.
        DataError: the folder cannot be listed, or the first problem in its files.
    """
    return flight if isinstance(flight, Flight) else load_flight(flight)


def conditions_from_flight(flight: Flight | str | Path, dof: int = 3) -> Conditions:
    """Table 1 conditions, day-of-flight density and measured aircraft pitch rate of a flight
    (and, for the 6-DOF model, its measured aircraft roll and yaw rates where meta.json gives
    them).

    Arguments:
        flight: a :class:`Flight` or its folder.
        dof: 3 (the planar model: the aircraft's roll and yaw rates, out of its plane, are left
            out) or 6 (:func:`cpasjax.config.with_aircraft_rates` with meta.json's
            ``aircraft_roll_rate`` / ``aircraft_yaw_rate``).

    Returns:
        The flight's :class:`Conditions`.

    Raises:
        FileNotFoundError, NotADirectoryError, DataError: as :func:`as_flight`.
        ValueError: ``dof`` is not 3 or 6.
    """
    if dof not in (3, 6):
        raise ValueError(f"dof must be 3 (planar) or 6, got {dof!r}")
    fl = as_flight(flight)
    t1 = fl.table1
    cond = make_conditions(
        reference(),
        altitude_ft=t1.altitude_ft,
        velocity_fps=t1.velocity_fps,
        ramp_angle_deg=t1.ramp_angle_deg,
        mated_mass_lbm=t1.mated_mass_lbm,
        mated_iyy_lbm_in2=t1.mated_iyy_lbm_in2,
        configuration=fl.configuration,
        density_table=None if fl.density_table is None else tuple(fl.density_table),
        aircraft_rate=tuple(fl.aircraft_pitch_rate),
        bag_strip_s=fl.events["bag_strip_s"],
    )
    if dof == 6:
        roll, yaw = fl.aircraft_roll_rate, fl.aircraft_yaw_rate
        cond = with_aircraft_rates(
            cond, None if roll is None else tuple(roll), None if yaw is None else tuple(yaw)
        )
    return cond


def nominal_params_for(flight: Flight | str | Path) -> Params:
    """Reference nominals: inflation by altitude band, paper Table 2 aero for the seven tests,
    inflation start at the observed bag strip.

    Arguments:
        flight: a :class:`Flight` or its folder.

    Returns:
        The :class:`Params` of :func:`cpasjax.config.nominal_params` for the flight's Table 1
        altitude, test id (the mean of Table 2 for a test that is not one of the seven) and
        meta.json ``bag_strip_s`` (``t_inflation_s``, s t-RC).

    Raises:
        FileNotFoundError, NotADirectoryError, DataError: as :func:`as_flight`.
    """
    fl = as_flight(flight)
    return nominal_params(reference(), fl.table1.altitude_ft, fl.test_id, fl.events["bag_strip_s"])


def variant_system(
    base: System | None = None,
    *,
    line_nodes_factor: int = 1,
    contact_stiffness_factor: float = 1.0,
    contact_damping_factor: float = 1.0,
) -> System:
    """A model that differs from the declared one the way reality does (for synthetic flights
    made with a model finer than the fitting one): every line with ``line_nodes_factor`` x its
    lumped masses (same total mass and whole-line stiffness), ramp contact stiffness and
    damping scaled by the given factors.

    Arguments:
        base: the :class:`System` to vary; None (default): :func:`system`.
        line_nodes_factor: integer >= 1 multiplying the number of lumped masses (``n_lumped``) of
            the extraction, Kevlar reposition and backstop sling lines; 1 leaves them.
        contact_stiffness_factor: > 0, multiplies the ramp contact stiffness
            (``contact_k_lbf_per_ft``).
        contact_damping_factor: > 0, multiplies the ramp contact damping
            (``contact_c_lbf_s_per_ft``).

    Returns:
        A new :class:`System` (``base`` is not modified).

    Raises:
        ValueError: ``line_nodes_factor`` is not an integer >= 1, or a contact factor is <= 0.
    """
    import dataclasses

    s = system() if base is None else base
    if line_nodes_factor < 1 or int(line_nodes_factor) != line_nodes_factor:
        raise ValueError(f"line_nodes_factor must be an integer >= 1, got {line_nodes_factor!r}")
    if contact_stiffness_factor <= 0 or contact_damping_factor <= 0:
        raise ValueError("contact factors must be > 0")

    def finer(ln):
        return dataclasses.replace(ln, n_lumped=int(ln.n_lumped * line_nodes_factor))

    return dataclasses.replace(
        s,
        extraction_line=finer(s.extraction_line),
        kevlar_line=finer(s.kevlar_line),
        sling_line=finer(s.sling_line),
        contact_k_lbf_per_ft=s.contact_k_lbf_per_ft * contact_stiffness_factor,
        contact_c_lbf_s_per_ft=s.contact_c_lbf_s_per_ft * contact_damping_factor,
    )


@functools.lru_cache(maxsize=32)
def make_simulator(configuration: str = "standard", options: SimOptions | None = None) -> Simulator:
    """One shared simulator (and so one compiled function) per configuration and options.

    Arguments:
        configuration: "standard" or "backstop_reposition" (:data:`~cpasjax.config.CONFIGURATIONS`).
        options: the :class:`SimOptions`; None (default): ``SimOptions()``.

    Returns:
        The :class:`Simulator` on :func:`system` (cached, up to 32 distinct argument pairs: equal
        arguments return the same object).
    """
    return Simulator(system(), configuration, options or SimOptions())


LINE_MODELS = ("auto", "lumped", "massless")
"""The ``--line`` choices of every command: auto = :func:`default_line`."""


def default_line(configuration: str | None = None) -> str:
    """The line model of ``--line auto`` (every command, and the Python API's "auto"): the
    declared lumped-mass lines on every configuration.

    The massless single-link line (``--line massless``, the paper's simple model) is 2-3x
    cheaper to fit on standard flights but biased: on synthetic flights made with the declared
    model it lands many of its own sigmas from the truth (Mated_cmq -14 %, D +6 %, KCm_ptv -2 %;
    README "Coverage"), and on backstop_reposition flights its forward sensitivities are
    unstable (they grow like exp(16 t) after the confluence release on CDT310, at any
    tolerance).

    Arguments:
        configuration: the flight's configuration (accepted for the interface; every
            configuration gets the same line model).

    Returns:
        "lumped".
    """
    return "lumped"


def resolve_line(line: str, configuration: str | None = None) -> str:
    """``line`` with "auto" replaced by :func:`default_line` (ValueError for an unknown one).

    Arguments:
        line: one of :data:`LINE_MODELS` ("auto", "lumped", "massless").
        configuration: passed to :func:`default_line` for "auto".

    Returns:
        "lumped" or "massless".

    Raises:
        ValueError: ``line`` is not one of :data:`LINE_MODELS`.
    """
    if line not in LINE_MODELS:
        raise ValueError(f"line model {line!r}: expected one of {', '.join(LINE_MODELS)}")
    return default_line(configuration) if line == "auto" else line


def sim_options(line: str = "auto", **kw) -> SimOptions:
    """Simulator options for a line model ("auto": :func:`default_line`).

    Arguments:
        line: one of :data:`LINE_MODELS`.
        kw: forwarded to :class:`SimOptions` (any of its fields); ``max_steps`` defaults to
            65536 for the lumped line and 16384 for the massless one.

    Returns:
        The :class:`SimOptions`.

    Raises:
        ValueError: an unknown ``line`` (:func:`resolve_line`), or a ``dof`` other than 3 or 6
            (:class:`SimOptions`).
    """
    line = resolve_line(line)
    kw.setdefault("max_steps", 65536 if line == "lumped" else 16384)
    return SimOptions(line=line, **kw)


def default_grid(t_start_s: float = -3.5, t_end_s: float = 7.0, rate_hz: float = 100.0):
    """Uniform time grid at ``rate_hz`` (Hz) from ``t_start_s`` to ``t_end_s`` (s, t-RC).

    Arguments:
        t_start_s: first time, s t-RC (default -3.5).
        t_end_s: last time, s t-RC (default 7.0).
        rate_hz: sample rate, Hz (default 100, the BET's).

    Returns:
        numpy array (n,), both ends included: n = round((t_end_s - t_start_s) x rate_hz) + 1,
        times rounded to 1e-6 s.
    """
    n = int(round((t_end_s - t_start_s) * rate_hz)) + 1
    return np.round(t_start_s + np.arange(n) / rate_hz, 6)


def pad_grid(ts, bucket: int = 256):
    """Pad an increasing time grid to a multiple of ``bucket`` samples (same spacing after the
    end), so flights of different lengths share one compiled simulator; returns (padded, n).

    Arguments:
        ts: (n,) increasing times, s (array-like).
        bucket: the padded length is the smallest multiple of ``bucket`` >= n (default 256).

    Returns:
        (padded, n): ``padded`` a float numpy array (m,), ``ts`` followed by m - n times at the
        spacing of its last interval (0.01 s when n = 1); ``n`` the number of real samples
        (``ts`` unchanged where n is already a multiple).
    """
    ts = np.asarray(ts, dtype=float)
    n = len(ts)
    m = -(-n // bucket) * bucket
    if m == n:
        return ts, n
    dt = ts[-1] - ts[-2] if n > 1 else 0.01
    return np.concatenate([ts, ts[-1] + dt * np.arange(1, m - n + 1)]), n


def simulate(
    flight: Flight | str | Path,
    params: Params | None = None,
    *,
    line: str = "auto",
    options: SimOptions | None = None,
    loads: bool = False,
    effects: Effects | None = None,
    dof: int = 3,
    wind_fps=None,
    gust_fps=None,
    gust_start_s=None,
    gust_length_s=None,
    aircraft_roll_deg: float = 0.0,
    aircraft_roll_rate=None,
    aircraft_yaw_rate=None,
) -> Solution:
    """Simulate a flight's conditions on its BET time base (and loads.csv base if ``loads``).

    The conditions are :func:`conditions_from_flight`'s with the wind, aircraft roll and rates
    given here; the time grids are padded (:func:`pad_grid`) so that flights share one compiled
    simulator (:func:`make_simulator`), and the padding is trimmed off the result.

    Arguments:
        flight: a :class:`Flight` or its folder.
        params: the parameters; None (default): :func:`nominal_params_for` the flight.
        line: "auto" (:func:`default_line`), "lumped" or "massless".
        options: a :class:`SimOptions` that overrides ``line`` and ``dof``; None (default):
            :func:`sim_options` of ``line`` and ``dof``.
        loads: also compute the line loads on the loads.csv time base (where the flight has a
            loads.csv).
        effects: model effects beyond the declared model switched on (default None: none; the
            planar model only).
        dof: 3 the planar model, 6 the 6-DOF one (its channels add roll_deg, yaw_deg, p_dps,
            r_dps, ay_g, vy_fps, y_ft, beta_deg and alpha_total_deg; no effects yet).
        wind_fps: (3,) steady air-mass velocity over the ground, ft/s, carried-frame x forward,
            y right, z down (:attr:`~cpasjax.config.Conditions.wind_fps`); None (default): no
            wind. The planar model takes x and z only.
        gust_fps: (3,) peak of a 1-cosine gust, ft/s, same axes; None: no gust.
        gust_start_s: start of the gust, s t-RC.
        gust_length_s: duration of the gust, s (>= 0).
        aircraft_roll_deg: the aircraft's roll at release, deg, + right wing down (6-DOF only;
            :attr:`~cpasjax.config.Conditions.aircraft_roll_deg`); 0 (default): level.
        aircraft_roll_rate: (times s t-RC, rates deg/s) table of the aircraft's body roll rate
            (+ right wing going down), which turns the deck (6-DOF only); None (default):
            meta.json's ``aircraft_roll_rate`` in 6-DOF where given, else zero
            (:func:`cpasjax.config.with_aircraft_rates`).
        aircraft_yaw_rate: the same for the yaw rate (+ nose right; meta.json's
            ``aircraft_yaw_rate``).

    Returns:
        The :class:`Solution` on the flight's bet.csv times (and, with ``loads`` on a flight
        with a loads.csv, its loads on the loads.csv times).

    Raises:
        FileNotFoundError, NotADirectoryError, DataError: as :func:`as_flight`.
        ValueError: a lateral (y) wind or gust, an aircraft roll or roll / yaw rate with the
            planar model, or a malformed wind value or rate table
            (:func:`cpasjax.config.with_wind`, :func:`~cpasjax.config.with_aircraft_rates`),
            naming the field; an unknown ``line``; a ``dof`` other than 3 or 6; ``effects``
            with the 6-DOF model.
    """
    fl = as_flight(flight)
    opt = options or sim_options(resolve_line(line, fl.configuration), dof=dof)
    cond = conditions_from_flight(fl, dof=opt.dof)
    cond = with_wind(cond, wind_fps, gust_fps, gust_start_s, gust_length_s)
    cond = with_aircraft_rates(cond, aircraft_roll_rate, aircraft_yaw_rate)
    if aircraft_roll_deg:
        roll = jnp.asarray(float(aircraft_roll_deg))
        cond = eqx.tree_at(lambda c: c.aircraft_roll_deg, cond, roll)
    if opt.dof == 3:
        check_planar(cond)
    params = nominal_params_for(fl) if params is None else params
    sim = make_simulator(fl.configuration, opt)
    ts, n = pad_grid(fl.bet.time_s, 1024)
    loads_ts, n_loads = (None, None)
    if loads and fl.loads is not None:
        loads_ts, n_loads = pad_grid(fl.loads.time_s, 4096)
    return sim(params, cond, ts, loads_ts, effects=effects).trim(n, n_loads)

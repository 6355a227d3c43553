"""The dispersion file: variables, distributions, correlations, ranges by altitude."""

from __future__ import annotations

import dataclasses
import math
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from jax.scipy.special import ndtr, ndtri

from ..config import PARAM_UNITS
from ..errors import DataError
from ..io.inputs import loads_json, param_bounds, read_json_file, short
from .common import ANCHORS, DEFAULT_DISPERSIONS, FORMAT, MODES, OTHER_BOUNDS, VARIABLES

# ---------------------------------------------------------------------------------------------
# Dispersion file
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Variable:
    """One dispersed variable: its ``distribution`` turns a U(0, 1) draw into the drawn value d
    (uniform on [low, high]; normal(mean, sigma); normal(mean, sigma) truncated to [low, high]),
    its ``mode`` turns d into the input (absolute: d; scale: nominal x d; offset: nominal + d).
    ``low`` / ``high``: the uniform / truncation range; for an untruncated normal the extreme
    values a float64 uniform can give (mean -+ 8.2 sigma), so the bounds check covers every
    draw."""

    name: str
    mode: str
    low: float
    high: float
    distribution: str = "uniform"
    mean: float = math.nan
    sigma: float = math.nan

    def drawn(self, u: np.ndarray) -> np.ndarray:
        """The drawn value d of uniforms ``u`` (inverse CDF: monotone in u).

        uniform: low + (high - low) u; normal: mean + sigma z(u); truncated normal: the normal's
        inverse CDF over the probability range of [low, high] (clipped to it). For the normal
        ones ``u`` is first clipped to [:data:`U_MIN`, 1 - :data:`U_MIN`].

        Arguments:
            u: U(0, 1) draws, any shape.

        Returns:
            numpy float array of the shape of ``u``: d in the unit of the specification's range /
            mean / sigma (the variable's unit for the absolute and offset modes, a factor for
            scale).
        """
        u = np.asarray(u, dtype=float)
        if self.distribution == "uniform":
            return self.low + (self.high - self.low) * u

        uu = np.clip(u, U_MIN, 1.0 - U_MIN)
        if self.distribution == "normal":
            return self.mean + self.sigma * np.asarray(ndtri(uu))
        a = float(ndtr((self.low - self.mean) / self.sigma))
        b = float(ndtr((self.high - self.mean) / self.sigma))
        z = np.asarray(ndtri(np.clip(a + (b - a) * uu, U_MIN, 1.0 - U_MIN)))
        return np.clip(self.mean + self.sigma * z, self.low, self.high)

    def value(self, u: np.ndarray, nominal: float) -> np.ndarray:
        """The input values of uniforms ``u``: the drawn values d (:meth:`drawn`) through ``mode``.

        absolute: d; scale: nominal x d; offset: nominal + d.

        Arguments:
            u: U(0, 1) draws, any shape.
            nominal: the variable's nominal value, in its unit.

        Returns:
            Values in the variable's unit, of the shape of ``u``.
        """
        d = self.drawn(u)
        if self.mode == "scale":
            return nominal * d
        if self.mode == "offset":
            return nominal + d
        return d

    def to_dict(self) -> dict:
        """The specification as a dict: mode, distribution, range [low, high] (and mean, sigma for a
        normal).

        Returns:
            dict with ``mode``, ``distribution`` and ``range`` ([low, high]; for an untruncated
            normal mean -+ :data:`Z_MAX` sigma), plus ``mean`` and ``sigma`` for the normal ones.
        """
        out = {"mode": self.mode, "distribution": self.distribution, "range": [self.low, self.high]}
        if self.distribution != "uniform":
            out |= {"mean": self.mean, "sigma": self.sigma}
        return out


#: Smallest uniform the inverse normal CDF is given (2^-53: the spacing of float64 below 1).
U_MIN = 2.0**-53
#: |z| of the inverse normal CDF at U_MIN: an untruncated normal's draws lie within mean -+ this.
Z_MAX = 8.2095361516013874
DISTRIBUTIONS = ("uniform", "normal", "truncated_normal")


@dataclasses.dataclass(frozen=True)
class Dispersions:
    """A dispersion file resolved for one flight altitude."""

    source: str
    variables: tuple[Variable, ...]
    anchor: str
    document: dict
    correlation: np.ndarray | None = None
    """Correlation matrix of the variables' normal scores (Gaussian copula; None:
    independent), in the order of ``variables``."""

    @property
    def names(self) -> tuple[str, ...]:
        """The dispersed variables' names, in the order of ``variables``."""
        return tuple(v.name for v in self.variables)


def default_dispersions_text() -> str:
    """Text of the package's default dispersion file (:data:`DEFAULT_DISPERSIONS`).

    Returns:
        The file's text (JSON, format :data:`FORMAT`), str.
    """
    return resources.files("cpasjax").joinpath(DEFAULT_DISPERSIONS).read_text()


def load_dispersions(path: str | Path | None, altitude_ft: float) -> Dispersions:
    """Read and validate a dispersion file (default: the package's), ranges for ``altitude_ft``
    (the values' bounds are checked by :func:`check_dispersion_bounds` once the nominals are
    known).

    Arguments:
        path: dispersion JSON file; None: the package's :data:`DEFAULT_DISPERSIONS`.
        altitude_ft: flight altitude, ft (picks each ``by_altitude`` band).

    Returns:
        :class:`Dispersions` (:func:`parse_dispersions`), its ``source`` the file name
        (``"cpasjax/data/dispersions_default.json"`` for the package's).

    Raises:
        DataError: the file cannot be read or is not JSON
            (:func:`cpasjax.io.inputs.read_json_file`), or a problem :func:`parse_dispersions`
            finds.
    """
    if path is None:
        name = "cpasjax/" + DEFAULT_DISPERSIONS
        doc = loads_json(default_dispersions_text(), name, "a dispersion JSON file")
    else:
        name = str(path)
        doc = read_json_file(path, "a dispersion JSON file")
    return parse_dispersions(doc, altitude_ft, name)


def parse_dispersions(doc: Any, altitude_ft: float, name: str = "dispersions") -> Dispersions:
    """Validate a parsed dispersion document and resolve its ranges for one altitude.

    Arguments:
        doc: the parsed JSON (format :data:`FORMAT`).
        altitude_ft: flight altitude, ft (picks each ``by_altitude`` band).
        name: the file name used in errors.

    Returns:
        :class:`Dispersions`: the variables in :data:`VARIABLES` order, the aircraft-rate anchor
        and the correlation matrix (None without correlations).

    Raises:
        DataError: the first problem found (format, anchor, variable name, mode, distribution,
            range, mean / sigma, correlations).
    """
    if not isinstance(doc, dict):
        raise DataError(name, None, "not a JSON object", f"an object with format {FORMAT!r}")
    if doc.get("format") != FORMAT:
        raise DataError(name, "format", f"{doc.get('format')!r}", repr(FORMAT))
    anchor = ANCHORS[0]
    ac = doc.get("aircraft_rate", {})
    if not isinstance(ac, dict):
        raise DataError(name, "aircraft_rate", "not an object", "an object with 'anchor'")
    anchor = ac.get("anchor", anchor)
    if anchor not in ANCHORS:
        raise DataError(name, "aircraft_rate.anchor", f"{anchor!r}", " or ".join(ANCHORS))
    variables = doc.get("variables")
    if not isinstance(variables, dict):
        raise DataError(name, "variables", "missing or not an object", "name -> specification")
    out = []
    for vname, spec in variables.items():
        where = f"variables.{vname}"
        if vname not in VARIABLES:
            raise DataError(name, where, "unknown variable", "one of " + ", ".join(VARIABLES))
        if not isinstance(spec, dict):
            raise DataError(name, where, "not an object", "mode, distribution, range")
        mode = spec.get("mode", "absolute")
        if mode not in MODES:
            raise DataError(name, where + ".mode", f"{mode!r}", " or ".join(MODES))
        dist = spec.get("distribution", "uniform")
        if dist not in DISTRIBUTIONS:
            raise DataError(
                name, where + ".distribution", f"{short(dist)}", " or ".join(DISTRIBUTIONS)
            )
        out.append(_variable(vname, mode, dist, spec, altitude_ft, name, where))
    order = {v: i for i, v in enumerate(VARIABLES)}
    out.sort(key=lambda v: order[v.name])
    corr = _correlation(doc.get("correlations"), [v.name for v in out], name)
    return Dispersions(name, tuple(out), anchor, doc, corr)


def _finite_number(x, name, where, what) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise DataError(name, where, f"is {short(x)}", what)
    return float(x)


def _variable(vname, mode, dist, spec, altitude_ft, name, where) -> Variable:
    if dist == "uniform":
        lo, hi = _range_for_altitude(spec, altitude_ft, name, where)
        return Variable(vname, mode, lo, hi)
    mean = _finite_number(spec.get("mean"), name, where + ".mean", "a finite number (the mean)")
    sigma = _finite_number(spec.get("sigma"), name, where + ".sigma", "a number > 0")
    if sigma <= 0:
        raise DataError(name, where + ".sigma", f"is {sigma:g}", "a number > 0")
    if dist == "normal":
        if "range" in spec or "by_altitude" in spec:
            raise DataError(
                name, where + ".range", "given for an untruncated normal", "truncated_normal"
            )
        return Variable(vname, mode, mean - Z_MAX * sigma, mean + Z_MAX * sigma, dist, mean, sigma)
    lo, hi = _range_for_altitude(spec, altitude_ft, name, where)
    if not lo < hi:
        raise DataError(name, where + ".range", f"is {[lo, hi]}", "[low, high] with low < high")
    return Variable(vname, mode, lo, hi, dist, mean, sigma)


def _correlation(spec, names: list[str], name: str) -> np.ndarray | None:
    """Correlation matrix of the normal scores from ``correlations``: a list of
    {"variables": [a, b], "rho": r}, |r| < 1, each pair once; positive definite."""
    if spec is None:
        return None
    if not isinstance(spec, list):
        raise DataError(name, "correlations", f"is {short(spec)}", 'a list of {"variables", "rho"}')
    R = np.eye(len(names))
    seen = set()
    for i, c in enumerate(spec):
        where = f"correlations[{i}]"
        if not isinstance(c, dict):
            raise DataError(name, where, f"is {short(c)}", '{"variables": [a, b], "rho": r}')
        pair = c.get("variables")
        if (
            not isinstance(pair, list)
            or len(pair) != 2
            or not all(isinstance(x, str) for x in pair)
            or pair[0] == pair[1]
        ):
            raise DataError(name, where + ".variables", f"is {short(pair)}", "two variable names")
        for x in pair:
            if x not in names:
                raise DataError(
                    name,
                    where + ".variables",
                    f"{x!r} is not dispersed",
                    "one of " + ", ".join(names),
                )
        key = frozenset(pair)
        if key in seen:
            raise DataError(name, where, f"pair {pair} given twice", "each pair once")
        seen.add(key)
        rho = _finite_number(c.get("rho"), name, where + ".rho", "-1 < rho < 1")
        if not -1.0 < rho < 1.0:
            raise DataError(name, where + ".rho", f"is {rho:g}", "-1 < rho < 1")
        a, b = names.index(pair[0]), names.index(pair[1])
        R[a, b] = R[b, a] = rho
    try:
        np.linalg.cholesky(R)
    except np.linalg.LinAlgError:
        raise DataError(
            name,
            "correlations",
            "the pairs give a correlation matrix that is not positive definite",
            "consistent correlations (e.g. a-b 0.9 and b-c 0.9 need a-c > 0.62)",
        ) from None
    return R


def _range_for_altitude(spec, altitude_ft, name, where):
    if "by_altitude" in spec:
        bands = spec["by_altitude"]
        if not isinstance(bands, list) or not bands:
            raise DataError(
                name,
                where + ".by_altitude",
                f"is {short(bands)}",
                'a list of bands {"up_to_altitude_ft": ft, "range": [low, high]}',
            )
        for i, band in enumerate(bands):
            key = f"{where}.by_altitude[{i}]"
            if not isinstance(band, dict):
                raise DataError(
                    name, key, f"is {short(band)}", '{"up_to_altitude_ft": ft, "range": [lo, hi]}'
                )
            top = band.get("up_to_altitude_ft")
            if top is not None and (
                isinstance(top, bool) or not isinstance(top, (int, float)) or not math.isfinite(top)
            ):
                raise DataError(
                    name,
                    key + ".up_to_altitude_ft",
                    f"is {short(top)}",
                    "a finite altitude in ft, or no key (the last band)",
                )
            if top is None or altitude_ft <= float(top):
                return _check_range(band.get("range"), name, f"{key}.range")
        raise DataError(
            name,
            where + ".by_altitude",
            f"no band covers altitude {altitude_ft:g} ft",
            "a last band without up_to_altitude_ft",
        )
    return _check_range(spec.get("range"), name, where + ".range")


def _check_range(r, name, where):
    ok = (
        isinstance(r, list)
        and len(r) == 2
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in r)
        and all(math.isfinite(x) for x in r)
        and r[0] <= r[1]
    )
    if not ok:
        raise DataError(name, where, short(r), "[low, high] with low <= high (finite numbers)")
    return float(r[0]), float(r[1])


def check_dispersion_bounds(disp: Dispersions, nominal: dict, bag_strip_s: float, ref: dict):
    """Every dispersed variable's extreme values (``range`` through its ``mode`` and the
    nominal) within its bounds: :data:`cpasjax.fit.BOUNDS` for the nine parameters
    (t_inflation_s around the observed bag strip), :data:`OTHER_BOUNDS` for the others. DataError
    naming the variable otherwise (before anything is compiled).

    The extreme values are :meth:`Variable.value` of u = 0 and u = 1.

    Arguments:
        disp: the resolved dispersions (:func:`load_dispersions`).
        nominal: nominal value of every variable, name -> float in its unit
            (:func:`nominal_values`).
        bag_strip_s: the flight's observed bag strip, s t-RC (the t_inflation_s bounds are
            relative to it: :func:`cpasjax.io.inputs.param_bounds`).
        ref: the reference dict; ``mass_properties.ptv_mass_lbm`` (lbm) is the exclusive lower
            bound of mated_mass_lbm.

    Raises:
        DataError: a variable's extreme value is out of its bounds or not finite (names the
            variable, its mode, range, the values it gives and the bounds).
    """

    pb = param_bounds(bag_strip_s)
    for v in disp.variables:
        if v.name in pb:
            (lo, hi), unit = pb[v.name], PARAM_UNITS[v.name]
            lo_open = False
        else:
            lo, hi, unit = OTHER_BOUNDS[v.name]
            lo_open = lo is None
            if lo is None:  # above the PTV mass: the CPSS gets the rest
                lo = float(ref["mass_properties"]["ptv_mass_lbm"])
        a, b = (float(x) for x in v.value(np.array([0.0, 1.0]), nominal[v.name]))
        a, b = min(a, b), max(a, b)
        bad = (a <= lo if lo_open else a < lo) or b > hi or not (math.isfinite(a + b))
        if bad:
            rel = "<" if lo_open else "<="
            raise DataError(
                disp.source,
                f"variables.{v.name}",
                f"{v.mode} range {[v.low, v.high]} gives {v.name} {a:.6g} .. {b:.6g} {unit}",
                f"{lo:g} {rel} {v.name} <= {hi:g} {unit}",
            )

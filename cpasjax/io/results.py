"""Results in memory: readers of what the commands write.

- :func:`load_fit` reads a fit.json (``cpasjax fit``, with or without an effect) into a
  :class:`FitRecord`: the fitted :class:`~cpasjax.Params`, the effect as an
  :class:`~cpasjax.Effects`, the honest and white sigmas, the line model, convergence and
  provenance; ``.table()`` gives paper-Table-2 rows, ``.to_dataframe()`` a pandas DataFrame.
- :func:`load_montecarlo` reads a Monte Carlo folder (``cpasjax montecarlo``) into a
  :class:`MonteCarloRun`: ``summary`` (summary.json), ``cases`` (cases.csv as a pandas DataFrame,
  one row per case, the case index as the index), ``trajectories`` (the kept pitch and pitch-rate
  histories as an xarray Dataset, case x time, units as attributes).

pandas and xarray are the ``analysis`` extra (``pip install cpasjax[analysis]``); the readers
name it when it is missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError

__all__ = ["FitRecord", "MonteCarloRun", "load_fit", "load_montecarlo", "unit_of_channel"]

_UNIT_SUFFIX = {
    "_deg": "deg",
    "_dps": "deg/s",
    "_g": "g",
    "_fps": "ft/s",
    "_lbf": "lbf",
    "_ft2": "ft^2",
    "_s": "s",
    "_ft": "ft",
    "_in": "in",
}


def unit_of_channel(name: str) -> str:
    """The unit a channel's name carries in its suffix ("pitch_deg" -> "deg"; "" for none).

    Arguments:
        name: a channel, column or output name (e.g. ``"q_dps"``, ``"cds_ft2"``).

    Returns:
        str: ``"deg"``, ``"deg/s"``, ``"g"``, ``"ft/s"``, ``"lbf"``, ``"ft^2"``, ``"s"``,
        ``"ft"`` or ``"in"`` (the longest matching suffix), or ``""``.
    """
    for suffix, unit in sorted(_UNIT_SUFFIX.items(), key=lambda kv: -len(kv[0])):
        if name.endswith(suffix):
            return unit
    return ""


def _need(module: str):
    try:
        return __import__(module)
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            f"{module} is needed for this reader: pip install 'cpasjax[analysis]' (pandas, xarray)"
        ) from e


@dataclass(frozen=True)
class FitRecord:
    """A fit.json in memory (:func:`load_fit`)."""

    path: Path
    test_id: str
    configuration: str | None
    line: str | None
    """The line model the fit used ("lumped" / "massless")."""
    params: Any
    """The fitted parameters (:class:`cpasjax.Params`; parameters not fitted keep their value)."""
    effect: str | None
    """The library effect fitted with the parameters (None: the declared model)."""
    effects: Any
    """That effect as a :class:`cpasjax.Effects` (None: the declared model)."""
    sigma: dict[str, float | None]
    """Honest 1-sigma of every parameter (coloured-residual output-error; README
    'Uncertainties'); the effect's fields too."""
    sigma_white: dict[str, float | None]
    """The plain s^2 (J^T W J)^-1 sigma beside it (None where the file has none)."""
    converged: bool | None
    message: str | None
    provenance: dict | None
    doc: dict = field(repr=False)
    """The whole fit.json."""

    def table(self) -> list[dict[str, Any]]:
        """Paper-Table-2 rows: name, paper name, unit, value, sigma, sigma_white, free.

        Returns:
            list of dict, one per entry of the file's ``parameters`` (file order), then one per
            field of its ``effect``: ``name``, ``paper_name`` (None for a parameter not in
            :data:`cpasjax.params.PARAM_SPECS` and for effect fields), ``unit``, ``value``,
            ``sigma``, ``sigma_white`` (as the file has them, None where missing) and ``free``
            (default True; always True for effect fields).
        """
        from ..params import PARAM_SPECS

        specs = {p.name: p for p in PARAM_SPECS}
        rows = []
        for name, d in self.doc["parameters"].items():
            spec = specs.get(name)
            rows.append(
                {
                    "name": name,
                    "paper_name": spec.paper_name if spec else None,
                    "unit": d.get("unit"),
                    "value": d.get("value"),
                    "sigma": d.get("sigma"),
                    "sigma_white": d.get("sigma_white"),
                    "free": d.get("free", True),
                }
            )
        eff = self.doc.get("effect") or {}
        for name, d in (eff.get("parameters") or {}).items():
            rows.append(
                {
                    "name": name,
                    "paper_name": None,
                    "unit": d.get("unit"),
                    "value": d.get("value"),
                    "sigma": d.get("sigma"),
                    "sigma_white": d.get("sigma_white"),
                    "free": True,
                }
            )
        return rows

    def to_dataframe(self):
        """:meth:`table` as a pandas DataFrame indexed by parameter name.

        Returns:
            pandas.DataFrame: one row per :meth:`table` row, index ``name``.

        Raises:
            ImportError: pandas is not installed (the ``analysis`` extra).
        """
        pd = _need("pandas")
        return pd.DataFrame(self.table()).set_index("name")


def _num_or_none(x) -> float | None:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    return float(x) if math.isfinite(x) else None


def load_fit(path: str | Path, flight=None) -> FitRecord:
    """Read a fit.json (DataError naming the file and field when it is not one). ``flight``
    (a Flight or folder): the parameter bounds are checked against its observed bag strip and
    parameters the file lacks take its nominal values; without it, the reference nominals and
    the bounds of t_inflation_s around the file's own value.

    Arguments:
        path: the fit.json.
        flight: the fitted flight (a :class:`~cpasjax.io.flight.Flight` or its folder); None:
            the reference nominals of the 25 kft band for missing parameters, and t_inflation_s
            bounded around the file's value (around the nominal where the file has none).

    Returns:
        :class:`FitRecord`: the parameters and effect as read by
        :func:`cpasjax.io.inputs.params_from_doc`, the sigmas of ``parameters`` and of the
        effect's fields, and the file's ``flight``, ``configuration``, ``line``,
        ``converged``, ``message`` and ``provenance``.

    Raises:
        DataError: the file cannot be read or is not JSON, not an object, lacks a
            ``parameters`` object, or holds an unknown or out-of-bounds value, a malformed
            effect or ``line`` (:func:`cpasjax.io.inputs.params_from_doc`).
        FileNotFoundError: ``flight`` is a folder that does not exist (as
            :func:`cpasjax.api.as_flight`, which also lets NotADirectoryError and the
            DataError of a bad flight folder through).
    """
    from .. import api
    from ..config import nominal_params
    from .inputs import json_type, params_from_doc, read_json_file

    src = str(path)
    doc = read_json_file(path, "a fit.json written by cpasjax fit")
    if not isinstance(doc, dict):
        raise DataError(src, None, f"is a JSON {json_type(doc)}", "a fit.json object")
    raw = doc.get("parameters")
    if not isinstance(raw, dict):
        raise DataError(
            src,
            "parameters",
            "missing" if raw is None else f"is a JSON {json_type(raw)}",
            "an object name -> {value, sigma, unit}",
        )
    if flight is not None:
        fl = api.as_flight(flight)
        base, strip = api.nominal_params_for(fl), float(fl.events["bag_strip_s"])
    else:
        base = nominal_params(api.reference(), 25000.0)  # every value is the file's
        t_inf = raw.get("t_inflation_s")
        v = t_inf.get("value") if isinstance(t_inf, dict) else t_inf
        strip = float(v) if _num_or_none(v) is not None else float(base.t_inflation_s)
    pf = params_from_doc(doc, src, base, strip, with_effect=True)
    params, effects = pf.params, pf.effects
    sigma: dict[str, float | None] = {}
    sigma_white: dict[str, float | None] = {}
    eff = doc.get("effect") or {}  # a dict here: read_params_file checked it
    for block in (raw, eff.get("parameters") or {}):
        for k, d in block.items():
            if isinstance(d, dict):
                s = d.get("sigma")
                sigma[k] = s if isinstance(s, list) else _num_or_none(s)
                sw = d.get("sigma_white")
                sigma_white[k] = sw if isinstance(sw, list) else _num_or_none(sw)
    conv = doc.get("converged")
    return FitRecord(
        path=Path(path),
        test_id=str(doc.get("flight", "")),
        configuration=doc.get("configuration"),
        line=pf.line,
        params=params,
        effect=eff.get("name") if isinstance(eff, dict) and eff else None,
        effects=effects,
        sigma=sigma,
        sigma_white=sigma_white,
        converged=conv if isinstance(conv, bool) else None,
        message=doc.get("message"),
        provenance=doc.get("provenance"),
        doc=doc,
    )


@dataclass(frozen=True)
class MonteCarloRun:
    """A Monte Carlo folder in memory (:func:`load_montecarlo`)."""

    path: Path
    summary: dict
    """summary.json (statistics, fractions with their Wilson 95 % intervals, provenance)."""
    manifest: dict
    """run.json (the arguments that fix the results)."""
    cases: Any
    """cases.csv as a pandas DataFrame indexed by case (inputs, events in s from the simulated
    ramp clear, outputs, outcome, hand-over class)."""
    trajectories: Any
    """Pitch (deg) and pitch rate (deg/s) of the first cases (``trajectory_cases`` of run.json)
    as an xarray Dataset over (case, time_s); None when the chunks are gone."""


def load_montecarlo(path: str | Path) -> MonteCarloRun:
    """Read a ``cpasjax montecarlo`` output folder.

    Arguments:
        path: the folder (the ``--out`` of ``cpasjax montecarlo``): summary.json, run.json,
            cases.csv and, optionally, ``chunks/chunk_*.npz``.

    Returns:
        :class:`MonteCarloRun`. ``trajectories`` is None when no chunk holds kept
        trajectories; its ``time_s`` is the ``grid`` of run.json's ``arguments`` (s t-RC,
        :func:`cpasjax.api.default_grid`, cut to the stored length), or the frame index
        where run.json has no grid.

    Raises:
        ImportError: pandas or xarray is not installed (the ``analysis`` extra).
        DataError: ``path`` is not a folder, summary.json or run.json cannot be read as JSON
            (:func:`cpasjax.io.inputs.read_json_file`), or cases.csv is missing.
    """
    from .. import api
    from .inputs import read_json_file

    pd, xr = _need("pandas"), _need("xarray")
    d = Path(path)
    if not d.is_dir():
        raise DataError(str(d), None, "is not a folder", "a cpasjax montecarlo --out folder")
    summary = read_json_file(d / "summary.json", "summary.json of a Monte Carlo run")
    manifest = read_json_file(d / "run.json", "run.json of a Monte Carlo run")
    cases_file = d / "cases.csv"
    if not cases_file.is_file():
        raise DataError(str(cases_file), None, "file is missing", "cases.csv of a finished run")
    cases = pd.read_csv(cases_file).set_index("case")
    chunks = sorted((d / "chunks").glob("chunk_*.npz"))
    traj = None
    if chunks:
        ids, pitch, q = [], [], []
        for f in chunks:
            with np.load(f) as z:
                if "traj_case" not in z.files:
                    continue
                ids.append(z["traj_case"])
                pitch.append(z["traj_pitch_deg"])
                q.append(z["traj_q_dps"])
        if ids and sum(len(i) for i in ids):
            grid = manifest.get("arguments", {}).get("grid")
            P = np.concatenate(pitch)
            t = (
                np.asarray(api.default_grid(*grid), dtype=float)[: P.shape[1]]
                if grid
                else np.arange(P.shape[1], dtype=float)
            )
            traj = xr.Dataset(
                {
                    "pitch_deg": (("case", "time_s"), P, {"units": "deg", "long_name": "pitch"}),
                    "q_dps": (
                        ("case", "time_s"),
                        np.concatenate(q),
                        {"units": "deg/s", "long_name": "pitch rate"},
                    ),
                },
                coords={
                    "case": np.concatenate(ids),
                    "time_s": ("time_s", t, {"units": "s", "long_name": "flight time (t - RC)"}),
                },
                attrs={"flight": summary.get("flight", ""), "source": str(d)},
            )
    return MonteCarloRun(d, summary, manifest, cases, traj)

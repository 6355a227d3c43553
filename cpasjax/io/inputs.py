"""The hostile-input edge of the command-line tools (GitHub issue 17).

Everything a user hands to a ``cpasjax`` command passes through here, or through
:mod:`cpasjax.io.flight` for a flight folder, *before* anything is compiled:

* :func:`read_text_file` / :func:`read_json_file`: a file that is missing, a folder, unreadable,
  larger than its limit, not UTF-8, empty, not JSON, nested deeper than :data:`MAX_JSON_DEPTH`,
  or holding an integer of more than :data:`MAX_INT_DIGITS` digits or a number token longer than
  :data:`MAX_NUMBER_CHARS` characters -> :class:`~cpasjax.errors.DataError` naming the file (and
  the line where one applies). ``json.loads`` never sees a text that could make it recurse
  without bound or convert a 5000-digit integer.
* :func:`check_out_dir`: ``--out`` must be a folder (created if missing) in which a file can be
  created; an existing regular file, or a place where nothing can be written, is refused up front.
* :func:`param_bounds` / :func:`check_params`: the nine parameters against
  :data:`cpasjax.params.BOUNDS` (t_inflation_s relative to the flight's observed bag strip), the
  effect fields against :data:`cpasjax.model.effects.EFFECT_PARAMS`, naming the parameter.
* :func:`read_params_file`: ``--params`` (``{"name": value}`` or a fit.json, its effect
  included) fully validated.
* :func:`check_flight_model`: a flight the vehicle model cannot represent (mated mass not above
  the PTV's, a negative CPSS pitch inertia after the parallel-axis split).
* :func:`ascii_int` / :func:`ascii_float`: argparse types that accept ASCII numbers only (Python's
  ``int``/``float`` accept Arabic-Indic digits and ``1_000``) within stated limits.
* :func:`run_guarded`: the exit-status contract of every subcommand (:data:`EXIT_TEXT`).

This module imports no JAX at import time (``cpasjax check`` stays light).
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import os
import re
import sys
import tempfile
import traceback
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

from ..errors import DataError

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130

#: The exit-status paragraph of every ``--help`` (the meaning of 1 is the subcommand's).
EXIT_TEXT = (
    "exit status: 0 success; 1 {one}; 2 bad input or unusable path (one line naming the file, "
    "field/column, row and what was expected: bad data, missing or unreadable file, --out not "
    "writable, disk full); 3 internal error (one line; the traceback with --debug); "
    "130 interrupted"
)

#: Size limits of the JSON inputs (bytes): meta.json, parameter, dispersion and run files.
MAX_JSON_BYTES = 8 * 1024 * 1024
#: Deepest nesting of objects/lists accepted in any JSON input (meta.json needs 3).
MAX_JSON_DEPTH = 32
#: Longest integer accepted in a JSON input (digits; 20 covers every int64).
MAX_INT_DIGITS = 20
#: Longest number token accepted in a JSON input (characters).
MAX_NUMBER_CHARS = 64
#: Longest value echoed back in a message (characters).
ECHO_CHARS = 40

_ASCII_INT_RE = re.compile(r"[+-]?[0-9]+", re.ASCII)
_ASCII_FLOAT_RE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)
_STRING_RE = re.compile(r'"(?:[^"\\\n]|\\.)*"', re.DOTALL)


def short(value: Any, n: int = ECHO_CHARS, quote: bool = True) -> str:
    """``repr``-like text of a value for messages (strings quoted unless ``quote`` is False); a
    text longer than ``n`` characters is cut to its first ``n - 3``, followed by ``...`` and the
    total length.

    Arguments:
        value: the value to show: a string through ``repr`` (``quote``), anything else through
            ``str``.
        n: longest text shown uncut (characters).
        quote: quote strings (``repr``); False shows them as they are.

    Returns:
        str: the text, or ``"<first n - 3 characters>... (<length> characters)"`` where cut.
    """
    text = repr(value) if isinstance(value, str) and quote else str(value)
    if len(text) <= n:
        return text
    return f"{text[: n - 3]}... ({len(text)} characters)"


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------


def read_text_file(path: str | Path, what: str, max_bytes: int = MAX_JSON_BYTES) -> str:
    """UTF-8 text (optional BOM) of ``path``; DataError if it is missing, not a regular file,
    unreadable, larger than ``max_bytes``, not UTF-8 or empty.

    Arguments:
        path: the file.
        what: what the file should be (the "expected" part of the messages).
        max_bytes: largest size accepted, bytes (no more than ``max_bytes + 1`` bytes are read).

    Returns:
        str: the decoded text, the BOM removed.

    Raises:
        DataError: naming the file: not found, not accessible, a folder or not a regular file,
            larger than ``max_bytes`` (also when it grows while read), unreadable, not UTF-8
            (the row is the line of the first bad byte) or empty / whitespace only.
    """
    p = Path(path)
    name = str(p)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise DataError(name, None, "file not found", what) from None
    except (OSError, ValueError) as e:
        raise DataError(name, None, f"cannot access ({_why(e)})", what) from None
    if not p.is_file():
        kind = "a folder" if p.is_dir() else "not a regular file"
        raise DataError(name, None, f"is {kind}", what)
    if st.st_size > max_bytes:
        raise DataError(
            name, None, f"file is {st.st_size} bytes", f"{what} of at most {max_bytes} bytes"
        )
    try:
        with p.open("rb") as fh:  # no more than the limit is ever read
            data = fh.read(min(st.st_size, max_bytes) + 1)
    except OSError as e:
        raise DataError(name, None, f"cannot read file ({_why(e)})", what) from None
    if len(data) > max_bytes:  # grew while reading (a pipe, /dev/zero, ...)
        raise DataError(name, None, f"more than {max_bytes} bytes", f"{what} of at most that size")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise DataError(
            name, None, f"not UTF-8 text (byte {e.start})", f"UTF-8 encoded {what}", row=line
        ) from None
    if not text.strip():
        raise DataError(name, None, "file is empty", what)
    return text


def _why(e: BaseException) -> str:
    return e.strerror if isinstance(e, OSError) and e.strerror else type(e).__name__


def _line_of(text: str, pos: int) -> int:
    return text.count("\n", 0, max(pos, 0)) + 1


def json_depth_guard(text: str, file: str, max_depth: int = MAX_JSON_DEPTH) -> None:
    """DataError where objects/lists nest deeper than ``max_depth`` (strings skipped).

    A bracket count over the text with its string literals blanked: it needs no parse, so it is
    safe on any text, and does not check the JSON is valid.

    Arguments:
        text: the JSON text.
        file: the file named in the message.
        max_depth: deepest nesting of objects and lists accepted.

    Raises:
        DataError: an object or list opens at depth ``max_depth + 1`` (the row is its line).
    """
    depth = 0
    pos = 0
    stripped = _STRING_RE.sub('""', text) if '"' in text else text
    for m in re.finditer(r"[\[\]{}]", stripped):
        c = m.group()
        if c in "[{":
            depth += 1
            if depth > max_depth:
                pos = m.start()
                # line number in the stripped text equals the original's (strings hold no \n)
                raise DataError(
                    file,
                    None,
                    f"JSON nested more than {max_depth} levels deep",
                    f"at most {max_depth} levels of objects/lists",
                    row=_line_of(stripped, pos),
                )
        else:
            depth -= 1


def loads_json(text: str, file: str, what: str, object_pairs_hook=None) -> Any:
    """``json.loads`` with the depth guard and number hooks; DataError naming the file.

    The literals ``NaN``, ``Infinity`` and ``-Infinity`` are accepted (``json.loads``' default)
    and give non-finite floats; a repeated key keeps its last value (without a hook).

    Arguments:
        text: the JSON text.
        file: the file named in the messages.
        what: what the text should be (the "expected" part of an invalid-JSON message).
        object_pairs_hook: forwarded to ``json.loads`` (None: plain dicts).

    Returns:
        The parsed value (dict, list, str, int, float, bool or None).

    Raises:
        DataError: nested deeper than :data:`MAX_JSON_DEPTH` (:func:`json_depth_guard`), an
            integer of more than :data:`MAX_INT_DIGITS` digits, a number with a fraction or
            exponent longer than :data:`MAX_NUMBER_CHARS` characters, or invalid JSON (the row
            is the line; for a number, the line where its text first occurs).
    """
    json_depth_guard(text, file)

    def parse_int(s: str) -> int | float:
        digits = len(s.lstrip("+-"))
        if digits > MAX_INT_DIGITS:
            raise DataError(
                file,
                None,
                f"integer with {digits} digits ({short(s, 24)})",
                f"numbers with at most {MAX_INT_DIGITS} digits",
                row=_line_of(text, text.find(s)),
            )
        return int(s)

    def parse_float(s: str) -> float:
        if len(s) > MAX_NUMBER_CHARS:
            raise DataError(
                file,
                None,
                f"number of {len(s)} characters ({short(s, 24)})",
                f"numbers of at most {MAX_NUMBER_CHARS} characters",
                row=_line_of(text, text.find(s)),
            )
        return float(s)

    try:
        return json.loads(
            text, parse_int=parse_int, parse_float=parse_float, object_pairs_hook=object_pairs_hook
        )
    except json.JSONDecodeError as e:
        raise DataError(
            file,
            None,
            f"invalid JSON: {e.msg} at line {e.lineno}, column {e.colno}",
            what,
            row=e.lineno,
        ) from None
    except RecursionError:  # not reachable past the depth guard; kept as a backstop
        raise DataError(file, None, "JSON nested too deeply", what) from None


def read_json_file(path: str | Path, what: str, max_bytes: int = MAX_JSON_BYTES) -> Any:
    """Parsed JSON of ``path`` through :func:`read_text_file` and :func:`loads_json`.

    Arguments:
        path: the JSON file.
        what: what the file should be (the "expected" part of the messages).
        max_bytes: largest file size accepted, bytes.

    Returns:
        The parsed value (dict, list, str, int, float, bool or None).

    Raises:
        DataError: from :func:`read_text_file` or :func:`loads_json`, naming the file.
    """
    return loads_json(read_text_file(path, what, max_bytes), str(path), what)


def check_out_dir(path: str | Path, option: str = "--out") -> Path:
    """``--out`` is a folder, or can be created, and a file can be created in it; DataError
    otherwise. Nothing is left behind (a probe file is created and removed).

    The folder itself is not created: the probe goes into its deepest existing ancestor.

    Arguments:
        path: the output folder asked for.
        option: the option named in the messages.

    Returns:
        Path: ``path`` as a Path (which may not exist yet).

    Raises:
        DataError: ``path`` is an existing non-folder, its deepest existing part is a file, or
            no file can be created there (an OSError or ValueError of the probe).
    """
    p = Path(path)
    name = str(p)
    try:
        if p.exists() and not p.is_dir():
            raise DataError(
                option, None, f"{name} is an existing file", "a folder (created if missing)"
            )
        probe_dir = p
        while not probe_dir.exists():
            if probe_dir.parent == probe_dir:
                break
            probe_dir = probe_dir.parent
        if not probe_dir.is_dir():
            raise DataError(
                option,
                None,
                f"{name}: {probe_dir} is a file, not a folder",
                "a folder path whose existing part is a folder",
            )
        fd, tmp = tempfile.mkstemp(prefix=".cpasjax-probe.", dir=probe_dir)
        os.close(fd)
        os.unlink(tmp)
    except DataError:
        raise
    except (OSError, ValueError) as e:
        raise DataError(
            option,
            None,
            f"{name} is not writable ({_why(e)})",
            "a folder where files can be created",
        ) from None
    return p


# ---------------------------------------------------------------------------------------------
# argparse types: ASCII numbers within limits
# ---------------------------------------------------------------------------------------------


def ascii_int(lo: int | None = None, hi: int | None = None, what: str = "an integer"):
    """argparse type: an ASCII integer in [lo, hi].

    Arguments:
        lo: smallest value accepted (None: no lower limit).
        hi: largest value accepted (None: no upper limit).
        what: what the value should be (in the message of a text that is not an integer).

    Returns:
        A function ``parse(text) -> int`` for argparse's ``type=``: optional sign and ASCII
        digits (surrounding whitespace allowed), at most :data:`MAX_INT_DIGITS` digits, within
        [lo, hi]; otherwise it raises ``argparse.ArgumentTypeError``.
    """

    def parse(text: str) -> int:
        if not _ASCII_INT_RE.fullmatch(text.strip()):
            raise argparse.ArgumentTypeError(f"{short(text)} is not {what} (ASCII digits)")
        digits = len(text.strip().lstrip("+-"))
        if digits > MAX_INT_DIGITS:
            raise argparse.ArgumentTypeError(f"{short(text)} has {digits} digits")
        v = int(text)
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"{v} is outside {_interval(lo, hi)}")
        return v

    return parse


def ascii_float(lo: float | None = None, hi: float | None = None, what: str = "a number"):
    """argparse type: a finite ASCII decimal number in [lo, hi].

    Arguments:
        lo: smallest value accepted (None: no lower limit).
        hi: largest value accepted (None: no upper limit).
        what: what the value should be (in the message of a text that is not a number).

    Returns:
        A function ``parse(text) -> float`` for argparse's ``type=``: optional sign, ASCII
        digits with an optional decimal point and exponent (no ``inf`` / ``nan``, no ``_``;
        surrounding whitespace allowed), at most :data:`MAX_NUMBER_CHARS` characters, finite
        and within [lo, hi]; otherwise it raises ``argparse.ArgumentTypeError``.
    """

    def parse(text: str) -> float:
        t = text.strip()
        if len(t) > MAX_NUMBER_CHARS or not _ASCII_FLOAT_RE.fullmatch(t):
            raise argparse.ArgumentTypeError(f"{short(text)} is not {what} (ASCII decimal)")
        v = float(t)
        if not math.isfinite(v) or (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"{short(text)} is outside {_interval(lo, hi)}")
        return v

    return parse


def add_dof_argument(parser, outputs: str) -> None:
    """``--dof 3|6`` on a command's parser (simulate, montecarlo, window-tune).

    Arguments:
        parser: the command's ``argparse`` parser.
        outputs: what the 6-DOF model adds to that command's outputs (ends the help text).
    """
    parser.add_argument(
        "--dof",
        type=int,
        choices=(3, 6),
        default=3,
        help="body model: 3 the planar pitch-plane model (default), 6 the 6-DOF one (its exact "
        f"reduction in the plane; {outputs})",
    )


def _interval(lo, hi) -> str:
    a = "-inf" if lo is None else f"{lo:g}"
    b = "inf" if hi is None else f"{hi:g}"
    return f"[{a}, {b}]"


# ---------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------


def param_bounds(bag_strip_s: float) -> dict[str, tuple[float, float]]:
    """Physical bounds of the nine parameters for a flight (:data:`cpasjax.params.BOUNDS`,
    t_inflation_s around the observed bag strip).

    Arguments:
        bag_strip_s: the flight's observed bag strip time, s t-RC.

    Returns:
        dict: parameter name -> (lo, hi) in its unit (:data:`cpasjax.params.PARAM_UNITS`);
        t_inflation_s as absolute times, s t-RC (its relative bounds plus ``bag_strip_s``).
    """
    from ..params import BOUNDS

    out = dict(BOUNDS)
    lo, hi = out["t_inflation_s"]
    out["t_inflation_s"] = (lo + bag_strip_s, hi + bag_strip_s)
    return out


def check_value(source: str, field: str, value: Any, lo: float, hi: float, unit: str) -> float:
    """A finite JSON number in [lo, hi]; DataError naming ``field`` otherwise.

    Arguments:
        source: the file (or option) named in the message.
        field: the field named in the message (its last dotted component also names the
            quantity in the expected range).
        value: the parsed JSON value.
        lo: smallest value accepted, in ``unit``.
        hi: largest value accepted, in ``unit``.
        unit: the unit text of the messages (e.g. ``"s"``, ``"ft^2"``).

    Returns:
        float: the value.

    Raises:
        DataError: ``value`` is not a number (null, a boolean, a string, a list, an object), is
            not finite or lies outside [lo, hi].
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        kind = "null" if value is None else type(value).__name__
        raise DataError(source, field, f"is {kind} ({short(value)})", f"a number in {unit}")
    x = float(value)
    if not math.isfinite(x) or not lo <= x <= hi:
        raise DataError(
            source,
            field,
            f"{short(value)} {unit} is outside the physical bounds",
            f"{lo:g} <= {field.rsplit('.', 1)[-1]} <= {hi:g} {unit}",
        )
    return x


def check_params(values: dict, bag_strip_s: float, source: str, prefix: str = "") -> None:
    """Each of ``values`` (name -> number) is a known parameter within its bounds.

    Arguments:
        values: parameter name -> parsed JSON value, in the parameter's unit
            (:data:`cpasjax.params.PARAM_UNITS`).
        bag_strip_s: the flight's observed bag strip, s t-RC (the t_inflation_s bounds,
            :func:`param_bounds`).
        source: the file (or option) named in the messages.
        prefix: put before each name in the messages (e.g. ``"parameters."``).

    Raises:
        DataError: a name that is not one of :data:`cpasjax.params.PARAM_NAMES`, or a value
            :func:`check_value` refuses.
    """
    from ..config import PARAM_NAMES, PARAM_UNITS

    bounds = param_bounds(bag_strip_s)
    for k, v in values.items():
        if k not in PARAM_NAMES:
            raise DataError(
                source, prefix + k, "unknown parameter name", "one of " + ", ".join(PARAM_NAMES)
            )
        check_value(source, prefix + k, v, *bounds[k], PARAM_UNITS[k])


class ParamsFile(NamedTuple):
    """A ``--params`` file read once (:func:`read_params_file`)."""

    params: Any
    """Params: the file's values over ``base``."""
    effects: Any
    """Effects of a fit.json's ``effect`` (None: none, or not asked for)."""
    line: str | None
    """The ``line`` a fit.json was fitted with (None: not a fit.json, or none recorded)."""
    doc: dict
    """The parsed JSON object."""


def read_params_file(
    path: str | Path, base, bag_strip_s: float, with_effect: bool = True
) -> ParamsFile:
    """The one reader of parameter files (``--params``, :func:`cpasjax.load_fit`).

    Arguments:
        path: a JSON file: ``{"name": value}`` or a fit.json (``parameters.name.value``).
        base: the :class:`~cpasjax.config.Params` whose values the parameters the file lacks
            keep.
        bag_strip_s: the observed bag strip that t_inflation_s is bounded around, s t-RC.
        with_effect: also read the file's ``effect``.

    Returns:
        The :class:`ParamsFile` (:func:`params_from_doc`).

    Raises:
        DataError: naming the file, the field and what was expected: the file cannot be read
            or is not JSON (:func:`read_json_file`), is not an object, or a value is unknown or
            out of bounds (:func:`params_from_doc`).
    """
    doc = read_json_file(path, 'a JSON object {"name": value} or a fit.json')
    return params_from_doc(doc, str(path), base, bag_strip_s, with_effect)


def params_from_doc(doc, src: str, base, bag_strip_s: float, with_effect: bool = True):
    """:func:`read_params_file` on a JSON document already read from ``src``.

    ``doc`` is either ``{"name": value, ...}`` (a key ``"effect"`` there is the effect, not a
    parameter) or holds ``"parameters": {"name": value, ...}`` (a fit.json; then its ``"line"``
    is read too, and other top-level keys are ignored). In either form a value may be given as
    ``{"value": value, ...}``.

    Arguments:
        doc: the parsed JSON document.
        src: the file named in the messages.
        base: the :class:`~cpasjax.config.Params` whose values the parameters ``doc`` lacks
            keep.
        bag_strip_s: the observed bag strip that t_inflation_s is bounded around, s t-RC.
        with_effect: also read ``doc["effect"]`` (a fit.json's ``{"name", "parameters"}``,
            its fields checked against :data:`cpasjax.model.effects.EFFECT_PARAMS`; absent,
            null or false: none).

    Returns:
        :class:`ParamsFile`: the Params, the Effects (None: none, or not asked for), the
        ``line`` (None unless a fit.json records one) and ``doc``.

    Raises:
        DataError: ``doc`` or its ``parameters`` is not an object, a parameter dict lacks
            ``value``, a name is unknown or a value out of bounds (:func:`check_params`), the
            effect is malformed, unknown or out of bounds, or ``line`` is not ``"lumped"`` /
            ``"massless"``.
    """
    from ..config import Params

    if not isinstance(doc, dict):
        raise DataError(src, None, f"is a JSON {json_type(doc)}", 'an object {"name": value}')
    prefix = ""
    raw = doc
    if "parameters" in doc:
        raw, prefix = doc["parameters"], "parameters."
        if not isinstance(raw, dict):
            raise DataError(
                src, "parameters", f"is a JSON {json_type(raw)}", "an object name -> {value}"
            )
    values = {}
    for k, v in raw.items():
        if not prefix and k == "effect":  # {"name": value, ..., "effect": {...}}
            continue
        if isinstance(v, dict):
            if "value" not in v:
                raise DataError(src, f"{prefix}{k}.value", "missing", "a value for each parameter")
            v = v["value"]
        check_params({k: v}, bag_strip_s, src, prefix)
        values[k] = v
    effects = _effect_of(doc, src) if with_effect else None
    line = doc.get("line") if prefix else None
    if line is not None and line not in ("lumped", "massless"):
        raise DataError(src, "line", f"is {short(line)}", '"lumped" or "massless"')
    return ParamsFile(Params.from_dict(values, base, source=src), effects, line, doc)


def _effect_of(doc: dict, src: str):
    """The ``effect`` of a fit.json as an Effects (None where absent / null / false)."""
    eff = doc.get("effect")
    if eff is None or eff is False:
        return None
    from ..model.effects import EFFECT_PARAMS, Effects

    if not isinstance(eff, dict):
        raise DataError(
            src, "effect", f"is a JSON {json_type(eff)} ({short(eff)})", '{"name", "parameters"}'
        )
    name = eff.get("name")
    if not isinstance(name, str) or name not in EFFECT_PARAMS:
        raise DataError(src, "effect.name", f"{short(name)}", "one of " + ", ".join(EFFECT_PARAMS))
    import numpy as np

    fields, units, bounds, _ = EFFECT_PARAMS[name]
    default = Effects()
    params = eff.get("parameters") or {}
    if not isinstance(params, dict):
        raise DataError(src, "effect.parameters", f"is a JSON {json_type(params)}", "an object")
    kw = {}
    for f, d in params.items():
        key = f"effect.parameters.{f}"
        if f not in fields:
            raise DataError(src, key, "unknown field", "one of " + ", ".join(fields))
        if isinstance(d, dict):
            if "value" not in d:
                raise DataError(src, key + ".value", "missing", "a value")
            d = d["value"]
        j = fields.index(f)
        lo, hi = bounds[j]
        size = int(np.size(getattr(default, f)))
        if np.ndim(getattr(default, f)) == 0:
            d = check_value(src, key, d, lo, hi, units[j])
        elif not isinstance(d, list) or len(d) != size:
            raise DataError(src, key, f"is {short(d)}", f"a list of {size} numbers ({units[j]})")
        else:
            d = [check_value(src, f"{key}[{i}]", x, lo, hi, units[j]) for i, x in enumerate(d)]
        kw[f] = d
    return Effects(**kw)


def json_type(value: Any) -> str:
    """JSON type name of a parsed value (for messages).

    Arguments:
        value: a value as ``json.loads`` returns it.

    Returns:
        str: ``"null"``, ``"boolean"``, ``"number"``, ``"string"``, ``"list"``, or ``"object"``
        (anything else).
    """
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "list"
    return "object"


# ---------------------------------------------------------------------------------------------
# Flight vs vehicle model
# ---------------------------------------------------------------------------------------------


def check_flight_model(flight) -> None:
    """DataError where the vehicle model cannot represent the flight's Table 1 mass properties:
    the mated mass must exceed the PTV's (the CPSS gets the rest), and the CPSS pitch inertia
    left by the parallel-axis split (reference ``mass_properties.split_rule``) must be positive.

    Arguments:
        flight: the :class:`~cpasjax.io.flight.Flight`: its ``table1`` (``mated_mass_lbm``,
            lbm; ``mated_iyy_lbm_in2``, lbm in^2 about the mated CG) and ``path`` (the folder
            whose meta.json the message names).

    Raises:
        DataError: naming meta.json and ``table1.mated_mass_lbm`` (not above the reference PTV
            mass) or ``table1.mated_iyy_lbm_in2`` (leaves a CPSS pitch inertia <= 0).
    """
    ref = json.loads(resources.files("cpasjax").joinpath("data/cpas_reference.json").read_text())
    mp = ref["mass_properties"]
    t1 = flight.table1
    file = str(Path(flight.path) / "meta.json")
    m, iyy = float(t1.mated_mass_lbm), float(t1.mated_iyy_lbm_in2)
    m_p, i_p = float(mp["ptv_mass_lbm"]), float(mp["ptv_iyy_lbm_in2"])
    if not m > m_p:
        raise DataError(
            file,
            "table1.mated_mass_lbm",
            f"{m:g} lbm is not above the PTV mass {m_p:g} lbm",
            f"mated_mass_lbm > {m_p:g} lbm (CPSS mass = mated - PTV)",
        )
    m_c = m - m_p
    rp, rc = mp["ptv_cg_in"], mp["cpss_cg_in"]
    cg = [(m_p * a + m_c * b) / m for a, b in zip(rp, rc, strict=True)]
    d_p = sum((a - c) ** 2 for a, c in zip(rp, cg, strict=True))
    d_c = sum((b - c) ** 2 for b, c in zip(rc, cg, strict=True))
    i_c = iyy - i_p - m_p * d_p - m_c * d_c
    if not i_c > 0.0:
        need = i_p + m_p * d_p + m_c * d_c
        raise DataError(
            file,
            "table1.mated_iyy_lbm_in2",
            f"{iyy:g} lbm in^2 leaves the CPSS a pitch inertia of {i_c:.4g} lbm in^2",
            f"mated_iyy_lbm_in2 > {need:.4g} lbm in^2 (PTV + parallel-axis terms)",
        )


# ---------------------------------------------------------------------------------------------
# Exit-status contract
# ---------------------------------------------------------------------------------------------


def print_error(message: str) -> None:
    """One ``error: ...`` line on stderr (the hostile-input contract: one line, then the exit
    status).

    Arguments:
        message: the text after ``error:`` (flushed at once).
    """
    print(f"error: {message}", file=sys.stderr, flush=True)


def os_error_text(e: OSError) -> str:
    """``<what>: <path>`` of an OSError (the path truncated).

    Arguments:
        e: the OSError.

    Returns:
        str: its ``strerror`` (or type name) and ``filename`` (cut to 200 characters as
        :func:`short`); without a filename, ``str(e)`` (or the type name where that is empty).
    """
    what = e.strerror or type(e).__name__
    if e.filename is not None:
        return f"{what}: {short(str(e.filename), 200).strip(chr(39))}"
    return str(e) or what


def run_guarded(run: Callable[[], int], debug: bool = False) -> int:
    """``run()`` under the exit-status contract of :data:`EXIT_TEXT`: a DataError or an OSError
    -> one line, 2; KeyboardInterrupt -> 130; anything else -> one line, 3 (the traceback too
    with ``debug``).

    Lines go to stderr through :func:`print_error`; an OSError of a full disk says so. A
    ``SystemExit`` (not an ``Exception``) passes through.

    Arguments:
        run: the subcommand: takes no argument, returns its exit status.
        debug: also print the traceback of an internal error (exit 3) on stderr.

    Returns:
        int: ``run()``'s status, or :data:`EXIT_BAD_INPUT` (2), :data:`EXIT_INTERRUPTED` (130)
        or :data:`EXIT_INTERNAL` (3).
    """
    try:
        return run()
    except DataError as e:
        print_error(str(e))
        return EXIT_BAD_INPUT
    except OSError as e:
        disk_full = " (disk full)" if e.errno == errno.ENOSPC else ""
        print_error(os_error_text(e) + disk_full)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print_error("interrupted")
        return EXIT_INTERRUPTED
    except Exception as e:  # noqa: BLE001 - the contract: one line, exit 3
        if debug:
            traceback.print_exc()
        print_error(
            f"internal error ({type(e).__name__}: {short(str(e), 200, quote=False)}); please "
            "report it; "
            "rerun with --debug for the traceback"
        )
        return EXIT_INTERNAL

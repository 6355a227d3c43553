"""Provenance of an output file: what made it, from what, when.

Every JSON that a command writes (fit.json, report.json, events.json, summary.json, run.json,
window_tune.json, timing.json) carries a ``provenance`` block (:func:`provenance`): the cpasjax
version and git commit, the command line, the UTC time, the versions of Python and the numeric
stack, the platform, and the SHA-256 of every input file (the flight folder's meta.json,
bet.csv and loads.csv, parameter and dispersion files).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import platform
import shlex
import subprocess
import sys
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["PROVENANCE_FORMAT", "file_sha256", "flight_inputs", "provenance"]

PROVENANCE_FORMAT = "cpasjax-provenance/1"
_PACKAGES = ("jax", "jaxlib", "diffrax", "equinox", "optimistix", "lineax", "numpy")
_FLIGHT_FILES = ("meta.json", "bet.csv", "loads.csv")


def file_sha256(path: str | Path) -> str | None:
    """Hex SHA-256 of a file's bytes (None when it cannot be read).

    Arguments:
        path: the file, str or Path.

    Returns:
        The 64-character hex digest, or None (missing or unreadable file).
    """
    h = hashlib.sha256()
    try:
        with Path(path).open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    except OSError:
        return None
    return h.hexdigest()


def flight_inputs(flight_dir: str | Path) -> dict[str, str]:
    """{"flight/meta.json": path, ...} for the files of a flight folder that exist.

    Arguments:
        flight_dir: the flight folder, str or Path.

    Returns:
        {"flight/NAME": path as str} for NAME among meta.json, bet.csv and loads.csv where
        that file exists (the ``inputs`` of :func:`provenance`).
    """
    d = Path(flight_dir)
    return {f"flight/{n}": str(d / n) for n in _FLIGHT_FILES if (d / n).is_file()}


def _versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    for p in _PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = None
    return out


def _git_commit() -> str | None:
    """The commit of the cpasjax checkout this package runs from (None outside a git work tree
    or without git)."""
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    c = r.stdout.strip()
    return c if r.returncode == 0 and len(c) == 40 else None


def provenance(
    inputs: Mapping[str, str | Path] | Iterable[str | Path] = (),
    *,
    command: list[str] | None = None,
) -> dict[str, Any]:
    """The provenance block of an output JSON. ``inputs``: {label: path} (or paths, labelled by
    themselves), hashed with SHA-256; ``command``: the argument vector (default ``sys.argv``).

    Arguments:
        inputs: {label: path} of the input files, or an iterable of paths (each its own label);
            a None path is left out.
        command: the argument vector recorded as ``command`` (default ``sys.argv``; a first
            element ending in "cpasjax" or "__main__.py" is written "cpasjax").

    Returns:
        A JSON-ready dict: ``format`` (:data:`PROVENANCE_FORMAT`), ``cpasjax`` (version),
        ``git_commit`` (or None), ``command`` (shell-quoted), ``created_utc`` (ISO 8601,
        seconds), ``versions`` (Python and the numeric stack, None where not installed),
        ``platform`` and ``inputs`` ({label: {"path", "sha256"}}, sha256 None where
        unreadable).
    """
    from . import __version__

    items = inputs.items() if isinstance(inputs, Mapping) else ((str(p), p) for p in inputs)
    argv = list(sys.argv if command is None else command)
    if argv and argv[0].endswith(("cpasjax", "__main__.py")):
        argv[0] = "cpasjax"
    return {
        "format": PROVENANCE_FORMAT,
        "cpasjax": __version__,
        "git_commit": _git_commit(),
        "command": " ".join(shlex.quote(str(a)) for a in argv),
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "versions": _versions(),
        "platform": platform.platform(),
        "inputs": {
            str(k): {"path": str(p), "sha256": file_sha256(p)} for k, p in items if p is not None
        },
    }

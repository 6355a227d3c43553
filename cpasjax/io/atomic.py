"""Atomic file writes: a temporary file in the target's folder, then ``os.replace`` (a reader
never sees a half-written file; an error leaves the old file, or none, and no temporary)."""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np


def atomic_write(path: str | Path, writer: Callable[[str], None]) -> None:
    """``writer(tmp_path)`` fills a temporary file next to ``path``, which then replaces ``path``
    (mode 0644, like a plain ``open``).

    Arguments:
        path: the file to write; its parent folders are created if missing.
        writer: called once with the temporary file's path (str, an empty file in ``path``'s
            folder) and writes the content there.

    Raises:
        OSError: the folder, the temporary file or the replacement cannot be made. Any
            exception of ``writer`` (a KeyboardInterrupt included) passes through too; either
            way the temporary file is removed and ``path`` keeps its old content, or stays absent.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        writer(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` as UTF-8 (newlines as given) through :func:`atomic_write`.

    Arguments:
        path: the file to write (parent folders created if missing).
        text: the whole content.

    Raises:
        OSError: the file cannot be written (as :func:`atomic_write`; ``path`` is left as it was).
    """

    def w(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)

    atomic_write(path, w)


def json_safe(obj):
    """A JSON-safe copy (the one sanitiser of every output file): non-finite floats -> None,
    numpy scalars -> Python, tuples -> lists, dict keys -> str.

    Arguments:
        obj: a value made of dicts, lists, tuples, numpy arrays, bools, numbers (Python or
            numpy scalars), strings and None, nested to any depth.

    Returns:
        The copy: dicts (str keys), lists, bool, int, float (finite) or None; numpy arrays become
        (nested) lists. Any other type (str, None, an object) is returned as it is.
    """
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    return obj


def atomic_write_json(path: str | Path, obj, indent: int = 2) -> None:
    """``obj`` through :func:`json_safe` as JSON (strict: no NaN), written atomically.

    Arguments:
        path: the file to write (parent folders created if missing).
        obj: the value to write (anything :func:`json_safe` turns into JSON types).
        indent: spaces per nesting level (``json.dumps``); a newline ends the file.

    Raises:
        TypeError: ``obj`` holds a value that is not JSON-serialisable after :func:`json_safe`.
        OSError: the file cannot be written (``path`` is left as it was).
    """
    atomic_write_text(path, json.dumps(json_safe(obj), indent=indent, allow_nan=False) + "\n")


def atomic_savefig(fig, path: str | Path, dpi: int = 110, close: bool = True) -> None:
    """A matplotlib figure saved as PNG through :func:`atomic_write` (closed afterwards).

    Arguments:
        fig: the matplotlib Figure.
        path: the PNG file to write (parent folders created if missing).
        dpi: resolution, dots per inch.
        close: close ``fig`` (``plt.close``) once it is saved; False keeps it open.

    Raises:
        OSError: the file cannot be written (``path`` is left as it was; ``fig`` is not closed).
    """
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi))
    if close:
        import matplotlib.pyplot as plt

        plt.close(fig)

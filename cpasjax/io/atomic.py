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
    (mode 0644, like a plain ``open``)."""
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
    """Write ``text`` to ``path`` as UTF-8 (newlines as given) through :func:`atomic_write`."""

    def w(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)

    atomic_write(path, w)


def json_safe(obj):
    """A JSON-safe copy (the one sanitiser of every output file): non-finite floats -> None,
    numpy scalars -> Python, tuples -> lists, dict keys -> str."""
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
    """``obj`` through :func:`json_safe` as JSON (strict: no NaN), written atomically."""
    atomic_write_text(path, json.dumps(json_safe(obj), indent=indent, allow_nan=False) + "\n")


def atomic_savefig(fig, path: str | Path, dpi: int = 110, close: bool = True) -> None:
    """A matplotlib figure saved as PNG through :func:`atomic_write` (closed afterwards)."""
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi))
    if close:
        import matplotlib.pyplot as plt

        plt.close(fig)

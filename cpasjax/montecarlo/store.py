"""Chunk files on disk (atomic, fingerprinted, resumable)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DataError
from ..io.atomic import atomic_write
from .common import log

# ---------------------------------------------------------------------------------------------
# Chunks on disk
# ---------------------------------------------------------------------------------------------


def chunk_path(out_dir: Path, k: int) -> Path:
    """Path of chunk ``k``: ``out_dir/chunks/chunk_{k:05d}.npz``.

    Arguments:
        out_dir: the run's output folder (``--out``).
        k: chunk number (the chunk of the cases from ``k * batch`` on).

    Returns:
        The chunk file's :class:`~pathlib.Path`.
    """
    return Path(out_dir) / "chunks" / f"chunk_{k:05d}.npz"


def write_npz_atomic(path: Path, arrays: dict) -> None:
    """Write ``arrays`` (name -> numpy array) as an uncompressed .npz at ``path`` (no suffix added),
    atomically (:func:`cpasjax.io.atomic.atomic_write`).

    Arguments:
        path: the file to write; its parent folders are created if missing.
        arrays: name -> numpy array.

    Raises:
        OSError: the file cannot be written (:func:`~cpasjax.io.atomic.atomic_write`; ``path``
            then keeps its old content, or stays absent).
    """

    def w(tmp: str) -> None:
        with open(tmp, "wb") as fh:  # a handle: np.savez would append ".npz" to a name
            np.savez(fh, **arrays)

    atomic_write(path, w)


def read_chunk(path: Path, fingerprint: str, case_index: np.ndarray) -> dict | None:
    """A complete chunk of this run, or None (missing, unreadable or other cases).

    Arguments:
        path: the chunk file (:func:`chunk_path`).
        fingerprint: the run's fingerprint (:func:`~cpasjax.montecarlo.prepare.fingerprint_of`).
        case_index: the cases the chunk must hold, (n,) integers.

    Returns:
        dict name -> numpy array (the file's arrays, ``fingerprint`` among them), or None where
        the file is missing, cannot be read (logged; it is recomputed) or holds other cases.

    Raises:
        DataError: the file's ``fingerprint`` is not ``fingerprint`` (another run's chunk).
    """
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:  # closed on failure
            d = {k: z[k] for k in z.files}
    except FileNotFoundError:
        return None
    except Exception as e:  # noqa: BLE001 - damaged file: recompute it
        log(f"[montecarlo] {path.name}: unreadable ({type(e).__name__}); recomputing it")
        return None
    if str(d.get("fingerprint")) != fingerprint:
        raise DataError(
            str(path),
            "fingerprint",
            f"{d.get('fingerprint')!s} is another run's chunk",
            f"chunks of run {fingerprint} only (use a new --out)",
        )
    if not np.array_equal(d.get("case_index"), case_index):
        return None
    return d

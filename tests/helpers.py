"""Shared test data (diffrax ``test/helpers.py`` style): imported by the test files that need it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cpasjax import montecarlo as mc

#: Known parameters of the same-model synthetic flights of test_fit.py and test_close_loop.py (near
#: CDT39's reconstruction, all inside the bounds).
TRUTH = {
    "cds_ft2": 440.0,
    "n_fill": 4.6,
    "expopen": 1.15,
    "ck": 1.17,
    "t_inflation_s": -2.43,
    "cmq_wake": 5.5,
    "cmq": 0.6,
    "wake_distance_in": 1100.0,
    "kcm_ptv": 0.95,
}


def load_chunks(out: Path) -> dict:
    """The merged chunk arrays of the Monte Carlo run folder ``out`` (its chunks/*.npz)."""
    chunks = []
    for f in sorted((out / "chunks").glob("chunk_*.npz")):
        with np.load(f) as z:
            chunks.append({k: z[k] for k in z.files})
    return mc.merge_chunks(chunks)

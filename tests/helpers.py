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


def grids(flight):
    """(ts, n, loads_ts, n_loads) of a shipped flight: its BET frames padded as ``cj.simulate``
    pads them (1024) and a 1 kHz loads grid over the BET span (4096): the shapes of the lumped
    simulator's program that tests/test_accuracy.py and tests/test_sequence6.py share."""
    import cpasjax as cj

    t = np.asarray(flight.bet.time_s)
    ts, n = cj.pad_grid(t, 1024)
    lts, nl = cj.pad_grid(np.round(np.arange(t[0], t[-1], 1e-3), 6), 4096)
    return ts, n, lts, nl


def load_chunks(out: Path) -> dict:
    """The merged chunk arrays of the Monte Carlo run folder ``out`` (its chunks/*.npz)."""
    chunks = []
    for f in sorted((out / "chunks").glob("chunk_*.npz")):
        with np.load(f) as z:
            chunks.append({k: z[k] for k in z.files})
    return mc.merge_chunks(chunks)

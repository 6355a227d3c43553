"""Monte Carlo dispersion runs, separation-window tuning and their scale-out (GitHub issue 6).

Pipeline: a dispersion file (:data:`DEFAULT_DISPERSIONS`, format in that file) -> per-case draws
that depend only on ``(seed, case index)`` -> batched Params/Conditions -> ``jit(vmap(sim))`` over
fixed-width lane groups -> chunk files (resumable) -> ``cases.csv``, ``summary.json``, plots.

Determinism. XLA's CPU code generator picks the order of its reductions (sums, small matrix
products) from the *shape* of the batch, so one case solved in a vmap of width 4 and of width 8
differs in the last bits, and the adaptive step controller amplifies that (measured: 1e-7 s in
event times, tens of solver steps). Results are therefore bit-identical for a fixed **lane
width** (``lanes``: the compiled vmap width, part of the run fingerprint), whatever the chunk size
(``batch``: cases per task and per chunk file), the number of workers or the chunk order: every
lane group of a chunk is padded to the full lane width with copies of its last case, and the
padding is dropped.

Scale-out: chunks are independent tasks (no communication): in process (``workers == 1``), Ray
tasks (``workers > 1`` starts a local Ray; ``address`` joins a cluster) or, without Ray, a
``ProcessPoolExecutor`` with the ``spawn`` start method. Ray and spawn start fresh interpreters,
never ``fork`` after JAX started; each worker compiles its own ``jit(vmap(sim))`` once and keeps it
for all its tasks. Tasks carry plain numpy arrays (no files are read on the workers); the driver
writes every chunk file (atomically) as its result arrives.

Modules (every public name is re-exported here): ``common`` (constants, outcome labels),
``dispersions`` (the dispersion file), ``draws`` (per-case draws, batched inputs), ``solve``
(the lane solver: runs on the workers), ``executors`` (in process, Ray, process pool),
``store`` (chunk files), ``prepare`` (run set-up, manifest, fingerprint), ``summary`` (case
table, summary), ``run`` (:func:`run_montecarlo`), ``plots``, ``tuning`` (window tuning)."""

from __future__ import annotations

from .common import (  # noqa: F401
    ANCHORS,
    COND_VARS,
    DEFAULT_BATCH,
    DEFAULT_DISPERSIONS,
    DEFAULT_LANES,
    FORMAT,
    GRID_END_S,
    GRID_RATE_HZ,
    HANDOVER_CLASSES,
    LATERAL_OUTPUT_NAMES,
    LATERAL_VARS,
    MODES,
    NON_FINITE_OUTPUT,
    OK,
    OTHER_BOUNDS,
    OTHER_VARS,
    OUTPUT_NAMES,
    PARAM_VARS,
    RUN_FORMAT,
    TRAJECTORY_CASES,
    VARIABLES,
    WINDOW_NOT_ENTERED,
    ChunksFailed,
    log,
)
from .dispersions import (  # noqa: F401
    DISTRIBUTIONS,
    U_MIN,
    Z_MAX,
    Dispersions,
    Variable,
    _check_range,
    _correlation,
    _finite_number,
    _range_for_altitude,
    _variable,
    check_dispersion_bounds,
    default_dispersions_text,
    load_dispersions,
    parse_dispersions,
)
from .draws import (  # noqa: F401
    _tag,
    _uniform_fn,
    aircraft_rate_table,
    build_batch,
    condition_fields,
    correlated_uniforms,
    draw_inputs,
    lateral_fields,
    nominal_values,
    param_fields,
    uniforms,
    with_window,
)
from .executors import (  # noqa: F401
    Executor,
    ProcessExecutor,
    RayExecutor,
    make_executor,
    ray_available,
)
from .plots import (  # noqa: F401
    CLASS_COLOR,
    _box,
    _save,
    lateral_wind_fps,
    plot_lateral,
    plot_montecarlo,
)
from .prepare import (  # noqa: F401
    Setup,
    _anchor_time,
    _diff_keys,
    _flight_digest,
    _run_one,
    fingerprint_of,
    read_run_manifest,
    run_arguments,
    run_provenance,
    setup,
)
from .run import (  # noqa: F401
    _montecarlo,
    run_montecarlo,
)
from .solve import (  # noqa: F401
    _lanes,
    _lanes_jit,
    _to_pytrees,
    lane_solver,
    make_grid,
    mc_options,
    options_dict,
    solve_chunk,
)
from .store import (  # noqa: F401
    chunk_path,
    read_chunk,
    write_npz_atomic,
)
from .summary import (  # noqa: F401
    _fmt,
    case_columns,
    case_record,
    columns_csv,
    handover_classes,
    lateral_outputs,
    merge_chunks,
    outcomes,
    percentiles,
    status_text,
    summarize,
)
from .tuning import (  # noqa: F401
    Window,
    _shifted,
    _wilson_of,
    plot_window_tune,
    tune_window,
)

__all__ = [
    "ANCHORS",
    "CLASS_COLOR",
    "COND_VARS",
    "ChunksFailed",
    "DEFAULT_BATCH",
    "DEFAULT_DISPERSIONS",
    "DEFAULT_LANES",
    "DISTRIBUTIONS",
    "Dispersions",
    "Executor",
    "FORMAT",
    "GRID_END_S",
    "GRID_RATE_HZ",
    "HANDOVER_CLASSES",
    "LATERAL_OUTPUT_NAMES",
    "LATERAL_VARS",
    "MODES",
    "NON_FINITE_OUTPUT",
    "OK",
    "OTHER_BOUNDS",
    "OTHER_VARS",
    "OUTPUT_NAMES",
    "PARAM_VARS",
    "ProcessExecutor",
    "RUN_FORMAT",
    "RayExecutor",
    "Setup",
    "TRAJECTORY_CASES",
    "U_MIN",
    "VARIABLES",
    "Variable",
    "WINDOW_NOT_ENTERED",
    "Window",
    "Z_MAX",
    "aircraft_rate_table",
    "build_batch",
    "case_columns",
    "case_record",
    "check_dispersion_bounds",
    "chunk_path",
    "columns_csv",
    "condition_fields",
    "correlated_uniforms",
    "default_dispersions_text",
    "draw_inputs",
    "fingerprint_of",
    "handover_classes",
    "lane_solver",
    "lateral_fields",
    "lateral_outputs",
    "lateral_wind_fps",
    "load_dispersions",
    "log",
    "make_executor",
    "make_grid",
    "mc_options",
    "merge_chunks",
    "nominal_values",
    "options_dict",
    "outcomes",
    "param_fields",
    "parse_dispersions",
    "percentiles",
    "plot_lateral",
    "plot_montecarlo",
    "plot_window_tune",
    "ray_available",
    "read_chunk",
    "read_run_manifest",
    "run_arguments",
    "run_montecarlo",
    "run_provenance",
    "setup",
    "solve_chunk",
    "status_text",
    "summarize",
    "tune_window",
    "uniforms",
    "with_window",
    "write_npz_atomic",
]

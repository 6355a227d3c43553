"""cpasjax: differentiable simulator of the CPAS PTV/CPSS extraction-separation phase."""

from . import cache as _cache

_cache.set_equinox_error_default()  # before equinox is imported (see cpasjax.cache)

import jax  # noqa: E402

# float64 throughout: the state equations and their forward sensitivities need it (diffrax FAQ);
# this switches x64 on for the whole process.
jax.config.update("jax_enable_x64", True)
_cache.enable_compilation_cache()

from . import provenance  # noqa: E402  (the module: provenance.provenance(), flight_inputs())
from .api import (  # noqa: E402
    as_flight,
    conditions_from_flight,
    default_grid,
    make_simulator,
    nominal_params_for,
    pad_grid,
    reference,
    sim_options,
    simulate,
    system,
    variant_system,
)
from .cache import disable_compilation_cache, enable_compilation_cache  # noqa: E402
from .config import (  # noqa: E402
    PARAM_NAMES,
    PARAM_UNITS,
    Conditions,
    Params,
    System,
    check_planar,
    conditions_from_table1,
    load_reference,
    make_conditions,
    mean_aircraft_rate,
    nominal_params,
    with_wind,
)
from .errors import CpasError, DataError, SolveError  # noqa: E402
from .io.flight import Flight, load_flight  # noqa: E402
from .io.results import FitRecord, MonteCarloRun, load_fit, load_montecarlo  # noqa: E402
from .model.dynamics import State  # noqa: E402
from .model.effects import LIBRARY as EFFECT_LIBRARY  # noqa: E402
from .model.effects import SPECS as EFFECT_SPECS  # noqa: E402
from .model.effects import EffectField, Effects, EffectSpec  # noqa: E402
from .model.simulate import (  # noqa: E402
    FRAME_S,
    STATUS,
    SimOptions,
    Simulator,
    Solution,
    handover_class,
)
from .params import PARAM_SPECS, TABLE2_KEYS, ParamSpec  # noqa: E402

__version__ = "0.1.0"
__all__ = [
    "PARAM_NAMES",
    "PARAM_SPECS",
    "PARAM_UNITS",
    "ParamSpec",
    "TABLE2_KEYS",
    "FRAME_S",
    "STATUS",
    "Conditions",
    "CpasError",
    "DataError",
    "EFFECT_LIBRARY",
    "EFFECT_SPECS",
    "EffectField",
    "EffectSpec",
    "Effects",
    "FitRecord",
    "Flight",
    "MonteCarloRun",
    "Params",
    "SimOptions",
    "Simulator",
    "Solution",
    "SolveError",
    "State",
    "System",
    "as_flight",
    "check_planar",
    "conditions_from_flight",
    "conditions_from_table1",
    "default_grid",
    "disable_compilation_cache",
    "enable_compilation_cache",
    "handover_class",
    "load_fit",
    "load_flight",
    "load_montecarlo",
    "load_reference",
    "make_conditions",
    "with_wind",
    "make_simulator",
    "mean_aircraft_rate",
    "nominal_params",
    "nominal_params_for",
    "pad_grid",
    "provenance",
    "reference",
    "sim_options",
    "simulate",
    "system",
    "variant_system",
]

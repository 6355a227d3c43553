"""cpasjax: differentiable simulator of the CPAS PTV/CPSS extraction-separation phase."""

import jax

jax.config.update("jax_enable_x64", True)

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
)
from .config import (  # noqa: E402
    PARAM_NAMES,
    PARAM_UNITS,
    Conditions,
    Params,
    System,
    conditions_from_table1,
    load_reference,
    make_conditions,
    mean_aircraft_rate,
    nominal_params,
)
from .errors import CpasError, DataError, SolveError  # noqa: E402
from .flight import Flight, load_flight  # noqa: E402
from .model.dynamics import State  # noqa: E402
from .model.effects import LIBRARY as EFFECT_LIBRARY  # noqa: E402
from .model.effects import Effects  # noqa: E402
from .model.simulate import STATUS, SimOptions, Simulator, Solution, handover_class  # noqa: E402

__version__ = "0.1.0"
__all__ = [
    "PARAM_NAMES",
    "PARAM_UNITS",
    "STATUS",
    "Conditions",
    "CpasError",
    "DataError",
    "EFFECT_LIBRARY",
    "Effects",
    "Flight",
    "Params",
    "SimOptions",
    "Simulator",
    "Solution",
    "SolveError",
    "State",
    "System",
    "as_flight",
    "conditions_from_flight",
    "conditions_from_table1",
    "default_grid",
    "handover_class",
    "load_flight",
    "load_reference",
    "make_conditions",
    "make_simulator",
    "mean_aircraft_rate",
    "nominal_params",
    "nominal_params_for",
    "pad_grid",
    "reference",
    "sim_options",
    "simulate",
    "system",
]

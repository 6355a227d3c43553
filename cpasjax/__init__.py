"""cpasjax: differentiable simulator of the CPAS PTV/CPSS extraction-separation phase."""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

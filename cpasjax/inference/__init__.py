"""Inference machinery shared by the reconstruction fit and close-the-loop (``cpasjax.fit`` keeps
the staged driver and re-exports these names):

- :mod:`~cpasjax.inference.space`: the parameter space (bounds, unconstrained coordinates);
- :mod:`~cpasjax.inference.problem`: one Target / Problem / standardized residual and Jacobian;
- :mod:`~cpasjax.inference.lm`: the one Levenberg-Marquardt;
- :mod:`~cpasjax.inference.covariance` and :mod:`~cpasjax.inference.uncertainty`: the one
  covariance (output-error bound corrected for coloured residuals, identifiability);
- :mod:`~cpasjax.inference.stats`: cost, RMS, event-time errors, noise model, BIC, intervals.
"""

from cpasjax.inference.lm import Outcome, Reporter, Tolerances, criteria, minimize

__all__ = ["Outcome", "Reporter", "Tolerances", "criteria", "minimize"]

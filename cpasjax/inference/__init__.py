"""Inference machinery shared by the reconstruction fit and close-the-loop: the one
Levenberg-Marquardt (:mod:`cpasjax.inference.lm`)."""

from cpasjax.inference.lm import Outcome, Reporter, Tolerances, criteria, minimize

__all__ = ["Outcome", "Reporter", "Tolerances", "criteria", "minimize"]

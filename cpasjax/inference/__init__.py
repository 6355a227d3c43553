"""Inference machinery shared by the reconstruction fit and close-the-loop: the one
Levenberg-Marquardt (:mod:`cpasjax.inference.lm`)."""

from cpasjax.inference.lm import Outcome, Tolerances, criteria, minimize

__all__ = ["Outcome", "Tolerances", "criteria", "minimize"]

"""Close-the-loop options, the scored fits (Fitted) and the result."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import api, fit
from ..inference.stats import white_noise_model
from ..io.atomic import json_safe
from .coords import (
    BIC_MARGIN,
    FORCE_PRIOR_LBF,
    MIN_EXCESS_SHARE,
    SIGNIFICANCE_SIGMA,
    SPLINE_PRIOR_LBF_FT,
)

if TYPE_CHECKING:
    from ..inference.stats import NoiseModel


# ---------------------------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CloseLoopOptions:
    """Options of :func:`cpasjax.close_loop.close_loop` and :func:`fit_with_effect` (defaults: what
    ``cpasjax close-loop`` runs)."""

    line: str = "auto"
    """Extraction-line model: "auto" (:func:`cpasjax.fit.default_line`: the declared lumped-mass
    lines), "lumped" or "massless" (the paper's simple model: cheaper, biased)."""
    max_iter: int = 25
    """LM iterations per refit (baseline stages, candidates, discrepancy): a cap, not the
    stopping rule (``strict``)."""
    baseline_stages: bool = True
    """Baseline: fit.DEFAULT_STAGES and fit.ALTERNATIVE_STAGES, the lower end cost kept, as
    fit.fit does (True), or one joint stage (False)."""
    n_candidates: int | None = None
    """How many library candidates, in the projection's order, are refitted (None: every one;
    the projection only orders them)."""
    strict: bool = True
    """Candidate, discrepancy and nested refits run to the LM's convergence criteria (scaled
    gradient and Gauss-Newton step; :mod:`cpasjax.inference.lm`), not to the first small gain."""
    refit_ftol: float = 1e-6
    """Strict refits: a step gaining less than this x cost counts as a stall (three in a row
    end the refit, not converged). 1e-4 stopped a synthetic tip-off refit 21 Gauss-Newton sigmas
    short of its minimum (its amplitude and width run along a curved valley)."""
    significance_sigma: float = SIGNIFICANCE_SIGMA
    min_excess_share: float = MIN_EXCESS_SHARE
    bic_margin: float = BIC_MARGIN
    spline_prior_lbf_ft: float = SPLINE_PRIOR_LBF_FT
    force_prior_lbf: float = FORCE_PRIOR_LBF
    start_search: bool = True
    """Without a given start: start from the lowest-cost Table 2 aero row
    (:func:`cpasjax.fit.search_start`)."""
    frame_search: int = 2
    """The command-frame search (:func:`fit.frame_search`, up to this many frames each way; 0:
    off) after the baseline fit, after the refits of the ``frame_search_candidates`` best
    library candidates, and after fit_with_effect's joint fit. The cost is piecewise smooth in
    the parameters (the command sits on a 100 Hz frame), so a refit started in the baseline's
    frame stalls at the frame boundary when the effect moves the command (a synthetic tip-off
    flight: "no decrease at lambda 3e8", 21 Gauss-Newton sigmas short)."""
    ladder: tuple[float, ...] = (2.0, 4.0)
    """Amplitude-ladder starts of every candidate refit, in units of the effect's coordinate
    scale (:class:`cpasjax.model.effects.EffectField`): besides the Gauss-Newton projection,
    starts at these amplitudes along the projected direction, both signs, each probed for
    ``ladder_probe_iter`` LM iterations, the cheapest probe continued when it beats the
    projected refit. () turns it off. A 2,000 lbf downdraft (4 scale units) leaves the
    projected refit stalled at 337 lbf, cost 3,321 vs 679 from a start at 2,000 lbf."""
    ladder_probe_iter: int = 8
    """LM iterations of each ladder probe (stopping earlier at a small gain). 3 was too few: on
    the unseen downdraft flight the 2,000 lbf probe was at cost 31,091 after 3 iterations,
    above the projected refit's 4,132, and was dropped; after 8 it is at 679."""
    width_ladder: tuple[float, ...] = (0.5, 2.0)
    """Pulse-width starts of the close loop's refit of every library effect with a duration
    (tipoff_moment, chute_axial_force): after the other starts, the best end point's width times
    these factors (clipped to the bounds, the amplitude divided by the same ratio so the impulse
    stays), each probed for ``ladder_probe_iter`` LM iterations, the cheapest probe continued
    when it beats the refit. () turns it off. Not used by fit_with_effect. On the unseen flight
    with a 0.3 s wide tip-off moment the refit stalled at 0.26 s wide (cost 2,352, its steps
    moving the separation command across frames) and the half-width start converged at 2,240
    (0.13 s); the verdict stayed wrong (docs/development_notes.md, stop 32)."""
    frame_search_candidates: int = 2
    """How many library candidates (the lowest BICs among those that beat the baseline by the
    margin) get the command-frame search; every other one that beats it and whose refit stalled
    at a command-frame boundary (``Fitted.stopped_by == "branch boundary"``) gets it too."""
    model_form: bool = False
    """fit_with_effect: add the model-form covariance (:func:`cpasjax.fit.model_form_terms`) to
    the sigmas (the CLI's ``fit --effect`` turns it on)."""
    model_form_weights: bool = False
    """fit_with_effect, with ``model_form``: weight the residual by the model-form error scale
    at the baseline's end point and refit the baseline with it before the effect
    (:attr:`cpasjax.fit.FitOptions.model_form_weights`, off by default as there)."""
    verbose: bool = True
    progress_bar: bool = False
    """A progress bar over each refit's LM iterations on a terminal's stderr (the CLI's)."""
    log: Callable[[str], None] | None = None
    """Where progress goes (default print; the CLI: the ``cpasjax`` logger on stderr)."""
    log_detail: Callable[[str], None] | None = None
    """Where per-iteration lines go (default ``log``; the CLI: the logger's debug level, ``-v``)."""

    def line_for(self, configuration: str) -> str:
        """The line model for ``configuration``: ``line`` with "auto" resolved
        (:func:`cpasjax.api.resolve_line`).

        Arguments:
            configuration: the flight's configuration ("standard" or "backstop_reposition").

        Returns:
            "lumped" or "massless".

        Raises:
            ValueError: ``line`` is not "auto", "lumped" or "massless".
        """
        return api.resolve_line(self.line, configuration)

    def say(self, msg: str) -> None:
        """Report a progress line to ``log`` (default print, flushed), when ``verbose``.

        Arguments:
            msg: the line.
        """
        if self.verbose:
            if self.log is None:
                print(msg, flush=True)
            else:
                self.log(msg)

    def say_detail(self, msg: str) -> None:
        """Report a per-iteration line to ``log_detail`` (default :meth:`say`), when ``verbose``.

        Arguments:
            msg: the line.
        """
        if self.verbose:
            (self.log_detail or self.say)(msg)


@dataclass
class Fitted:
    """One scored fit of close-the-loop (baseline, a library candidate, the discrepancy, or a
    nested fit): its vector v, evaluation, chi2 / k / BIC (under the noise model once scored),
    RMS per channel (BET units), fitted effect values and base parameters, LM outcome."""

    name: str
    v: np.ndarray
    ev: fit.Evaluation
    chi2: float
    k: float
    bic: float
    rms: dict[str, float]
    parameters: dict[str, Any]
    base_values: dict[str, float]
    message: str
    criteria: dict = field(default_factory=dict)
    """Convergence criteria at the end point (scaled_gradient, gn_step_sigma), when an LM run
    made this fit."""
    converged: bool | None = None
    """The LM's verdict (scaled gradient and Gauss-Newton step within tolerance); None: no LM."""
    chi2_eff: float | None = None
    """chi^2 / tau under the selection's :class:`NoiseModel` (None: not yet scored)."""
    bic_white: float | None = None
    """chi^2 + k ln N, every residual counted as independent (for comparison only)."""
    significance: dict = field(default_factory=dict)
    """Library effects: amplitude, honest sigma, z (Mahalanobis, honest) and the share of the
    excess pitch-rate error removed."""
    frame_search: dict | None = None
    """The command-frame search's outcome (:class:`cpasjax.fit.FrameSearch`; None: not run)."""
    stopped_by: str = ""
    """What ended the LM run that made this fit (``inference.Outcome.stopped_by``); "branch
    boundary": it stalled where a step onto the next command frame raises the cost."""

    def to_dict(self) -> dict[str, Any]:
        """The fit for report.json (JSON-safe): name, RMS (and q's), BIC (and white), chi2
        (and effective), k, parameters, significance, convergence, message and the
        command-frame search.

        Returns:
            A JSON-safe dict (non-finite floats as None): "name", "rms", "q_rms_dps", "bic",
            "bic_white", "chi2", "chi2_eff", "k", "parameters", "significance", "converged",
            "criteria", "message", "command_frame_search".
        """
        return json_safe(
            {
                "name": self.name,
                "rms": self.rms,
                "q_rms_dps": self.rms.get("q_dps"),
                "bic": self.bic,
                "bic_white": self.bic_white,
                "chi2": self.chi2,
                "chi2_eff": self.chi2_eff,
                "k": self.k,
                "parameters": self.parameters,
                "significance": self.significance,
                "converged": self.converged,
                "criteria": self.criteria,
                "message": self.message,
                "command_frame_search": self.frame_search,
            }
        )


def _score(f: Fitted, noise: NoiseModel, w: np.ndarray) -> Fitted:
    """``f`` with its BIC under ``noise`` (and the white one beside it)."""
    c, b = noise.bic(f.ev, w, f.k)
    _, b_white = white_noise_model(w, f.ev.e.size).bic(f.ev, w, f.k)
    return dataclasses.replace(f, chi2_eff=c, bic=b, bic_white=b_white)


@dataclass
class CloseLoopResult:
    """Everything a close-the-loop run found: the scored fits, the verdict
    (``identified_effect``), the augmented model, the noise model and the analysis (report.json is
    :meth:`to_dict`)."""

    test_id: str
    n_residuals: int
    baseline: Fitted
    candidates: list[Fitted]
    discrepancy: Fitted
    nested: Fitted | None
    """Best library effect + the spline discrepancy (the adequacy test); None without one."""
    nested_shape: dict[str, Any] | None
    identified_effect: dict[str, Any]
    augmented: Fitted
    projection: dict[str, Any]
    analysis: dict[str, Any]
    discrepancy_shape: dict[str, Any]
    target: fit.Target = field(repr=False)
    wall_s: float = 0.0
    start_search: fit.StartSearch | None = None
    """The baseline's start search (None: a start was given or the search is off)."""
    noise: NoiseModel | None = None
    """The noise model every BIC of the selection uses."""
    line: str = "lumped"

    def to_dict(self) -> dict[str, Any]:
        """The report.json content: the baseline, every scored fit (library candidates, the
        discrepancy, the nested fit), the noise model, line, verdict, augmented model, the
        projection and the shapes (private entries dropped), the analysis, wall time and the
        start search.

        Returns:
            A dict: "flight", "baseline" (rms, parameters: the base values, bic, chi2),
            "candidates" (:meth:`Fitted.to_dict` of each library candidate, the discrepancy and
            the nested fit), "noise_model", "line", "identified_effect", "augmented" (rms,
            parameters: base and effect values, name), "n_residuals", "projection",
            "analysis", "discrepancy_shape", "nested_shape", "wall_s" (s) and "start_search".
        """

        def fd(f: Fitted) -> dict[str, Any]:
            return {"rms": f.rms, "parameters": f.base_values | f.parameters}

        proj = {
            k: {kk: vv for kk, vv in d.items() if not kk.startswith("_")}
            for k, d in self.projection.items()
        }
        return {
            "flight": self.test_id,
            "baseline": fd(self.baseline) | {"bic": self.baseline.bic, "chi2": self.baseline.chi2},
            "candidates": [
                c.to_dict()
                for c in self.candidates
                + [self.discrepancy]
                + ([self.nested] if self.nested is not None else [])
            ],
            "noise_model": None if self.noise is None else self.noise.to_dict(),
            "line": self.line,
            "identified_effect": self.identified_effect,
            "augmented": fd(self.augmented) | {"name": self.augmented.name},
            "n_residuals": self.n_residuals,
            "projection": proj,
            "analysis": json_safe(self.analysis),
            "discrepancy_shape": _public(self.discrepancy_shape),
            "nested_shape": _public(self.nested_shape),
            "wall_s": self.wall_s,
            "start_search": None if self.start_search is None else self.start_search.to_dict(),
        }


def _public(d):
    """``d`` without its private (underscore) entries, recursively (work arrays)."""
    if isinstance(d, dict):
        return {k: _public(v) for k, v in d.items() if not str(k).startswith("_")}
    return d


def _chi2(ev, w):
    r = w * ev.e
    return float(r @ r)

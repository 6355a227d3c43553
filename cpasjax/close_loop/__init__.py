"""Close the loop (GitHub issue 5): residual -> missing effect -> add it -> error before and after.

Pieces:

* **Extended residual** (:func:`evaluate_ext`): the fit residual of :mod:`cpasjax.fit` (same
  :class:`fit.Target`, sigmas, masks, INVALID_PENALTY) as a function of an extended vector
  ``v`` = (9 base parameters in fit's unconstrained space, :data:`N_EFF` effect coordinates). An
  effect coordinate is the physical effect value divided by its scale (:data:`EFFECT_SCALES`).
  The Jacobian is ``jacfwd`` of ``c -> e(v0 + D c)`` with ``D`` a (N_ALL, :data:`K`) *data*
  argument selecting the free directions (unused columns zero), so ONE compiled function serves
  the baseline, every library candidate, the spline discrepancy, and synthetic truths (an
  all-zero :class:`Effects` pytree is always passed).
* **LM** (:func:`lm`): Marquardt-scaled Levenberg-Marquardt over any direction set, with optional
  ridge rows on the spline weights; effect values are clipped into the EFFECT_PARAMS bounds.
* **Residual analysis** (:func:`analyse`): per channel and time segment (locked, deck, tip-off
  window around ramp clear, free mated to separation command, to physical separation, separated)
  where the weighted residual concentrates; the dominant frequency of the q residual; for every
  library candidate the Gauss-Newton predicted chi^2 reduction of adding its amplitude columns to
  the base Jacobian (projection of the baseline residual), plus a BET time-offset diagnostic.
* **Discrepancy**: a 10-weight B-spline pitch moment and a 10-weight B-spline body-z normal force
  fitted jointly with the base, ridge priors ``w_k ~ N(0, SPLINE_PRIOR_LBF_FT^2)`` and
  ``N(0, FORCE_PRIOR_LBF^2)``; its effective dof is trace((A + R)^-1 A) over the spline columns.
  The one compiled function serves it, :data:`K` tangent columns at a time (:func:`evaluate_ext`).
* **Model selection** (:func:`close_loop`, :func:`_decide`): every library candidate is refitted
  to the LM's convergence criteria (from the Gauss-Newton projection and, where the cost is flat
  at zero, from non-zero starts). BIC = chi^2_eff + k ln N_eff under the residuals' own noise
  model (:class:`NoiseModel`: per-channel integrated autocorrelation of what the discrepancy
  leaves, the estimator of the honest sigmas), not with every residual counted as independent.
  The best library effect is named when it lowers that BIC by more than BIC_MARGIN, is
  physically significant (amplitude >= SIGNIFICANCE_SIGMA honest sigmas from zero, and removes
  >= MIN_EXCESS_SHARE of the pitch-rate error in excess of the sensor noise) *and* is adequate:
  the discrepancy fitted on top of it (nested, fitted from both of its parts, the better kept) does
  not lower the BIC by more than BIC_MARGIN again, or, for a time-localised effect, when it is
  the larger part of what the nested fit gains (then qualified: its profile differs from the
  library form, or unattributed structure remains outside its window; :func:`_decide`).
  "ambiguous" when another supported library effect comes within BIC_MARGIN of the one that would
  be named (the data do not tell them apart: neither is named); "unattributed" when the
  discrepancy (alone or on top of the best library effect) is supported and significant but no
  library effect is adequate; "none" otherwise.

Modules (every public name is re-exported here): ``coords`` (the extended vector v), ``residual``
(the compiled residual + Jacobian), ``refit`` (LM over a direction set), ``analysis`` (residual
analysis, projection), ``options`` (CloseLoopOptions, Fitted, CloseLoopResult), ``stats`` (the
honest covariance; noise model and excess share: :mod:`cpasjax.inference.stats`),
``candidates`` (candidate refits: projected and ladder starts, command-frame search,
significance), ``discrepancy`` (the spline discrepancy),
``selection`` (the verdict as a pure function, :func:`_decide`), ``loop`` (the orchestrator,
:func:`close_loop`), ``effect_fit`` (a reconstruction with one library effect),
``synthetic_data`` (same-model synthetic flights)."""

from __future__ import annotations

from ..inference.stats import (  # noqa: F401
    NoiseModel,
    excess_share,
    noise_model,
    q_noise_dps,
    white_noise_model,
)
from ..model.effects import EFFECT_PARAMS, LIBRARY  # noqa: F401 (the library, for callers)
from .analysis import (  # noqa: F401
    _gn_reduction,
    _time_shift_column,
    analyse,
    project_candidates,
    project_effect,
    rms,
    seg_len,
    segments,
)
from .candidates import (  # noqa: F401
    FLAT_START,
    FLAT_STEP,
    _effect_fitted,
    _fmt_shape,
    _frame_searched,
    _ladder_refit,
    _refit_with,
    _ridge_gn_start,
    _usable,
    _width_refit,
    amplitude_significance,
    is_supported,
    ladder_starts,
    spline_shape,
    width_starts,
)
from .coords import (  # noqa: F401
    _BOUNDS,
    _COORDS,
    _DEFAULT_EFF,
    _FIELD_BOUNDS,
    _SCALE,
    BIC_MARGIN,
    CATEGORY,
    DEFAULT_EFFECT_VALUES,
    DISC_IDX,
    EFFECT_SCALES,
    EVIDENCE_EFFECT,
    FORCE_IDX,
    FORCE_PRIOR_LBF,
    MIN_EXCESS_SHARE,
    N_ALL,
    N_BASE,
    N_EFF,
    SIGNIFICANCE_SIGMA,
    SPLINE_IDX,
    SPLINE_PRIOR_LBF_FT,
    TIPOFF_HALF_WINDOW_S,
    K,
    _coord_index,
    _default_eff_values,
    amplitude_indices,
    effect_indices,
    effects_from_values,
    values_dict,
    width_indices,
)
from .discrepancy import (  # noqa: F401
    PROFILE_SHARE,
    _fit_discrepancy,
    active_window_s,
    chi2_gain,
    window_share,
)
from .effect_fit import (  # noqa: F401
    EffectFit,
    _baseline_fit,
    _start_v,
    effect_cost_profile,
    fit_with_effect,
)
from .loop import (  # noqa: F401
    close_loop,
)
from .options import (  # noqa: F401
    CloseLoopOptions,
    CloseLoopResult,
    Fitted,
    _chi2,
    _public,
    _score,
)
from .refit import (  # noqa: F401
    LMResult,
    _ridge,
    disc_prior,
    lm,
)
from .residual import (  # noqa: F401
    _TRACES,
    _clip_effects,
    _evaluate_ext,
    _residual_c,
    bind_target,
    evaluate_ext,
    initial_v,
    make_ext_problem,
    trace_count,
)
from .selection import (  # noqa: F401
    _decide,
    _fmt_rms,
    _select,
    ambiguous_effect,
)
from .stats import (  # noqa: F401
    _base_values,
    _coord_names_scales,
    effect_covariance,
)
from .synthetic_data import (  # noqa: F401
    synthetic_with_effect,
)

__all__ = [
    "BIC_MARGIN",
    "CloseLoopOptions",
    "CloseLoopResult",
    "EVIDENCE_EFFECT",
    "EffectFit",
    "EFFECT_SCALES",
    "FORCE_PRIOR_LBF",
    "MIN_EXCESS_SHARE",
    "NoiseModel",
    "SIGNIFICANCE_SIGMA",
    "SPLINE_PRIOR_LBF_FT",
    "ambiguous_effect",
    "amplitude_significance",
    "analyse",
    "bind_target",
    "close_loop",
    "effect_cost_profile",
    "effects_from_values",
    "evaluate_ext",
    "fit_with_effect",
    "lm",
    "make_ext_problem",
    "noise_model",
    "synthetic_with_effect",
]

"""Model selection as a pure function of the scored fits (_decide) and its stage (_select)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from ..inference.stats import excess_share
from ..io.atomic import json_safe
from ..model.effects import (
    EFFECT_PARAMS,
)
from .candidates import _fmt_shape, is_supported
from .coords import CATEGORY
from .discrepancy import PROFILE_SHARE, _fit_discrepancy, active_window_s, window_share
from .options import CloseLoopResult, _score

if TYPE_CHECKING:
    from .options import CloseLoopOptions, Fitted


def _decide(
    baseline: Fitted,
    disc: Fitted,
    best: Fitted | None,
    nested: Fitted | None,
    opt: CloseLoopOptions,
    profile_share: float = 0.0,
    localised: bool = False,
    tied: bool = False,
) -> str:
    """The verdict as a pure function of the scored fits: "library" (``best`` is named),
    "library_profile" (``best`` is named, but its time profile differs from the library form:
    the nested spline finds supported structure, >= PROFILE_SHARE of its gain, ``profile_share``,
    inside the effect's own active window), "library_remainder" (``best``, a time-localised
    effect, is named, and the nested spline finds further structure mostly outside the effect's
    window, which no library effect explains), "unattributed" (structure is there, no library
    effect explains it) or "none".

    A library effect is named when it lowers the BIC by more than the margin, is physically
    significant (:func:`is_supported`), and is adequate: the discrepancy fitted on top of it
    (``nested``) does not lower the BIC by more than the margin again. The discrepancy alone
    counts as structure when it lowers the BIC by more than the margin and removes the stated
    share of the excess pitch-rate error. Where the nested spline does lower the BIC again, a
    time-localised effect (``localised``: it has an active window) is still named when it is
    the larger part (its own BIC gain over the baseline exceeds the nested spline's further
    gain): inside its window the remainder is its profile, outside it a separate, unattributed
    finding. An effect that acts over the whole flight (offsets, sensor terms) leaves no such
    split: the verdict stays "unattributed".

    "ambiguous": the effect would be named, but another supported library effect (``tied``)
    comes within the BIC margin of it - the data do not tell the two apart, so neither is named.
    """
    lib_ok = best is not None and is_supported(baseline, best, opt)
    disc_ok = (
        baseline.bic - disc.bic > opt.bic_margin
        and disc.significance.get("excess_q_share", 0.0) >= opt.min_excess_share
    )
    named = None
    if lib_ok and nested is not None and best.bic - nested.bic <= opt.bic_margin:
        named = "library"
    elif lib_ok and nested is not None and profile_share >= PROFILE_SHARE:
        named = "library_profile"
    elif (
        lib_ok
        and nested is not None
        and localised
        and baseline.bic - best.bic > best.bic - nested.bic
    ):
        named = "library_remainder"
    if named is not None:
        return "ambiguous" if tied else named
    if disc_ok or lib_ok:
        return "unattributed"
    return "none"


def ambiguous_effect(
    baseline: Fitted, best: Fitted, rivals: list[Fitted], nested: Fitted | None, margin: float
) -> dict:
    """The identified-effect record of an "ambiguous" verdict: ``best`` and the supported
    ``rivals`` within ``margin`` of its BIC, each with its parameters and significance; the
    augmented model is ``best`` (the lowest BIC), none of them is named.

    Arguments:
        baseline: the scored baseline fit.
        best: the supported library fit of the lowest BIC.
        rivals: the other supported library fits within ``margin`` of ``best``'s BIC.
        nested: the discrepancy fitted on top of ``best`` (None: not fitted).
        margin: the BIC margin (:attr:`CloseLoopOptions.bic_margin`).

    Returns:
        The record for :attr:`CloseLoopResult.identified_effect`: "name" ("ambiguous"),
        "candidates" (names), "parameters" and "significance" (name -> each fit's),
        "description", "category" (None), "delta_bic" (baseline - best), "best_library",
        "augmented_model" (best's name), and "nested_discrepancy_delta_bic" (best - nested)
        with a nested fit.
    """
    tied = [best, *rivals]
    ident = {
        "name": "ambiguous",
        "candidates": [c.name for c in tied],
        "parameters": {c.name: c.parameters for c in tied},
        "description": "supported library effects that the data do not tell apart: "
        + ", ".join(f"{c.name} (BIC {c.bic:.1f})" for c in tied)
        + f", within the margin {margin:g} of each other; none is named",
        "category": None,
        "delta_bic": baseline.bic - best.bic,
        "significance": {c.name: c.significance for c in tied},
        "best_library": best.name,
        "augmented_model": best.name,
    }
    if nested is not None:
        ident["nested_discrepancy_delta_bic"] = best.bic - nested.bic
    return ident


def _select(
    target, problem, opt, w, lnN, noise, sigma_q, baseline, disc, shape, cands, lm_say, extra
) -> CloseLoopResult:
    say = opt.say
    say("stage 5/5: model selection (BIC under the noise model), significance, adequacy")
    signif = [c for c in cands if is_supported(baseline, c, opt)]
    best_any = min(cands, key=lambda c: c.bic) if cands else None
    best = min(signif, key=lambda c: c.bic) if signif else best_any
    d_disc = baseline.chi2 - disc.chi2
    frac = (baseline.chi2 - best.chi2) / d_disc if (best is not None and d_disc > 0) else 0.0
    nested, nested_shape = None, None
    if signif:
        # nested test: does the discrepancy still find supported structure once the best library
        # effect is in? (a library effect that mimics an outside one leaves its time signature).
        # It is fitted from both of its parts and the better end point kept.
        nested, nested_shape = _fit_discrepancy(
            problem,
            target,
            best.v,
            best.name,
            w,
            lnN,
            opt,
            lm_say,
            best.chi2,
            best.rms,
            ev_ref=best.ev,
            alt=(disc.v, shape["objective"]),
        )
        nested = _score(nested, noise, w)
        nested.significance = {
            "excess_q_share": excess_share(baseline.rms, nested.rms, sigma_q),
            "excess_q_share_over_library": excess_share(best.rms, nested.rms, sigma_q),
        }
        say(
            f"  {nested.name} (started from {nested_shape['started_from']}): chi2 "
            f"{nested.chi2:.1f} (edf {nested.k:.2f}), BIC {nested.bic:.1f} vs {best.name} "
            f"{best.bic:.1f}; " + _fmt_shape(nested_shape)
        )
    prof, win = 0.0, None
    if nested is not None:
        win = active_window_s(best.name, best.parameters, target)
        prof = window_share(nested_shape["chi2_gain"], win)
        nested_shape["active_window_s"] = win
        nested_shape["gain_share_in_active_window"] = prof
    rivals = sorted(
        (c for c in signif if c.name != best.name and c.bic - best.bic <= opt.bic_margin),
        key=lambda c: c.bic,
    )
    verdict = _decide(
        baseline,
        disc,
        best if signif else None,
        nested,
        opt,
        prof,
        localised=win is not None,
        tied=bool(rivals),
    )
    if verdict in ("library_profile", "library_remainder"):
        d_nested = best.bic - nested.bic
        if verdict == "library_profile":
            qualifier = {"profile": "differs from the library form"}
            why = (
                f"; its time profile differs from the library form: the spline on top of it "
                f"lowers the BIC by {d_nested:.0f} with {prof:.0%} of its gain inside the "
                "effect's window; recovered profile = library form + spline "
            )
        else:
            qualifier = {"remainder": "unattributed structure outside the effect's window"}
            why = (
                f"; beside it, structure no library effect explains: the spline on top of it "
                f"lowers the BIC by {d_nested:.0f} (the effect itself by "
                f"{baseline.bic - best.bic:.0f}), {1.0 - prof:.0%} of that gain outside the "
                f"effect's window {win[0]:+.2f}..{win[1]:+.2f} s t-RC; spline "
            )
        ident = {
            "name": best.name,
            **qualifier,
            "parameters": best.parameters,
            "description": EFFECT_PARAMS[best.name][3] + why + _fmt_shape(nested_shape),
            "category": CATEGORY[best.name],
            "delta_bic": baseline.bic - nested.bic,
            "significance": best.significance,
            "fraction_of_discrepancy": frac,
            "nested_discrepancy_delta_bic": d_nested,
            "gain_share_in_active_window": prof,
            "augmented_model": nested.name,
        }
        aug = nested
    elif verdict == "library":
        ident = {
            "name": best.name,
            "parameters": best.parameters,
            "description": EFFECT_PARAMS[best.name][3],
            "category": CATEGORY[best.name],
            "delta_bic": baseline.bic - best.bic,
            "significance": best.significance,
            "fraction_of_discrepancy": frac,
            "nested_discrepancy_delta_bic": best.bic - nested.bic,
        }
        aug = best
    elif verdict == "ambiguous":
        ident, aug = ambiguous_effect(baseline, best, rivals, nested, opt.bic_margin), best
    elif verdict == "unattributed":
        pool = [m for m in (disc, nested) if m is not None]
        aug = min(pool, key=lambda m: m.bic)
        sh = shape if aug is disc else nested_shape
        why = ""
        if signif:
            why = (
                f" ({best.name} takes {frac:.0%} of the discrepancy's chi2 reduction but leaves "
                f"structure the spline still fits: BIC -{best.bic - nested.bic:.0f})"
            )
        elif best_any is not None and baseline.bic - best_any.bic > opt.bic_margin:
            why = (
                f" ({best_any.name} lowers the BIC but is not significant: "
                f"z {best_any.significance.get('z', float('nan')):.1f}, excess q share "
                f"{best_any.significance.get('excess_q_share', 0.0):.0%})"
            )
        ident = {
            "name": "unattributed",
            "parameters": aug.parameters,
            "description": "no library effect explains the residual"
            + why
            + "; generic spline "
            + _fmt_shape(sh),
            "category": CATEGORY["spline_discrepancy"],
            "delta_bic": baseline.bic - aug.bic,
            "fraction_of_discrepancy": frac,
            "best_library": best.name if best else None,
            "augmented_model": aug.name,
        }
        if nested is not None:
            ident["nested_discrepancy_delta_bic"] = best.bic - nested.bic
    else:
        ident = {
            "name": "none",
            "parameters": {},
            "description": "no effect is both supported (BIC under the residuals' noise model) "
            "and physically significant: the declared model suffices",
            "category": None,
            "delta_bic": 0.0,
        }
        aug = baseline
    say(f"  identified effect: {ident['name']}; augmented rms " + _fmt_rms(aug.rms))
    return CloseLoopResult(
        test_id=target.test_id,
        n_residuals=int(np.sum(w > 0)),
        baseline=baseline,
        candidates=cands,
        discrepancy=disc,
        nested=nested,
        nested_shape=nested_shape,
        identified_effect=json_safe(ident),
        augmented=aug,
        projection=extra["projection"],
        analysis=extra["analysis"],
        discrepancy_shape=shape,
        target=target,
        wall_s=time.perf_counter() - extra["t0"],
        start_search=extra["start_search"],
        noise=noise,
        line=extra["line"],
    )


def _fmt_rms(r: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.4g}" for k, v in r.items())

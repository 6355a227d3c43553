"""The effect library, effect by effect (parametrised over LIBRARY, diffrax test/helpers style):
every EffectSpec's fields exist on Effects with defaults inside their bounds, map to
close-the-loop coordinates and back, and switch a hook of the model on. No simulation: the hooks
are called directly, so this file compiles nothing."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from cpasjax import close_loop as cl
from cpasjax.model.dynamics import PHASE_KINDS
from cpasjax.model.effects import LIBRARY, SPECS, Effects


def _hook_outputs(eff: Effects) -> np.ndarray:
    """Every hook of the model, at a few times and in every phase kind, as one vector."""
    out = []
    ts = jnp.linspace(-2.0, 3.0, 11)
    drag = jnp.array([-1.0, 0.0])
    for t in ts:
        for kind in PHASE_KINDS:
            out += [eff.body_moment(t, kind), eff.body_normal_force(t, kind)]
            out += list(eff.chute_force(t, kind, drag))
        out += list(eff.wind_fps(t))
    q = jnp.sin(3.0 * ts)
    out += list(eff.measured_q_dps(ts, q))
    out += list(eff.attach_offset_ft()) + list(eff.cg_offset_ft())
    return np.asarray(jnp.stack([jnp.asarray(x, dtype=float) for x in out]))


@pytest.mark.parametrize("name", LIBRARY)
def test_effect_spec_fields_bounds_and_coordinates(name):
    spec = SPECS[name]
    default = Effects()
    assert spec.category and spec.description and spec.fields
    assert any(f.amplitude for f in spec.fields), "an effect needs a field that sizes it"
    for f in spec.fields:
        d = np.atleast_1d(np.asarray(getattr(default, f.name), dtype=float))
        assert d.size == f.size, (f.name, d.size, f.size)
        lo, hi = f.bounds
        assert lo < hi and f.scale > 0.0
        assert np.all((lo <= d) & (d <= hi)), (f.name, d, f.bounds)
        if f.amplitude:
            assert np.all(d == 0.0), f"{f.name}: an amplitude is off (0) by default"
    # coordinates: one per field component, amplitudes among them, and back to the same Effects
    idx = cl.effect_indices(name)
    assert len(idx) == sum(f.size for f in spec.fields)
    assert set(cl.amplitude_indices(name)) <= set(idx)
    assert name in cl.CATEGORY
    v = cl.initial_v(np.zeros(cl.N_BASE))
    v[idx] += 0.5
    back = cl.values_dict(v, name)
    eff = cl.effects_from_values(v[cl.N_BASE :] * cl._SCALE)
    for f in spec.fields:
        np.testing.assert_allclose(np.atleast_1d(back[f.name]), np.atleast_1d(getattr(eff, f.name)))


@pytest.mark.parametrize("name", LIBRARY)
def test_effect_switches_a_hook_on_and_zero_is_the_declared_model(name):
    """Its amplitude at one coordinate scale changes some hook output; at zero (with the other
    fields at their defaults) every hook equals the declared model's."""
    spec = SPECS[name]
    base = _hook_outputs(Effects())
    on = {}
    for f in spec.fields:
        if f.amplitude:
            on[f.name] = jnp.full((f.size,), f.scale) if f.size > 1 else jnp.asarray(f.scale)
    changed = _hook_outputs(Effects(**on))
    assert np.max(np.abs(changed - base)) > 0.0, f"{name} at its scale changes no hook"
    # the declared model: the sensor model is the identity, no extra force, moment or offset
    q = np.sin(3.0 * np.linspace(-2.0, 3.0, 11))
    np.testing.assert_allclose(base[-(11 + 4) : -4], q, atol=1e-12)
    assert np.all(base[:-15] == 0.0) and np.all(base[-4:] == 0.0)

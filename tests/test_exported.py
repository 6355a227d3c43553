"""The traced-program store (cpasjax.exported): a second process loads the program instead of
tracing it and gets bit-identical results; static arguments and shapes are part of the key (values,
not object identity); an unreadable file is rebuilt; a release of every executable frees memory
map areas and the programs come back from the store; calls under a transformation and programs
that cannot be exported (host callbacks) go through plain filter_jit with the same results."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import cpasjax
    from cpasjax import exported
    import diffrax, jax, jax.numpy as jnp

    @exported.cached_jit(name="test-decay")
    def solve(y0, ts, rate, label):
        term = diffrax.ODETerm(lambda t, y, a: -rate * y)
        sol = diffrax.diffeqsolve(
            term, diffrax.Tsit5(), 0.0, 2.0, 0.01, y0,
            saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-8),
            event=diffrax.Event(lambda t, y, a, **k: y[0] < 0.3),
        )
        return {"ys": sol.ys, "t_end": sol.ts[-1], "label": label}

    y0 = jnp.array([1.0, 2.0])
    ts = jnp.linspace(0.0, 1.0, 11)
    out = {}
    for name, args in [
        ("a", (y0, ts, 2.0, "x")),
        ("a_new_values", (y0 * 1.5, ts + 0.1, 2.0, "x")),  # same key: from memory
        ("b_static", (y0, ts, 3.0, "x")),  # another static argument: another program
        ("c_shape", (y0, jnp.linspace(0.0, 1.0, 7), 2.0, "y")),  # another shape
    ]:
        r = solve(*args)
        out[name] = {"ys": [float(v) for v in r["ys"].ravel()], "t_end": float(r["t_end"]),
                     "label": r["label"]}
    g = jax.grad(lambda s: solve(y0 * s, ts, 2.0, "x")["ys"][2, 0])(1.0)  # under a trace
    out["grad"] = float(g)
    before = exported.map_areas()[0]
    freed = exported.release_if_crowded(0.0)  # free every executable now
    after = exported.map_areas()[0]
    again = solve(y0, ts, 2.0, "x")  # from the store (and the XLA cache) again
    out["release"] = {"freed": freed, "areas_freed": before - after,
                      "same": [float(v) for v in again["ys"].ravel()] == out["a"]["ys"]}
    out["stats"] = exported.STATS
    print("RESULT " + json.dumps(out))
    """
)


def _run(tmp_path, **env):
    e = dict(os.environ)
    e.pop("JAX_COMPILATION_CACHE_DIR", None)
    e.pop("CPASJAX_NO_EXPORT_CACHE", None)
    e.update(CPASJAX_CACHE_DIR=str(tmp_path / "xla"), **env)
    script = tmp_path / "script.py"
    script.write_text(SCRIPT)
    p = subprocess.run(
        [sys.executable, str(script)], env=e, capture_output=True, text=True, timeout=600
    )
    assert p.returncode == 0, p.stderr[-3000:]
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    return {**json.loads(line[len("RESULT ") :]), "stderr": p.stderr}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exported")
    first = _run(tmp, EQX_ON_ERROR="nan")
    second = _run(tmp, EQX_ON_ERROR="nan")
    progs = sorted((tmp / "exported").glob("test-decay-*.jaxexport"))
    progs[0].write_bytes(b"not a program")
    third = _run(tmp, EQX_ON_ERROR="nan")
    raising = _run(tmp, EQX_ON_ERROR="raise")  # diffrax's error checks become host callbacks
    return first, second, third, raising, progs


def _values(r):
    return {k: v for k, v in r.items() if k not in ("stats", "release", "stderr")}


def test_second_process_loads_and_matches_bit_for_bit(runs):
    first, second, _, _, progs = runs
    assert first["stats"]["built"] == 3 and first["stats"]["loaded"] == 1  # 1: after release
    assert first["stats"]["memory"] == 1  # the second call with new values, same shapes
    assert first["stats"]["bypassed"] >= 1  # the call under jax.grad
    assert len(progs) == 3
    assert second["stats"]["built"] == 0 and second["stats"]["loaded"] == 4
    assert _values(second) == _values(first)  # floats through json repr: exact
    # the compile is announced (and timed) where it happens, not where the program is loaded
    compiling = [ln for ln in first["stderr"].splitlines() if ln.startswith("compiling test-decay")]
    assert len(compiling) == 3, first["stderr"]
    assert first["stderr"].count("test-decay compiled in ") == 3
    assert "compiling" not in second["stderr"], second["stderr"]


def test_values_are_right(runs):
    import math

    first = runs[0]
    # y' = -k y: exact solution at the saved times, to the solver tolerance
    for key, y0, t_shift, k, n in [("a", 1.0, 0.0, 2.0, 11), ("a_new_values", 1.5, 0.1, 2.0, 11)]:
        ts = [t_shift + i / (n - 1) for i in range(n)]
        ys = first[key]["ys"][0::2]
        t_event = math.log(y0 / 0.3) / k
        for t, y in zip(ts, ys, strict=True):
            if t <= t_event:
                assert y == pytest.approx(y0 * math.exp(-k * t), rel=1e-6)
    assert first["a"]["label"] == "x" and first["c_shape"]["label"] == "y"
    assert len(first["c_shape"]["ys"]) == 14
    assert first["b_static"]["ys"][2] == pytest.approx(math.exp(-3.0 * 0.1), rel=1e-6)
    # d y(0.2) / d s for y0 = s [1, 2]: exp(-k 0.2)
    assert first["grad"] == pytest.approx(math.exp(-0.4), rel=1e-6)


def test_release_frees_map_areas_and_programs_reload(runs):
    for r in runs[:3]:
        assert r["release"]["freed"] and r["stats"]["released"] == 1
        assert r["release"]["areas_freed"] > 100  # XLA:CPU maps each kernel separately
        assert r["release"]["same"]


def test_unreadable_program_is_rebuilt(runs):
    first, _, third, _, _ = runs
    assert third["stats"]["built"] == 1 and third["stats"]["loaded"] == 3
    assert _values(third) == _values(first)


def test_program_with_host_callbacks_falls_back_to_filter_jit(runs):
    first, _, _, raising, _ = runs
    assert raising["stats"]["built"] == 0 and raising["stats"]["loaded"] == 0
    assert _values(raising) == _values(first)


def test_key_depends_on_values_not_on_object_identity():
    import equinox as eqx
    import jax
    import numpy as np

    from cpasjax import exported

    f = exported.CachedJit(lambda *a: a, "test-key")

    def key(*args):
        dyn, static = eqx.partition((args, {}), eqx.is_array)
        leaves, dyn_def = jax.tree_util.tree_flatten(dyn)
        return f._key(static, dyn_def, leaves)

    s, t = "standard" * 3, "".join(["standard"] * 3)  # equal strings, two objects
    x = np.zeros(3)
    assert s is not t and key(x, s, s) == key(x, s, t)
    assert key(x, s, 1.0) != key(x, s, 2.0)  # a static value
    assert key(x, s) != key(np.zeros(4), s)  # a shape
    assert key(x) != key(x.astype(np.float32))  # a dtype

    class Outside:  # a class whose code is not in the key: no disk program
        pass

    try:
        key(x, Outside())
    except exported._Uncacheable:
        pass
    else:
        raise AssertionError("a class from outside the package must not be keyed")

"""Traced programs kept on disk, so that a new process neither traces nor compiles them again.

The persistent XLA cache (:mod:`cpasjax.cache`) stores compiled executables, but jax looks them
up by the lowered program, so every new process first traces the simulator in Python (six
``diffeqsolve`` calls with events: ~25 s) before the cache is consulted. :func:`cached_jit` is
``eqx.filter_jit`` plus a disk store of the traced program (``jax.export``, StableHLO): a
process that finds the program on disk deserialises it (milliseconds) and the XLA cache then
supplies the executable.

- Key: a digest of the function's name, this package's source files, the versions of jax,
  jaxlib, equinox, diffrax, optimistix, lineax and numpy, the backend, x64, ``EQX_ON_ERROR``,
  the static part of the arguments (``eqx.partition(args, eqx.is_array)``; everything that is
  not an array: configurations, options, line networks, Python numbers) and the shapes and
  dtypes of the array part (a weakly typed array, ``jnp.asarray(3.0)``, is made strong first:
  the same program serves it). A changed source file, option or shape is a new key, never
  a stale program.
- Only functions and classes of this package, the standard library and
  jax/numpy/equinox/diffrax/optimistix/lineax may appear in the static part (their code is in
  the key); anything else (a user's callback or Module subclass), a call
  under a jax transformation (tracers in the arguments) and a program that cannot be exported
  (host callbacks: ``EQX_ON_ERROR=raise``) run through plain ``eqx.filter_jit``.
- Folder: ``exported/`` beside the XLA cache folder (``cpasjax.cache``); off with the XLA cache
  (``--no-cache``, ``CPASJAX_NO_CACHE=1``) or with ``CPASJAX_NO_EXPORT_CACHE=1`` alone.
  Files are written atomically; an unreadable file is replaced; the store keeps the
  ``MAX_PROGRAMS`` most recently used programs.
"""

from __future__ import annotations

import functools
import gc
import hashlib
import importlib.metadata
import io
import os
import pickle
import platform
import sys
import time
import types
import weakref
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from . import log as _log
from .cache import cache_disabled_by_env, default_cache_dir
from .io.atomic import atomic_write

ENV_OFF = "CPASJAX_NO_EXPORT_CACHE"
SUFFIX = ".jaxexport"
CROWDED_FRACTION = 0.5  # of vm.max_map_count (release_if_crowded)
MAX_PROGRAMS = 256  # ~0.5-5 MB each; the least recently used beyond this are deleted
_TRUSTED_MODULES = frozenset(
    {"cpasjax", "jax", "jaxlib", "numpy", "equinox", "diffrax", "optimistix", "lineax", "builtins"}
)
_VERSIONED = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax", "numpy")

#: Counts per process: programs built (traced + exported + stored), loaded from disk, reused from
#: memory, calls that went through plain filter_jit (see module doc), and releases of every
#: compiled executable (release_if_crowded).
STATS = {"built": 0, "loaded": 0, "memory": 0, "bypassed": 0, "released": 0}
_INSTANCES: weakref.WeakSet = weakref.WeakSet()


class _Uncacheable(Exception):
    pass


class _KeyPickler(pickle.Pickler):
    """Pickles the static arguments for the key; refuses code whose source is not in the key."""

    def reducer_override(self, obj):
        if isinstance(obj, (types.FunctionType, types.MethodType, type)):
            mod = (getattr(obj, "__module__", None) or "").split(".")[0]
            if mod not in _TRUSTED_MODULES and mod not in sys.stdlib_module_names:
                raise _Uncacheable(f"{obj!r} is defined outside the package")
        return NotImplemented


def _static_bytes(obj) -> bytes:
    buf = io.BytesIO()
    pickler = _KeyPickler(buf, protocol=4)
    pickler.fast = True  # no memo: equal values give equal bytes whatever objects they share
    try:
        pickler.dump(obj)
    except (pickle.PicklingError, TypeError, AttributeError) as exc:
        raise _Uncacheable(str(exc)) from exc
    return buf.getvalue()


def _code_bytes(code: types.CodeType) -> bytes:
    """A function's bytecode, names and constants (marshal's output depends on refcounts)."""
    parts = [code.co_code, repr((code.co_names, code.co_varnames, code.co_freevars)).encode()]
    for c in code.co_consts:
        parts.append(_code_bytes(c) if isinstance(c, types.CodeType) else repr(c).encode())
    return b"|".join(parts)


@functools.lru_cache(maxsize=1)
def _environment_digest() -> str:
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    for dist in _VERSIONED:
        try:
            h.update(f"{dist}={importlib.metadata.version(dist)}".encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(f"{dist}=none".encode())
    h.update(platform.machine().encode())
    return h.hexdigest()


# taken when the package is imported: a source file edited while a process runs must not file
# that process's (older) programs under the new source's key
_environment_digest()


def enabled() -> bool:
    """The store is in use: the XLA cache is on (:mod:`cpasjax.cache`) and not turned off.

    Returns:
        True where neither ``CPASJAX_NO_EXPORT_CACHE`` nor ``CPASJAX_NO_CACHE`` turns it off
        and jax has the compilation cache enabled with a folder set; else False.
    """
    off = os.environ.get(ENV_OFF, "").strip().lower() not in ("", "0", "false", "no")
    return not (
        off
        or cache_disabled_by_env()
        or not jax.config.jax_enable_compilation_cache
        or not jax.config.jax_compilation_cache_dir
    )


def store_dir() -> Path:
    """``exported/`` beside the XLA cache folder in use (or the default one).

    Returns:
        The folder, a :class:`~pathlib.Path` (not created here): ``exported`` beside an XLA
        folder named ``xla``, else inside it.
    """
    xla = jax.config.jax_compilation_cache_dir
    base = Path(xla).expanduser() if xla else default_cache_dir()
    return base.parent / "exported" if base.name == "xla" else base / "exported"


def _prune(folder: Path, keep: int = MAX_PROGRAMS) -> None:
    """Delete all but the ``keep`` most recently used programs (and their tree files)."""
    progs = sorted(folder.glob(f"*{SUFFIX}"), key=lambda f: f.stat().st_mtime, reverse=True)
    for f in progs[keep:]:
        for g in (f, f.with_suffix(".tree")):
            try:
                g.unlink()
            except OSError:
                pass


def map_areas() -> tuple[int, int] | None:
    """(memory map areas this process uses, the kernel's limit ``vm.max_map_count``); None where
    /proc does not tell.

    Returns:
        (used, limit), ints, or None (no readable /proc, e.g. not Linux).
    """
    try:
        with open("/proc/self/maps", "rb") as fh:
            used = sum(1 for _ in fh)
        with open("/proc/sys/vm/max_map_count") as fh:
            limit = int(fh.read())
    except (OSError, ValueError):
        return None
    return used, limit


def release_if_crowded(fraction: float = CROWDED_FRACTION) -> bool:
    """Free every compiled executable (``jax.clear_caches`` and the programs in memory here)
    when this process uses more than ``fraction`` of its memory map areas.

    XLA:CPU maps each compiled kernel separately (~2,200 areas for the massless simulator, ~5,000
    for a lumped fit's residual + Jacobian) and keeps them while the executable is cached; the
    kernel's default limit is 65,530, and the next compile beyond it aborts the process ("LLVM
    ERROR: Unable to allocate section memory"). A long process (a coverage study, a test
    session) that compiles many programs therefore frees them all now and then: those it calls
    again are reloaded from the store and the XLA cache. Called before every new program of a
    :class:`CachedJit`; returns whether it freed anything.

    Arguments:
        fraction: threshold, a fraction of ``vm.max_map_count`` (default
            :data:`CROWDED_FRACTION`).

    Returns:
        True where it freed the executables, False where the process is below the threshold
        or /proc does not tell (:func:`map_areas`).
    """
    m = map_areas()
    if m is None or m[0] < fraction * m[1]:
        return False
    jax.clear_caches()
    for f in list(_INSTANCES):
        f._memo.clear()
    gc.collect()
    STATS["released"] += 1
    return True


def _aval(x) -> jax.ShapeDtypeStruct:
    """Shape, dtype and weak type of an argument (numpy arrays are never weak)."""
    return jax.ShapeDtypeStruct(x.shape, x.dtype, weak_type=bool(getattr(x, "weak_type", False)))


def _strong(x):
    """``x`` without its weak type (``jnp.asarray(3.0)`` is weakly typed, a flight's arrays are
    not): one value passed either way must not build a second program."""
    if getattr(x, "weak_type", False):
        return jax.numpy.asarray(x, dtype=x.dtype)
    return x


class _Entry:
    def __init__(self, exported, out_def, out_static):
        self.call = jax.jit(exported.call)
        self.out_def = out_def
        self.out_static = out_static

    def __call__(self, leaves):
        out = self.call(*leaves)
        return eqx.combine(jax.tree_util.tree_unflatten(self.out_def, out), self.out_static)


class CachedJit:
    """``eqx.filter_jit(fun)`` with the traced program on disk (see module doc)."""

    def __init__(self, fun, name: str):
        self._fun = fun
        self._jit = eqx.filter_jit(fun)
        self.name = name
        _INSTANCES.add(self)
        self._memo: dict[str, _Entry | None] = {}  # key -> entry (None: export impossible)
        functools.update_wrapper(self, fun)

    def __call__(self, *args, **kwargs):
        dyn, static = eqx.partition((args, kwargs), eqx.is_array)
        leaves, dyn_def = jax.tree_util.tree_flatten(dyn)
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            STATS["bypassed"] += 1
            return self._jit(*args, **kwargs)
        leaves = [_strong(x) for x in leaves]
        if not enabled():
            release_if_crowded()  # a new compile may follow (the store cannot tell here)
            return self._jit(*args, **kwargs)
        try:
            key = self._key(static, dyn_def, leaves)
        except _Uncacheable:
            STATS["bypassed"] += 1
            return self._jit(*args, **kwargs)
        if key in self._memo:
            entry = self._memo[key]
            if entry is None:
                STATS["bypassed"] += 1
                return self._jit(*args, **kwargs)
            STATS["memory"] += 1
            return entry(leaves)
        release_if_crowded()
        entry, t0 = self._load(key), None
        if entry is None:
            t0 = time.perf_counter()
            _log.info(f"compiling {self.name} (once: later runs load it from {store_dir()})")
            entry = self._build(key, static, dyn_def, leaves)
        self._memo[key] = entry
        if entry is None:
            STATS["bypassed"] += 1
            out = self._jit(*args, **kwargs)
        else:
            out = entry(leaves)
        if t0 is not None:
            _log.info(f"  {self.name} compiled in {time.perf_counter() - t0:.0f} s")
        return out

    def _key(self, static, dyn_def, leaves) -> str:
        h = hashlib.sha256()
        h.update(_environment_digest().encode())
        h.update(f"{self.name}|{self._fun.__module__}.{self._fun.__qualname__}".encode())
        h.update(_code_bytes(self._fun.__code__))  # its own code, also when not in the package
        h.update(
            f"{jax.default_backend()}|x64={jax.config.jax_enable_x64}|"
            f"eqx={os.environ.get('EQX_ON_ERROR', '')}".encode()
        )
        h.update(_static_bytes(static))
        h.update(_static_bytes(dyn_def))
        for a in map(_aval, leaves):
            h.update(f"{tuple(a.shape)}|{a.dtype.str}|{a.weak_type};".encode())
        return h.hexdigest()[:40]

    def _paths(self, key):
        folder = store_dir()
        return folder / f"{self.name}-{key}{SUFFIX}", folder / f"{self.name}-{key}.tree"

    def _load(self, key) -> _Entry | None:
        prog, tree = self._paths(key)
        if not (prog.exists() and tree.exists()):
            return None
        try:
            exported = jax.export.deserialize(bytearray(prog.read_bytes()))
            out_dyn, out_static = eqx.partition(pickle.loads(tree.read_bytes()), eqx.is_array)
            out_def = jax.tree_util.tree_structure(out_dyn)
            if out_def.num_leaves != len(exported.out_avals):
                return None
        except Exception:  # unreadable or from another build: rebuild and replace it
            return None
        STATS["loaded"] += 1
        try:
            os.utime(prog)  # the store keeps the most recently used programs (_prune)
        except OSError:
            pass
        return _Entry(exported, out_def, out_static)

    def _build(self, key, static, dyn_def, leaves) -> _Entry | None:
        holder = {}

        def flat(*xs):
            args, kwargs = eqx.combine(jax.tree_util.tree_unflatten(dyn_def, list(xs)), static)
            out_dyn, out_static = eqx.partition(self._fun(*args, **kwargs), eqx.is_array)
            out_leaves, holder["def"] = jax.tree_util.tree_flatten(out_dyn)
            holder["static"] = out_static
            return out_leaves

        try:
            exported = jax.export.export(jax.jit(flat))(*map(_aval, leaves))
            # the output's structure as an object with 0-d placeholders (a pickled treedef of
            # equinox modules does not survive: its MISSING sentinel is not restored)
            skeleton = jax.tree_util.tree_unflatten(
                holder["def"], [np.zeros(()) for _ in range(holder["def"].num_leaves)]
            )
            tree = pickle.dumps(eqx.combine(skeleton, holder["static"]))
            blob = exported.serialize()
        except (NotImplementedError, ValueError, TypeError, pickle.PicklingError, ImportError):
            return None  # e.g. host callbacks (EQX_ON_ERROR=raise): plain filter_jit
        prog, tree_path = self._paths(key)
        try:
            atomic_write(tree_path, lambda tmp: Path(tmp).write_bytes(tree))
            atomic_write(prog, lambda tmp: Path(tmp).write_bytes(blob))
            _prune(prog.parent)
        except OSError:
            pass  # a read-only or full disk: this process still uses the program
        STATS["built"] += 1
        return _Entry(exported, holder["def"], holder["static"])


def cached_jit(fun=None, *, name: str | None = None):
    """Decorator: :class:`CachedJit` (``@cached_jit(name="simulate")`` or ``@cached_jit``).

    Arguments:
        fun: the function to wrap; None: called with ``name`` alone, as a decorator factory.
        name: the program's name in the store's file names, its key and the log (default
            ``fun.__name__``).

    Returns:
        The :class:`CachedJit` of ``fun``, or (``fun`` None) a decorator that makes one.
    """
    if fun is None:
        return lambda f: CachedJit(f, name or f.__name__)
    return CachedJit(fun, name or fun.__name__)


__all__ = [
    "ENV_OFF",
    "STATS",
    "map_areas",
    "release_if_crowded",
    "CachedJit",
    "cached_jit",
    "enabled",
    "store_dir",
]

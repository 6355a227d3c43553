"""Persistent XLA compilation cache, on by default for the CLI and the Python API.

Compiling the simulator and the fit's residual + Jacobian takes 30-60 s on a small CPU; with the
cache a second process that runs the same function (same shapes, options and jax/XLA versions)
loads the executable from disk instead.

- Folder: ``$CPASJAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/cpasjax/xla``, else
  ``~/.cache/cpasjax/xla``. A cache folder the user already gave jax
  (``JAX_COMPILATION_CACHE_DIR`` / ``jax_compilation_cache_dir``) is respected.
- Off: ``CPASJAX_NO_CACHE=1`` in the environment, ``--no-cache`` on any CLI command, or
  :func:`disable_compilation_cache` before the first compile.
- XLA does not store an executable that contains host callbacks. equinox's runtime errors
  (``eqx.error_if``, used inside diffrax) are host callbacks unless ``EQX_ON_ERROR=nan`` is set
  before equinox is imported, so ``import cpasjax`` sets that default (an explicit value is kept).
  Nothing is lost in clarity: the simulator never relies on those errors; a failed solve is
  reported through ``Solution.status`` (max steps, NaN, an event never reached) and
  :class:`cpasjax.SolveError` names the reason.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_DIR = "CPASJAX_CACHE_DIR"
ENV_OFF = "CPASJAX_NO_CACHE"
MIN_COMPILE_TIME_S = 1.0  # executables that compile faster than this are not worth a disk entry


def set_equinox_error_default() -> None:
    """``EQX_ON_ERROR=nan`` unless set (must run before equinox is imported; see module doc)."""
    os.environ.setdefault("EQX_ON_ERROR", "nan")


def default_cache_dir() -> Path:
    """The cache folder: ``$CPASJAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/cpasjax/xla``, else
    ``~/.cache/cpasjax/xla`` (not created here).

    Returns:
        The folder, a :class:`~pathlib.Path` (``~`` expanded).
    """
    if os.environ.get(ENV_DIR):
        return Path(os.environ[ENV_DIR]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "cpasjax" / "xla"


def cache_disabled_by_env() -> bool:
    """True where ``CPASJAX_NO_CACHE`` is anything but "", "0", "false" or "no" (any case).

    Returns:
        Whether the environment turns the cache off, a bool (surrounding blanks ignored).
    """
    return os.environ.get(ENV_OFF, "").strip().lower() not in ("", "0", "false", "no")


def enable_compilation_cache(path: str | Path | None = None) -> Path | None:
    """Turn the persistent cache on (folder: ``path`` or :func:`default_cache_dir`).

    Returns the folder in use, or None where the cache is off (``CPASJAX_NO_CACHE``) or the
    folder cannot be created (then jax compiles as usual).

    Arguments:
        path: the cache folder (created where missing); None (default): a folder already set in
            jax's ``jax_compilation_cache_dir`` is kept as it is (jax's other cache settings
            untouched), else :func:`default_cache_dir`.

    Returns:
        The cache folder in use, a :class:`~pathlib.Path`, or None (cache off: see above).
    """
    import jax

    if cache_disabled_by_env():
        return None
    current = jax.config.jax_compilation_cache_dir
    if current and path is None:
        return Path(current)
    folder = Path(path) if path is not None else default_cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
    jax.config.update("jax_enable_compilation_cache", True)
    return folder


def disable_compilation_cache() -> None:
    """Turn the persistent cache off for this process (call before the first compile)."""
    import jax

    jax.config.update("jax_enable_compilation_cache", False)

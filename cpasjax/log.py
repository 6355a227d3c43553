"""Progress messages of the command line: the ``cpasjax`` logger on stderr.

Results go to stdout, progress to stderr through :data:`logger` (``-q`` warnings only, default
progress, ``-v`` details such as every Levenberg-Marquardt iteration). The Python API keeps its
own ``verbose`` / ``log`` options (they print unless given another callable); the CLI gives
them :func:`info`.
"""

from __future__ import annotations

import logging
import sys
import time

__all__ = ["configure", "debug", "info", "logger", "warning"]

logger = logging.getLogger("cpasjax")


class _Stderr(logging.Handler):
    """Writes to the ``sys.stderr`` of the moment (so a redirected or captured stream gets it)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            print(self.format(record), file=sys.stderr, flush=True)
        except Exception:  # pragma: no cover - logging's own contract
            self.handleError(record)


def configure(verbosity: int = 0) -> None:
    """-1 (``-q``): warnings only; 0: progress; >= 1 (``-v``): details too.

    Installs (or replaces) the stderr handler of the ``cpasjax`` logger and sets its level; the
    logger no longer propagates to the root logger.

    Arguments:
        verbosity: < 0: WARNING; 0: INFO (default); >= 1: DEBUG.
    """
    level = logging.WARNING if verbosity < 0 else logging.INFO if verbosity == 0 else logging.DEBUG
    for h in list(logger.handlers):
        if isinstance(h, _Stderr):
            logger.removeHandler(h)
    h = _Stderr()
    h.setFormatter(logging.Formatter("%(message)s"))
    logger.addHandler(h)
    logger.setLevel(level)
    logger.propagate = False


def _ready() -> logging.Logger:
    """The logger, configured at the default level on first use (a command function called
    without ``cli.main``, e.g. from a test or a script, still shows its progress)."""
    if not any(isinstance(h, _Stderr) for h in logger.handlers):
        configure(0)
    return logger


def info(msg: str) -> None:
    """Log ``msg`` at INFO (progress: shown unless ``-q``) on the ``cpasjax`` logger.

    Arguments:
        msg: the message, logged as it is (no %-formatting arguments).
    """
    _ready().info(msg)


def debug(msg: str) -> None:
    """Log ``msg`` at DEBUG (details: shown at ``-v``) on the ``cpasjax`` logger.

    Arguments:
        msg: the message, logged as it is (no %-formatting arguments).
    """
    _ready().debug(msg)


def warning(msg: str) -> None:
    """Log ``msg`` at WARNING (shown even at ``-q``) on the ``cpasjax`` logger.

    Arguments:
        msg: the message, logged as it is (no %-formatting arguments).
    """
    _ready().warning(msg)


class Progress:
    """A one-line progress bar on stderr (``label [#####.....] k/n, elapsed, ETA``), drawn only
    where stderr is a terminal and progress is shown (the log lines carry the same news
    elsewhere: files, CI, ``-q``). ``hide_at_debug``: not drawn at ``-v`` either (where detail
    lines report every step and a bar would break them). ``note``: text after the bar (e.g. the
    current cost). ``stream``: for tests."""

    WIDTH = 24

    def __init__(self, total: int, label: str, stream=None, hide_at_debug: bool = False):

        self.total = max(int(total), 1)
        self.label = label
        self.k = 0
        self.note = ""
        self.t0 = time.perf_counter()
        self._stream = stream
        out = self.stream
        lg = _ready()
        self.active = bool(
            getattr(out, "isatty", lambda: False)()
            and lg.isEnabledFor(logging.INFO)
            and not (hide_at_debug and lg.isEnabledFor(logging.DEBUG))
        )

    @property
    def stream(self):
        """The output stream: the one given, else the ``sys.stderr`` of the moment.

        Returns:
            The stream (a text file object).
        """
        return self._stream if self._stream is not None else sys.stderr

    def text(self) -> str:
        """The bar line: label, bar, k/n, elapsed s, ETA and the note.

        Returns:
            The line, a str (ETA "?" before the first step).
        """

        el = time.perf_counter() - self.t0
        done = int(self.WIDTH * self.k / self.total)
        eta = el / self.k * (self.total - self.k) if self.k else float("nan")
        eta_s = "?" if eta != eta else f"{eta:.0f} s"
        return (
            f"{self.label} [{'#' * done}{'.' * (self.WIDTH - done)}] {self.k}/{self.total}, "
            f"{el:.0f} s, ETA {eta_s}" + (f", {self.note}" if self.note else "")
        )

    def _draw(self) -> None:
        t = self.text()
        self._drawn = max(getattr(self, "_drawn", 0), len(t))
        print("\r" + t.ljust(self._drawn), end="", file=self.stream, flush=True)

    def update(self, n: int = 1) -> None:
        """Advance by ``n`` steps (at most to ``total``); redraw where active.

        Arguments:
            n: number of steps done since the last update (default 1).
        """
        self.k = min(self.k + n, self.total)
        if self.active:
            self._draw()

    def close(self) -> None:
        """End the bar's line where it was drawn; it is not drawn again."""
        if self.active:
            print(file=self.stream, flush=True)
            self.active = False

    def __enter__(self):
        if self.active:
            self._draw()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

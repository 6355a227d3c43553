"""The shipped flights as package data: ``cpasjax example FLIGHT DIR`` copies one out.

The seven flight folders of the repository's ``flights/`` are installed with the package
(``cpasjax/data/flights``), so a ``pip install cpasjax`` has something to run on.
"""

from __future__ import annotations

import shutil
import tempfile
from importlib import resources
from pathlib import Path

from .errors import DataError

__all__ = ["example_flights", "example_path", "copy_example"]


def _root():
    return resources.files("cpasjax").joinpath("data", "flights")


def example_flights() -> list[str]:
    """Names of the shipped flights (test ids, e.g. "CDT39").

    Returns:
        The sorted names of the package-data folders that hold a meta.json.
    """
    root = _root()
    return sorted(
        p.name for p in root.iterdir() if p.is_dir() and p.joinpath("meta.json").is_file()
    )


def example_path(name: str) -> Path:
    """The installed folder of a shipped flight (read it in place; copy it to change it).

    Arguments:
        name: the flight's name (one of :func:`example_flights`).

    Returns:
        The folder, a :class:`~pathlib.Path`.

    Raises:
        DataError: ``name`` is not a shipped flight.
    """
    names = example_flights()
    if name not in names:
        raise DataError(
            "FLIGHT", None, f"{name!r} is not a shipped flight", "one of " + ", ".join(names)
        )
    return Path(str(_root().joinpath(name)))


def copy_example(name: str, dest: str | Path) -> Path:
    """Copy the shipped flight ``name`` into the new folder ``dest`` (refused where ``dest``
    exists and is not an empty folder); the copy is written beside it and renamed, so nothing
    is half-written. Returns ``dest``.

    Arguments:
        name: the flight's name (one of :func:`example_flights`).
        dest: the folder to create (its parents are created too), str or Path.

    Returns:
        ``dest`` as a :class:`~pathlib.Path`.

    Raises:
        DataError: ``name`` is not a shipped flight, or ``dest`` exists and is not an empty
            folder.
        OSError: the copy or the rename fails (the partial copy is removed first).
    """
    src = example_path(name)
    dest = Path(dest)
    if dest.exists() and (not dest.is_dir() or any(dest.iterdir())):
        raise DataError(str(dest), None, "exists and is not an empty folder", "a new folder")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        for f in sorted(src.iterdir()):
            if f.is_file():
                shutil.copyfile(f, tmp / f.name)
        if dest.exists():
            dest.rmdir()
        tmp.rename(dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest

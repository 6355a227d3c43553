"""Executors: in process, Ray, process pool (spawn)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from ..errors import DataError
from .solve import solve_chunk

# ---------------------------------------------------------------------------------------------
# Executors: in process, Ray, process pool (spawn)
# ---------------------------------------------------------------------------------------------


def ray_available() -> bool:
    """True where ``import ray`` succeeds.

    Returns:
        bool (any exception of the import counts as no Ray).
    """
    try:
        import ray  # noqa: F401
    except Exception:  # noqa: BLE001 - any import failure means "no Ray"
        return False
    return True


class Executor:
    """Runs tasks (``solve_chunk``) and yields ``(key, result, error)`` as they complete."""

    kind = "inline"
    parallelism = 1

    def run(self, tasks: dict) -> Iterator[tuple[Any, dict | None, BaseException | None]]:
        """Run ``tasks`` (key -> task of :func:`solve_chunk`) one after the other in this process.

        Arguments:
            tasks: key -> task dict of :func:`solve_chunk` (:meth:`Setup.task`), run in the
                dict's order.

        Yields:
            ``(key, result, None)`` per task, or ``(key, None, exception)`` where it raised (the
            other tasks still run).
        """
        for key, task in tasks.items():
            try:
                yield key, solve_chunk(task), None
            except Exception as e:  # noqa: BLE001 - reported per chunk, run goes on
                yield key, None, e

    def close(self) -> None:
        """Release the executor's resources (none in process)."""
        pass


class RayExecutor(Executor):
    """Runs tasks as Ray tasks (one CPU each, no retries).

    Starts a local Ray with ``workers`` CPUs, or joins the cluster at ``address``; a Ray already
    started in this process is used as it is. ``parallelism``: the cluster's CPUs with
    ``address``, else ``workers``.
    """

    kind = "ray"

    def __init__(self, workers: int, address: str | None):
        import logging

        import ray

        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            kw = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR)
            if address:
                ray.init(address=address, **kw)
            else:
                ray.init(num_cpus=max(1, workers), **kw)
            self._started = True
        cpus = int(ray.cluster_resources().get("CPU", 1)) if address else workers
        self.parallelism = max(1, cpus)
        self._remote = ray.remote(num_cpus=1, max_retries=0)(solve_chunk)

    def run(self, tasks):
        """Submit every task; yield ``(key, result, None)`` or ``(key, None, exception)`` as
        each completes.

        Arguments:
            tasks: key -> task dict of :func:`solve_chunk` (:meth:`Setup.task`), all submitted
                at once as Ray tasks.

        Yields:
            ``(key, result, None)`` per task in completion order, or ``(key, None, exception)``
            where ``ray.get`` raised for it (the other tasks still run).
        """
        ray = self._ray
        pending = {self._remote.remote(task): key for key, task in tasks.items()}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                key = pending.pop(ref)
                try:
                    yield key, ray.get(ref), None
                except Exception as e:  # noqa: BLE001
                    yield key, None, e

    def close(self):
        """Shut Ray down where this executor started it."""
        if self._started:
            self._ray.shutdown()


class ProcessExecutor(Executor):
    """Runs tasks in a pool of ``workers`` processes started with ``spawn`` (used without Ray)."""

    kind = "process"

    def __init__(self, workers: int):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.parallelism = max(1, workers)
        self._pool = ProcessPoolExecutor(
            max_workers=max(1, workers), mp_context=multiprocessing.get_context("spawn")
        )

    def run(self, tasks):
        """Submit every task; yield ``(key, result, None)`` or ``(key, None, exception)`` as
        each completes.

        Arguments:
            tasks: key -> task dict of :func:`solve_chunk` (:meth:`Setup.task`), all submitted
                at once to the pool.

        Yields:
            ``(key, result, None)`` per task in completion order, or ``(key, None, exception)``
            where its future's ``result()`` raised (the other tasks still run).
        """
        from concurrent.futures import as_completed

        futs = {self._pool.submit(solve_chunk, task): key for key, task in tasks.items()}
        for f in as_completed(futs):
            key = futs[f]
            try:
                yield key, f.result(), None
            except Exception as e:  # noqa: BLE001
                yield key, None, e

    def close(self):
        """Shut the pool down: wait for the running tasks, cancel those not started."""
        self._pool.shutdown(wait=True, cancel_futures=True)


def make_executor(workers: int = 1, address: str | None = None, backend: str = "auto") -> Executor:
    """``workers == 1`` and no address: in process. Otherwise Ray (local with ``workers`` CPUs,
    or the cluster at ``address``), or without Ray a spawn process pool.

    That is ``backend`` "auto"; "inline" is always in process (``workers`` and ``address``
    ignored), "ray" always Ray, "process" a spawn process pool of ``workers``.

    Arguments:
        workers: number of worker processes (CPUs of a local Ray, size of the pool).
        address: Ray cluster to join (e.g. ``"auto"`` or ``"ray://head:10001"``); None: none.
        backend: "auto", "ray", "process" or "inline".

    Returns:
        :class:`Executor` (in process), :class:`RayExecutor` or :class:`ProcessExecutor`.

    Raises:
        DataError: ``backend`` "ray" or an ``address`` given and Ray is not installed, or an
            ``address`` with ``backend`` "process" (the same "Ray is not installed" message).
    """
    if backend == "inline" or (backend == "auto" and workers <= 1 and not address):
        return Executor()
    if backend in ("auto", "ray") and ray_available():
        return RayExecutor(workers, address)
    if backend == "ray" or address:
        raise DataError("--backend", "ray", "Ray is not installed", "pip install 'ray>=2.60'")
    return ProcessExecutor(workers)

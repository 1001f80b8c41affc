"""The parallel engine of tuning and sweeps: dask.distributed, local or a cluster by address.

:func:`open_client` gives a ``distributed.Client``: a LocalCluster of worker
processes on this machine (one per core unless told, one thread each, bound to
127.0.0.1, no dashboard), or, with ``scheduler="tcp://HOST:PORT"``, the
existing cluster at that address (started with ``dask scheduler`` and
``dask worker``).  Nothing else changes between the two: work is a plain,
picklable function of plain arguments returning plain data, submitted with
:meth:`Engine.map`, which returns the results in the order of the inputs
(so the same inputs give the same results whatever the number of workers) and
reports each completion to a progress callback.

Ctrl-C: :class:`Engine` routes SIGINT/SIGTERM to a flag; a map in progress
cancels what it has not started and raises :class:`Stopped` with the results
that had arrived, so a caller keeps the best found.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar

from host.base.errors import BenchError, UsageError
from host.nodes.realtime import StopFlag, stop_on_signals

LOOPBACK = "127.0.0.1"

T = TypeVar("T")
R = TypeVar("R")


class Stopped(KeyboardInterrupt):
    """The user stopped the work; ``done`` maps input index -> result of what had finished."""

    def __init__(self, done: dict[int, Any]) -> None:
        super().__init__("stopped")
        self.done = done


class EngineError(BenchError):
    """The cluster could not be started or reached (one line, for the CLI)."""


class Engine:
    """A dask client and how it was made; use :func:`open_client` to get one."""

    def __init__(self, client: Any, description: str, stop: StopFlag) -> None:
        self.client = client
        self.description = description
        self.stop = stop

    @property
    def workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    def map(
        self,
        fn: Callable[[T], R],
        items: Sequence[T],
        *,
        progress: Callable[[int, R], None] | None = None,
    ) -> list[R]:
        """``[fn(x) for x in items]`` on the cluster, in order; ``progress(i, r)`` per result."""
        from distributed import as_completed

        if self.stop:
            raise Stopped({})
        futures = self.client.map(fn, list(items), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        done: dict[int, R] = {}
        try:
            for future in as_completed(futures):
                i = index[future.key]
                try:
                    done[i] = future.result()
                except Exception:
                    if self.stop:  # Ctrl-C reaches the local workers too: they stop first
                        raise Stopped(done) from None
                    raise
                if progress is not None:
                    progress(i, done[i])
                if self.stop:
                    raise Stopped(done)
        except Stopped:
            self.client.cancel([f for f in futures if f.key not in _keys_done(done, futures)])
            raise
        return [done[i] for i in range(len(futures))]


def _keys_done(done: dict[int, Any], futures: list[Any]) -> set[Any]:
    return {futures[i].key for i in done}


@contextmanager
def open_client(*, workers: int | None = None, scheduler: str | None = None) -> Iterator[Engine]:
    """An :class:`Engine` on a LocalCluster (``workers`` processes) or on ``scheduler``."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - a dependency of the project
        raise EngineError(f"dask.distributed is not installed: {exc}") from None
    if workers is not None and workers < 1:
        raise UsageError(f"--workers must be >= 1, got {workers}")
    if scheduler is not None and workers is not None:
        raise UsageError("--workers and --scheduler exclude each other: a cluster has its own")
    with stop_on_signals(StopFlag()) as stop:
        if scheduler is not None:
            if not scheduler.startswith(("tcp://", "tls://", "inproc://")):
                raise UsageError(f"--scheduler expects tcp://HOST:PORT, got {scheduler!r}")
            try:
                client = Client(scheduler, timeout=10)
            except OSError as exc:
                raise EngineError(
                    f"cannot reach the Dask scheduler at {scheduler}: {exc}"
                ) from None
            try:
                n = len(client.scheduler_info().get("workers", {}))
                yield Engine(client, f"cluster at {scheduler}, {n} workers", stop)
            finally:
                client.close()
            return
        n = workers if workers is not None else (os.cpu_count() or 1)
        try:
            cluster = LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                host=LOOPBACK,
                dashboard_address=None,
            )
        except (OSError, RuntimeError) as exc:
            raise EngineError(f"cannot start a local Dask cluster: {exc}") from None
        try:
            client = Client(cluster)
            try:
                yield Engine(client, f"local cluster, {n} worker processes", stop)
            finally:
                client.close()
        finally:
            cluster.close()

"""The local backend: tasks in this process (``jobs=1``) or in ``jobs`` spawned processes.

This is the path ``--jobs`` always took: a ``ProcessPoolExecutor`` of spawned workers
(spawn, not fork: torch and Numba threads do not survive a fork), each with
``cores / jobs`` threads. The pool is made on the first :meth:`map` and kept until
:meth:`close`, so the workers' caches (frames, built pipelines) last across calls.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from typing import Any

from handsearch.scale.base import (
    Backend,
    BackendError,
    Inline,
    Loader,
    Shared,
    cpu_count,
    limit_threads,
)

__all__ = ["LocalBackend"]


class LocalBackend(Backend):
    """Tasks on this machine: in-process for ``jobs=1``, else ``jobs`` worker processes."""

    name = "local"

    def __init__(self, jobs: int = 1) -> None:
        if jobs < 1:
            raise BackendError(f"--jobs must be >= 1, got {jobs}")
        self.workers = jobs
        self._pool: ProcessPoolExecutor | None = None

    def share(self, value: Any, key: str, load: Callable[[], Any]) -> Shared:
        """The value itself in-process; else the loader, which each worker runs once."""
        return Inline(value) if self.workers == 1 else Loader(key, load)

    def map(self, fn: Callable[..., Any], tasks: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        if self.workers == 1:
            for i, task in enumerate(tasks):
                yield i, fn(*task)
            return
        if self._pool is None:
            threads = max(1, cpu_count() // self.workers)
            self._pool = ProcessPoolExecutor(self.workers, get_context("spawn"), limit_threads,
                                             (threads,))  # fmt: skip
        futures = {self._pool.submit(fn, *task): i for i, task in enumerate(tasks)}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in sorted(done, key=futures.__getitem__):
                    yield futures[future], future.result()
        finally:
            for future in pending:
                future.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

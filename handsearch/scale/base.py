"""The backend protocol: run tasks, hand results back as they finish, share big inputs.

Also the worker side that every backend shares: a per-process cache of shared values
(so frames reach each worker process once, not once per task) and the thread limit
that keeps several workers on one machine from oversubscribing its cores.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["Backend", "BackendError", "Inline", "Loader", "Shared", "cpu_count", "limit_threads"]


class BackendError(ValueError):
    """A backend that cannot be made: unknown name, Ray not installed, no cluster there."""


#: Values that shared handles have fetched in this process, by key (the newest few).
_CACHE: dict[str, Any] = {}
_CACHE_SIZE = 4


def _cached(key: str, fetch: Callable[[], Any]) -> Any:
    """``fetch()`` once per process and key; the oldest values go first."""
    if key not in _CACHE:
        while len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = fetch()
    return _CACHE[key]


class Shared(ABC):
    """A handle to a value that every task needs: cheap to send, ``get()`` in the task."""

    @abstractmethod
    def get(self) -> Any:
        """The value (fetched at most once per worker process)."""


@dataclass(frozen=True)
class Inline(Shared):
    """The value itself, for tasks that run in the driver's own process."""

    value: Any

    def get(self) -> Any:
        return self.value


@dataclass(frozen=True)
class Loader(Shared):
    """A recipe for the value that each worker process runs once (``load()``, by ``key``).

    For worker processes on the driver's machine, which read the same files and cache
    the driver does: sending a picklable loader is cheaper than pickling the value.
    """

    key: str
    load: Callable[[], Any]

    def get(self) -> Any:
        return _cached(self.key, self.load)


_THREADS: list[int] = []


def limit_threads(threads: int) -> None:
    """Give this worker process ``threads`` threads in torch and Numba (once per process).

    Both spin up one thread per core otherwise, so two workers on two cores would each
    run four threads.
    """
    if _THREADS == [threads]:
        return
    import numba
    import torch

    torch.set_num_threads(threads)
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    _THREADS[:] = [threads]


class Backend(ABC):
    """Runs tasks ``fn(*args)``; yields ``(index, result)`` as each task finishes.

    ``workers`` is how many tasks run at once. ``share(value, key, load)`` gives the
    handle through which tasks get a large input that is the same for all of them;
    ``close()`` (or leaving a ``with`` block) frees the workers.
    """

    name: str = ""
    workers: int = 1

    @abstractmethod
    def map(self, fn: Callable[..., Any], tasks: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        """Run ``fn(*task)`` for every task; ``(index, result)`` in the order they finish.

        Closing the iterator early (an error, Ctrl-C) cancels the tasks not yet started.
        """

    @abstractmethod
    def share(self, value: Any, key: str, load: Callable[[], Any]) -> Shared:
        """A handle to ``value`` for the tasks; ``load()`` makes it again (picklable)."""

    @abstractmethod
    def close(self) -> None:
        """Free the workers (a no-op where there are none)."""

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe(self) -> str:
        """How the command line names this backend in its messages."""
        return f"{self.name}, {self.workers} worker{'s' if self.workers != 1 else ''}"


def cpu_count() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1

"""The Ray backend: tasks on a Ray cluster, or on a local Ray started for the run.

Each task asks for one CPU and runs with one thread in torch and Numba; Ray retries a
task whose worker process dies (``retries`` times, Ray's default of 3), and a retried
task gives the same result because every task is seeded from its index. Shared inputs
go into Ray's object store once (:meth:`RayBackend.share`) and each worker process
fetches them once. Ray's own logging is kept quiet: warnings only, and the workers'
output is not forwarded to the driver.

Ray is imported when a :class:`RayBackend` is made, so ``import handsearch`` works
without it; without Ray the backend says how to install it.
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from handsearch.scale.base import Backend, BackendError, Shared, _cached, limit_threads

__all__ = ["INSTALL_HINT", "RayBackend"]

INSTALL_HINT = "--backend ray needs Ray: pip install 'handsearch[ray]'"
_CONNECT_TIMEOUT_S = 5.0


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise BackendError(INSTALL_HINT) from exc
    return ray


def _check_reachable(address: str) -> None:
    """Fail fast on ``HOST:PORT`` (or ``ray://HOST:PORT``) with nothing listening there.

    ``ray.init`` waits a long time for a head that is not there; a plain TCP connection
    answers within seconds. ``auto`` is left to Ray, which answers at once.
    """
    if address == "auto":
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise BackendError(f"--address {address!r}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        socket.create_connection((host, int(port)), timeout=_CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise BackendError(
            f"--address {address}: no Ray cluster reachable there ({reason})"
        ) from exc


@dataclass(frozen=True)
class RayShared(Shared):
    """A value in Ray's object store; a worker process fetches it once.

    The reference sits inside a tuple so that Ray does not fetch it for every task as
    it would a top-level argument.
    """

    key: str
    ref: tuple[Any]

    def get(self) -> Any:
        return _cached(self.key, lambda: _import_ray().get(self.ref[0]))


def _run_task(fn: Callable[..., Any], threads: int, *args: Any) -> Any:
    """One task on a Ray worker: the thread limit (once per process), then ``fn(*args)``."""
    limit_threads(threads)
    return fn(*args)


class RayBackend(Backend):
    """Tasks as Ray tasks of one CPU each, on ``address`` or on a local Ray.

    ``address`` is ``HOST:PORT`` of a running head, ``auto`` (the cluster this machine
    belongs to, as under ``ray job submit``) or ``ray://HOST:PORT``; None starts a
    local Ray with ``cpus`` CPUs (all of this machine's when None), shut down on
    :meth:`close`. A Ray already initialised in this process (a test's) is used as it
    is and left running.
    """

    name = "ray"

    def __init__(self, address: str | None = None, *, cpus: int | None = None,
                 retries: int = 3) -> None:  # fmt: skip
        ray = _import_ray()
        if address is not None:
            _check_reachable(address)
        self._ray = ray
        self._owned = False
        self.retries = retries
        if not ray.is_initialized():
            quiet = dict(include_dashboard=False, log_to_driver=False,
                         logging_level=logging.WARNING)  # fmt: skip
            if address is None:
                ray.init(num_cpus=cpus, **quiet)
            else:
                try:
                    ray.init(address=address, **quiet)
                except ConnectionError as exc:
                    reason = " ".join(str(exc).split())
                    raise BackendError(f"--address {address}: {reason}") from exc
            self._owned = True
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote = ray.remote(_run_task).options(num_cpus=1, max_retries=retries)

    def share(self, value: Any, key: str, load: Callable[[], Any]) -> Shared:
        """``value`` put into the object store once."""
        return RayShared(key, (self._ray.put(value),))

    def map(self, fn: Callable[..., Any], tasks: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        ray = self._ray
        refs = [self._remote.remote(fn, 1, *task) for task in tasks]
        index = {ref: i for i, ref in enumerate(refs)}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    yield index[ref], ray.get(ref)
        finally:
            for ref in pending:
                ray.cancel(ref)

    def close(self) -> None:
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()
        self._owned = False

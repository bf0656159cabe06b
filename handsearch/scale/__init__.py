"""Where tasks run: on this machine's processes (``local``) or on a Ray cluster (``ray``).

A *task* is one call ``fn(*args)`` of a module-level function; a backend runs a list
of them and hands the results back to the driver in the order they finish, with the
task's index. Callers seed each task from its index, so results do not depend on the
backend or on the number of workers, and the driver alone writes files (no shared
filesystem is needed). :func:`make_backend` turns the command line's
``--backend/--jobs/--address`` into a backend; Ray is imported only when the ``ray``
backend is made.
"""

from __future__ import annotations

from handsearch.scale.base import Backend, BackendError, Shared
from handsearch.scale.local import LocalBackend
from handsearch.scale.ray_backend import RayBackend

__all__ = ["BACKENDS", "Backend", "BackendError", "LocalBackend", "RayBackend", "Shared",
           "make_backend"]  # fmt: skip

#: The backends by name (the command line's ``--backend`` choices, ``names.BACKENDS``).
BACKENDS = {"local": LocalBackend, "ray": RayBackend}


def make_backend(name: str = "local", *, jobs: int = 1, address: str | None = None) -> Backend:
    """The backend ``name``: ``local`` with ``jobs`` processes, or ``ray`` at ``address``.

    ``address`` (``ray`` only) is a running cluster's ``HOST:PORT``, ``auto`` or a
    ``ray://`` client address; without one a local Ray is started with ``jobs`` CPUs
    (all of this machine's when ``jobs`` is 1). Raises :class:`BackendError` for an
    unknown name, an address given to ``local``, a missing Ray or an unreachable address.
    """
    if name not in BACKENDS:
        raise BackendError(f"unknown backend {name!r}; known backends: {', '.join(BACKENDS)}")
    if name == "local":
        if address is not None:
            raise BackendError("--address is for --backend ray; the local backend has none")
        return LocalBackend(jobs)
    return RayBackend(address=address, cpus=jobs if jobs > 1 else None)

"""What the machine gives a computation: Numba's thread count, and its memory.

``single_thread`` is the one home of "run these Numba kernels on one thread": the
environments score one hypothesis per call, where a parallel launch costs far more
than the work. ``check_fits`` refuses a size that cannot fit in memory before anything
is allocated, naming the argument that asked for it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import numba

__all__ = ["check_fits", "physical_memory", "single_thread"]


@contextmanager
def single_thread() -> Iterator[None]:
    """Run Numba-parallel kernels on one thread (this thread only) inside the block.

    For one hypothesis a parallel launch costs far more than the work: about 0.2 ms
    against 0.04 ms for a golden energy, and on a busy 2-core machine it waits for a
    worker (measured: 4-8 ms per call instead of 0.02 ms). The previous thread count
    is restored on leaving, also when the block raises.
    """
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(before)


def physical_memory() -> int | None:
    """The machine's physical memory in bytes, or None where the system does not say."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return None


def check_fits(name: str, value: object, nbytes: float) -> None:
    """Refuse ``value`` of argument ``name`` when the ``nbytes`` it needs exceed the memory.

    Called before allocating, so that a typo such as ``samples=10**12`` ends in one
    sentence naming the argument instead of a ``MemoryError`` deep inside numpy.
    """
    memory = physical_memory()
    if memory is not None and nbytes > memory:
        raise ValueError(
            f"{name}={value!r} needs about {nbytes / 2**30:,.0f} GiB of memory, more than "
            f"this machine's {memory / 2**30:,.0f} GiB"
        )

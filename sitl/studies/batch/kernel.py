"""The batch tick as the batch runs it (docs/batch.md): `sitl.numerics.chunk_fns.step_chunk`,
from the ahead-of-time module or from numba's JIT.

A process that steps its vehicles in one thread (a campaign's worker, a study's, a margin's or an
edge's flights) takes the ahead-of-time module's export (sitl.numerics.aot), which loads without
importing numba: about 1 s of CPU less at each such process's start (docs/benchmarks.md). The module's functions
hold the GIL (numba's pycc has no option to release it), so a stepper with several threads, whose
slices run in parallel only because the kernel releases the GIL, takes numba's JIT (nogil). Both
are compiled from the same source with the same options; tests/test_batch.py holds them equal to
the bit.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from sitl.numerics.chunk_fns import N_STATE, REC_WIDTH, step_chunk

__all__ = ["N_STATE", "REC_WIDTH", "chunk_kernel", "step_chunk"]

_kernels: dict[bool, Callable[..., None]] = {}


def chunk_kernel(*, threads: int = 1, aot: bool = True) -> Callable[..., None]:
    """step_chunk compiled: the ahead-of-time module's for one thread (when it is built; a missing
    module is built in the background, as the scalar tick's is), else numba's JIT (nogil).
    ``aot=False`` takes the JIT whatever is built (tests, benchmarks)."""
    use_aot = aot and threads <= 1
    fn = _kernels.get(use_aot)
    if fn is not None:
        return fn
    found: Any = None
    if use_aot:
        from sitl.numerics import aot as ahead

        found = ahead.load_entry(ahead.CHUNK_ENTRY)
    if found is None:
        from sitl.numerics.jit import compiled

        found = compiled(step_chunk)
    _kernels[use_aot] = found
    return found  # type: ignore[no-any-return]

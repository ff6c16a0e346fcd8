"""One linear-algebra thread for the programs (docs/architecture.md, "Timing and threads").

numpy's bundled OpenBLAS starts a thread per core when numpy is imported and lets them spin
for a while: on this 2-core machine that cost 0.1 s of CPU at every start of a process that
imports numpy (numpy 2.4: 210 ms of CPU for 110 ms of wall time, 113 ms with one thread), and a
SITL's start 0.48-0.64 s of CPU -> 0.37-0.42 s. Nothing here multiplies large matrices, and the studies run one
flight a process, so the extra threads only compete with the 1 kHz loop and with each other.

`one_blas_thread` is what an entry point (`sitl`, `gcs`) calls first in its `main()`, before
numpy is imported: OPENBLAS_NUM_THREADS=1 unless the user set it, so the processes it starts
(the embedded SITL, campaign and Dask workers) inherit it. A process that has numpy already
(a test calling `main()` in-process) is left as it is.
"""

from __future__ import annotations

from collections.abc import Mapping, MutableMapping
from types import ModuleType

__all__ = ["BLAS_THREADS_ENV", "one_blas_thread"]

#: what numpy's OpenBLAS reads, once, when it is loaded
BLAS_THREADS_ENV = "OPENBLAS_NUM_THREADS"


def one_blas_thread(environ: MutableMapping[str, str], modules: Mapping[str, ModuleType]) -> bool:
    """Set OPENBLAS_NUM_THREADS=1 in environ when it is unset and numpy is not in modules yet.
    True when it was set here (False: the user's value, or numpy loaded already)."""
    if "numpy" in modules or BLAS_THREADS_ENV in environ:
        return False
    environ[BLAS_THREADS_ENV] = "1"
    return True

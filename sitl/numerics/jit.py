"""The one compile decorator of the numerics (docs/batch.md, "The numerics once").

`@jit` marks a function of the numerics as compilable and returns it unchanged: the readable
classes (sitl/control/, sitl/plant/) call it as plain CPython, so a process that flies one
vehicle neither imports numba nor compiles anything in the middle of a flight (a first call
compiled lazily in a 1 kHz loop would stall it for a second). `compiled(fn)` is what the batch
kernel runs: numba's njit of the same source, with every marked function it calls replaced by
its own compiled form, built on first use and kept on the function.

The compiled form: results cached on disk (a fresh checkout compiles once, later processes load
the machine code), the GIL released, IEEE division (error_model="numpy": x / 0 is inf or nan).
No fastmath: the compiled arithmetic neither reassociates nor fuses multiply-adds, so it gives
CPython's floats for the same expression (tests/test_numerics.py holds this on random inputs).

numba's own cache checks only the source file of the function it compiled, not those of the
jitted functions it calls, so a change to `law_fns.py` would leave the batch kernel's cached
machine code flying the old law. The cache here keys every entry on the sources of the whole
`sitl/numerics` package as well (and on the function's own file, as numba does): a change to
any of them recompiles every function on its next first call.
"""

from __future__ import annotations

import functools
import hashlib
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])
_PACKAGE = Path(__file__).resolve().parent
#: the attribute a marked function carries (its value: the compiled form once built, else None)
_MARK = "__rdcdrc_compiled__"


@functools.cache
def numerics_digest() -> str:
    """sha256 of the sources of sitl/numerics (every .py file, by name and content)."""
    h = hashlib.sha256()
    for path in sorted(_PACKAGE.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def jit(fn: F) -> F:
    """Mark fn as a function of the numerics: returned as it is (CPython), compiled by
    `compiled(fn)` for the batch kernel."""
    setattr(fn, _MARK, None)
    return fn


def is_numeric(obj: object) -> bool:
    """True for a function marked by `jit`."""
    return isinstance(obj, types.FunctionType) and hasattr(obj, _MARK)


def compiled(fn: F) -> F:
    """The numba-compiled form of a function marked by `jit` (built once, then kept)."""
    done = getattr(fn, _MARK, None)
    if done is not None:
        return done  # type: ignore[no-any-return]
    if not is_numeric(fn):
        raise TypeError(f"{getattr(fn, '__qualname__', fn)!r} is not marked by sitl.numerics.jit.jit")
    from numba import njit

    py = fn  # a plain function (is_numeric checked it)
    names = dict(py.__globals__)  # type: ignore[attr-defined]
    for name in py.__code__.co_names:  # type: ignore[attr-defined]
        callee: Any = names.get(name)
        if callee is not py and is_numeric(callee):
            names[name] = compiled(callee)  # the marked functions it calls, compiled too
    rebuilt = types.FunctionType(py.__code__, names, py.__name__, py.__defaults__,  # type: ignore[attr-defined]
                                 py.__closure__)  # type: ignore[attr-defined]
    rebuilt.__qualname__ = py.__qualname__
    rebuilt.__module__ = py.__module__
    rebuilt.__doc__ = py.__doc__
    dispatcher: Any = njit(cache=False, nogil=True, error_model="numpy")(rebuilt)
    dispatcher._cache = _numerics_cache(dispatcher.py_func)  # what njit(cache=True) sets, with our key
    setattr(fn, _MARK, dispatcher)
    return dispatcher  # type: ignore[no-any-return]


def _numerics_cache(py_func: Callable[..., Any]) -> Any:
    """numba's FunctionCache with the numerics' digest in every index key."""
    from numba.core.caching import FunctionCache

    class NumericsCache(FunctionCache):  # type: ignore[misc]
        def _index_key(self, sig: Any, codegen: Any) -> tuple[Any, ...]:
            return (*super()._index_key(sig, codegen), numerics_digest())

    return NumericsCache(py_func)

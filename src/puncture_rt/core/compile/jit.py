"""The compiled path: one source for every hot equation, compiled by numba or run as Python.

Every per-tick equation (the controllers' pieces and laws, the simulated physics and
sensors, the drivers' conversions, the supervisor's checks, the loop body's
arithmetic) is a plain function over small flat state and parameter containers,
written in the subset of Python that numba compiles, and decorated with :func:`njit`.

* ``PUNCTURE_RT_JIT`` unset or ``1``: :func:`njit` is ``numba.njit(cache=True)``; the
  containers are float64 numpy arrays (:func:`floats`).
  When the package's kernels were compiled ahead of time from the current sources
  (:mod:`puncture_rt.core.compile.aot`, an extension module keyed to a hash of the sources), each
  kernel is its exported function from that module instead, and numba is not imported
  at all (it costs 0.3–0.4 s to import). A missing or stale module is never used: the
  JIT is, and the reason is said once on stderr. ``PUNCTURE_RT_AOT=0`` asks for the JIT.
* ``PUNCTURE_RT_JIT=0``, numba missing, or numba unable to compile a probe function:
  :func:`njit` returns the function unchanged, so the very same source runs
  interpreted; the containers are Python lists of floats (faster than numpy scalars
  in the interpreter). The reason is said once, on stderr, unless the user asked
  for the interpreted path.

The choice is made once, at import, and cannot change within a process: a test that
needs the other path runs it in a subprocess with the variable set.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any, Literal, TypeVar, overload

import numpy as np

F = TypeVar("F", bound=Callable[..., Any])

#: A flat float64 state or parameter container: ndarray (compiled) or list (interpreted).
FloatBuf = Any
# The other argument types a kernel may declare (the ahead-of-time build types its exports
# from these annotations, :data:`ARG_TYPES`; numba's JIT types them from the values):
#: a C-contiguous int64 array (an offsets or tick table)
IntBuf = Any
#: a C-contiguous 1-D array of core.sample.SAMPLE_DTYPE records
SampleBuf = Any
#: a 1-D array of SAMPLE_DTYPE records, any stride
SampleView = Any
#: a 1-D uint8 array, any stride (a record field's column)
U8View = Any
#: a 1-D float64 array, any stride (a record field's column)
FloatView = Any

#: the declared argument types, by annotation: (numba element type, layout); "rec": SAMPLE_DTYPE
ARG_TYPES: dict[str, tuple[str, Literal["C", "A"]]] = {
    "FloatBuf": ("float64", "C"), "IntBuf": ("int64", "C"), "SampleBuf": ("rec", "C"),
    "SampleView": ("rec", "A"), "U8View": ("uint8", "A"), "FloatView": ("float64", "A"),
}

#: Environment variable that selects the path (``0``: interpreted).
ENV_VAR = "PUNCTURE_RT_JIT"


def _twice(x: float) -> float:
    """The probe function: compiled once, then loaded from numba's cache at every import."""
    return 2.0 * x


#: the ahead-of-time kernels' module (None: numba's JIT or the interpreter) and why it is not used
_AOT: Any = None
AOT_REASON = ""


def _probe() -> tuple[bool, str, Any]:
    """Decide the path: (compiled, why not, the numba module or None); sets ``_AOT``, ``AOT_REASON``."""
    global _AOT, AOT_REASON
    if os.environ.get(ENV_VAR, "1").strip() == "0":
        return False, f"{ENV_VAR}=0", None
    from puncture_rt.core.compile import aot as _aot

    if os.environ.get(_aot.ENV_VAR, "1").strip() == "0":
        AOT_REASON = f"{_aot.ENV_VAR}=0"
    else:
        _AOT, AOT_REASON = _aot.load()
        if _AOT is not None:
            return True, "", None
    try:
        import numba
    except Exception as exc:  # noqa: BLE001 - any import failure means: run interpreted
        return False, f"numba cannot be imported ({type(exc).__name__}: {exc})", None
    try:
        try:
            probe = numba.njit(cache=True)(_twice)
        except RuntimeError:  # no writable cache location
            probe = numba.njit(cache=False)(_twice)
        if probe(1.5) != 3.0:
            return False, "numba compiled a probe function wrongly", None
    except Exception as exc:  # noqa: BLE001 - a broken LLVM or numba install
        return False, f"numba cannot compile ({type(exc).__name__}: {exc})", None
    return True, "", numba


ENABLED, REASON, _numba = _probe()

#: set once the missing ahead-of-time module has been mentioned (child processes inherit it)
_AOT_HINTED = "PUNCTURE_RT_AOT_HINTED"

if not ENABLED and not REASON.startswith(ENV_VAR):
    print(f"puncture-rt: running interpreted: {REASON}", file=sys.stderr)
elif (ENABLED and _AOT is None and AOT_REASON and not AOT_REASON.startswith("PUNCTURE_RT_AOT")
      and not os.environ.get(_AOT_HINTED)):
    print(f"puncture-rt: numba's JIT loads the kernels (import ~0.4 s slower): {AOT_REASON}; "
          "build them with `python -m puncture_rt.core.compile.aot_build build`", file=sys.stderr)
    os.environ[_AOT_HINTED] = "1"  # once per run: a sweep's worker processes inherit it

#: every kernel given to :func:`njit` on numba's JIT: (the Python function, its dispatcher)
_KERNELS: list[tuple[Callable[..., Any], Any]] = []


@overload
def njit(fn: F, /) -> F: ...


@overload
def njit(*, inline: bool = False, nogil: bool = False) -> Callable[[F], F]: ...


def njit(fn: F | None = None, /, *, inline: bool = False, nogil: bool = False) -> F | Callable[[F], F]:
    """Compile ``fn`` with ``numba.njit(cache=True)``, or return it unchanged (interpreted path).

    Used bare (``@njit``) or with options (``@njit(inline=True)``).

    Parameters
    ----------
    fn
        A function in numba's nopython subset: floats, ints, bools, tuples of them,
        1-D float64 containers indexed by int, the ``math`` module; no exceptions,
        no Python objects, no allocation.
    inline
        Inline the function into every compiled caller (numba's ``inline="always"``,
        done on numba's IR before LLVM sees it). A call between kernels passes every
        array as seven machine words and checks a status word on return; for the
        small, many-argument glue of the tick this costs more than its arithmetic.
        Compiling grows with every caller, so it is kept for the few hot edges.
    nogil
        Release the GIL while the compiled function runs (numba's ``nogil``), for a
        kernel called from Python that runs long (a lockstep block: milliseconds), so
        that another thread (the recorder's) runs Python meanwhile. Acquiring the GIL
        again costs a call ~0.1 µs: not for the per-tick kernels. The ahead-of-time
        build exports these kernels releasing the GIL too (``aot_build._releasing_gil``).

    Returns
    -------
    callable
        The compiled dispatcher, or ``fn`` itself (or a decorator, without ``fn``).
    """
    if fn is None:
        return lambda f: _compile(f, inline, nogil)
    return _compile(fn, inline, nogil)


def _compile(fn: F, inline: bool, nogil: bool = False) -> F:
    out = _compile_one(fn, inline, nogil)
    _SOURCES[id(out)] = (out, fn, inline, nogil)  # for relink(): the source of what the name now holds
    return out


def _compile_one(fn: F, inline: bool, nogil: bool) -> F:
    if not ENABLED:
        return fn
    if _AOT is not None:
        # the package's kernels are all exported (the build refuses otherwise); one defined
        # elsewhere (a test's) runs as Python, calling the compiled kernels
        from puncture_rt.core.compile import aot as _aot

        name = _aot.symbol(fn)
        out: F = getattr(_AOT, name, fn)
        if out is not fn and os.environ.get(_aot.CHECK_VAR) == "1":
            out = _aot.checked(out, _aot.arg_codes(_AOT)[name], f"{fn.__module__}.{fn.__qualname__}")
        return out
    how = "always" if inline else "never"
    try:
        d = _numba.njit(cache=True, _nrt=False, inline=how, nogil=nogil)(fn)
    except RuntimeError:  # no cache locator (source not in a file, or no writable place): compile per process
        d = _numba.njit(cache=False, _nrt=False, inline=how, nogil=nogil)(fn)
    _KERNELS.append((fn, d))
    return d


#: id(what njit returned) → (it, its Python function, inline, nogil): what :func:`relink` compiles from
_SOURCES: dict[int, tuple[Any, Callable[..., Any], bool, bool]] = {}


def relink(kernels: Iterable[Any], replace: dict[str, Any]) -> list[Any]:
    """Twins of ``kernels`` with the kernels they call by the names in ``replace`` swapped for others.

    The twin is compiled from the same source, on numba's JIT: its globals are the
    module's, with each name in ``replace`` bound to the given kernel, and every kernel it
    calls that reaches such a name twinned the same way (on the ahead-of-time path, every
    kernel it calls: an exported function cannot be called from JIT code). This is how a
    tick is linked against a plugin's control law (:func:`puncture_rt.tick.compose.tick_kernels`).

    numba cannot cache a twin (its globals are not its module's), so each process compiles
    it once: seconds, not the fraction of a second a cached kernel loads in. Interpreted
    (``PUNCTURE_RT_JIT=0``), the twin is the same Python source with the swapped globals.

    Parameters
    ----------
    kernels
        What :func:`njit` returned for some kernels; a kernel they share is twinned once.
    replace
        Global name → the kernel (what :func:`njit` returned for it, or a numba dispatcher) to call instead.
    """
    global _numba
    if ENABLED and _numba is None:  # the ahead-of-time path never imported numba
        import numba

        _numba = numba
    memo: dict[int, Any] = {}
    swap = {k: _as_jit(v, memo) for k, v in replace.items()}
    return [_twin(k, swap, memo) for k in kernels]


def _as_jit(obj: Any, memo: dict[int, Any]) -> Any:
    """``obj`` as something JIT code can call: a dispatcher as it is, an export or a Python kernel compiled."""
    if not ENABLED or hasattr(obj, "py_func"):
        return obj
    src = _SOURCES.get(id(obj))
    if src is None:
        return obj
    return _twin(obj, {}, memo)


def _twin(kernel: Any, swap: dict[str, Any], memo: dict[int, Any]) -> Any:
    import types as _types

    src = _SOURCES.get(id(kernel))
    if src is None:
        return kernel
    _, fn, inline, nogil = src
    if id(fn) in memo:
        return memo[id(fn)]
    g = dict(fn.__globals__)
    changed = False
    for name in fn.__code__.co_names:
        if name in swap:
            g[name] = swap[name]
            changed = True
        elif id(g.get(name)) in _SOURCES:
            t = _twin(g[name], swap, memo)
            if t is not g[name]:
                g[name] = t
                changed = True
    if not changed and (not ENABLED or hasattr(kernel, "py_func")):  # a dispatcher, or interpreted: as it is
        memo[id(fn)] = kernel
        return kernel
    new = _types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__)
    new.__qualname__, new.__module__, new.__doc__ = fn.__qualname__, fn.__module__, fn.__doc__
    new.__annotations__ = dict(fn.__annotations__)
    out: Any = new
    if ENABLED:
        out = _numba.njit(cache=False, _nrt=False, inline="always" if inline else "never", nogil=nogil)(new)
    memo[id(fn)] = out
    _SOURCES[id(out)] = (out, new, inline, nogil)
    return out


def kernels() -> list[tuple[Callable[..., Any], Any]]:
    """The kernels compiled by numba's JIT in this process so far: (Python function, dispatcher)."""
    return list(_KERNELS)


def entry_point(kernel: Any, *example: Any) -> Any:
    """``kernel``'s compiled entry point for the types of ``example``, or ``kernel`` itself.

    A numba dispatcher resolves the types of every argument at every call (about 0.3 µs
    of the 0.65 µs that a seven-argument call costs here); the entry point of the one
    signature a per-tick call uses skips that, and runs the same compiled code. It
    trusts its arguments' types, so it is only taken for a call whose arguments always
    have the types of ``example``. Anything that is not a dispatcher (the ahead-of-time
    exports, the interpreted path) is returned as it is.
    """
    typeof = getattr(kernel, "typeof_pyval", None)
    if typeof is None:
        return kernel
    # typing an array costs ~35 µs and the dispatcher's compile() lookup more: a body takes its
    # entry points once, but a simulate() builds a body per run (~1.5 ms of a 6 s cosine's ~28 ms)
    key = (id(kernel), tuple(_type_key(a) for a in example))
    found = _ENTRY_POINTS.get(key)
    if found is None or found[0] is not kernel:  # (an id is reused once its kernel is gone)
        # compiled, or loaded from numba's cache, on first use
        found = _ENTRY_POINTS[key] = (kernel, kernel.compile(tuple(typeof(a) for a in example)))
    return found[1]


#: (kernel, entry point) by (the kernel's id, the arguments' type keys)
_ENTRY_POINTS: dict[tuple[int, tuple[Any, ...]], tuple[Any, Any]] = {}


def _type_key(a: Any) -> Any:
    """What numba's type of ``a`` depends on: an array's dtype, dimensions, layout and flags; else its class."""
    if isinstance(a, np.ndarray):
        f = a.flags
        return (a.dtype, a.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned)
    return type(a)


class Arena:
    """One float64 buffer that the containers of a loop body are views into (compiled path).

    A kernel called from Python pays for every argument it is given (numba types each
    one: about 0.1 µs an array here). With every container a slice of one arena, a
    per-tick kernel takes the arena and a small table of offsets instead of twenty
    arrays, and cuts the slices itself (views, no allocation).

    Parameters
    ----------
    capacity
        Floats in the buffer. Pages the body never takes cost no memory.
    """

    __slots__ = ("buf", "used")

    def __init__(self, capacity: int) -> None:
        # empty, not zeros: a reused heap block would be cleared whole (megabytes per run);
        # take() clears what it hands out, and untouched pages cost neither time nor memory
        self.buf = np.empty(int(capacity), dtype=np.float64)
        self.used = 0

    def take(self, n: int) -> np.ndarray | None:
        """The next ``n`` floats as a view, or None when the arena is full."""
        n = int(n)
        if self.used + n > len(self.buf):
            return None
        v = self.buf[self.used:self.used + n]
        v[:] = 0.0
        self.used += n
        return v

    def offset(self, container: Any) -> int:
        """Where ``container`` starts in the buffer, floats; −1 when it is not a view into it."""
        if not isinstance(container, np.ndarray) or container.base is not self.buf:
            return -1
        return (container.ctypes.data - self.buf.ctypes.data) // 8


_local = threading.local()

#: Floats in an arena (:func:`arena`): enough for the largest supervisor window (10⁶).
ARENA_FLOATS = 1 << 21


@contextmanager
def arena(into: Arena | None = None, capacity: int = ARENA_FLOATS) -> Iterator[Arena | None]:
    """Make the containers created inside the block views into one :class:`Arena`.

    ``into`` goes on filling an arena made before (a rig built ahead of its body); by
    default a new one. Yields None on the interpreted path (containers are lists
    there). A container that does not fit is an array of its own (the body then ticks
    without the arena).
    """
    if not ENABLED:
        yield None
        return
    prev = getattr(_local, "arena", None)
    a = into if into is not None else Arena(capacity)
    _local.arena = a
    try:
        yield a
    finally:
        _local.arena = prev


def _take(n: int) -> np.ndarray | None:
    a: Arena | None = getattr(_local, "arena", None)
    return a.take(n) if a is not None else None


def floats(values: Iterable[float] | np.ndarray) -> Any:
    """A state or parameter container holding ``values``: float64 array (compiled) or list (interpreted).

    Inside :func:`arena` the array is a view into the arena.
    """
    if ENABLED:
        arr = np.array(list(values) if not isinstance(values, np.ndarray) else values, dtype=np.float64)
        v = _take(len(arr))
        if v is None:
            return arr
        v[:] = arr
        return v
    return [float(v) for v in values]


def zeros(n: int) -> Any:
    """A container of ``n`` zeros (see :func:`floats`)."""
    if ENABLED:
        v = _take(n)
        return v if v is not None else np.zeros(int(n), dtype=np.float64)
    return [0.0] * int(n)


def describe() -> dict[str, object]:
    """The path in use, for run metadata and ``--json`` output."""
    numba_version = getattr(_numba, "__version__", None)
    if _AOT is not None:  # numba is not imported: the version that built the module
        from puncture_rt.core.compile import aot as _aot

        numba_version = _aot.built_with(_AOT)
    return {"compiled": ENABLED, "numba": numba_version,
            "reason": REASON or None,
            "aot": None if _AOT is None else _AOT.__name__.rsplit(".", 1)[-1],
            "aot_reason": (AOT_REASON or None) if ENABLED else None}

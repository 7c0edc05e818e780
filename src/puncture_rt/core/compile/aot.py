"""The kernels compiled ahead of time: one extension module that loads without numba.

``import numba`` alone costs 0.3–0.4 s on this machine and its first cache load another
0.1 s, so a process that uses numba's JIT cannot start (import + first call) in 0.5 s.
This module compiles the very same ``@njit`` sources ahead of time, with numba's
``numba.pycc`` (the AOT half of numba: the same typing and the same LLVM pipeline as
the JIT, so the machine code computes bit for bit what the JIT's does), into one
CPython extension module, ``puncture_rt/core/compile/_aot_kernels_<key>.so``. Its only run-time
dependency is numpy.

* **Key.** ``<key>`` is :func:`source_key`: a hash of every ``.py`` file of the package
  (a kernel freezes constants and inlines callees from other modules, so any source
  can change what a kernel computes), the CPU's model and feature flags (the module is
  built for the host CPU, as the JIT compiles) and the interpreter's ABI tag. A module
  built from other sources has another name, so a stale module can never be imported;
  :func:`load` says why it is not used (missing, or built from other sources). The
  numba version that built it is recorded beside it (``_aot_kernels_<key>.json``).
* **Exports.** Every function the package decorates with :func:`puncture_rt.core.compile.jit.njit`
  is exported under :func:`symbol` with the signature it has when Python calls it, read
  from its annotations (``int``: int64, ``float``: float64, ``bool``, and the container
  types declared next to the kernels in :data:`puncture_rt.core.compile.jit.ARG_TYPES`:
  ``FloatBuf`` a C-contiguous float64 array, ``IntBuf`` an int64 table, ``SampleBuf`` a
  buffer of sample records, ...). A kernel argument without one of these annotations
  fails the build (no partial module is written): the JIT stays in use.
* **Calls.** An exported function unboxes its arguments by the signature and does not
  dispatch on types, nor check them: like the JIT's bare entry points
  (``controllers.kernel.step_entry``), it trusts its caller. A strided view is read as
  if contiguous, and a list or an array of another dtype can crash the process. The
  package's call sites pass the containers :func:`puncture_rt.core.compile.jit.floats` and
  :func:`~puncture_rt.core.compile.jit.zeros` make (C-contiguous float64) and ints and floats; with
  ``PUNCTURE_RT_AOT_CHECK=1`` every call is checked against its signature first
  (:func:`checked`: a TypeError naming the kernel and the argument), which the test
  pass on this path turns on. Kernels calling kernels are compiled together, with the
  same inlining as the JIT (``njit(inline=True)``).

Build on demand with ``python -m puncture_rt.core.compile.aot_build build`` (:mod:`~puncture_rt.core.compile.aot_build`) (``python3 tasks.py aot``;
``python3 tasks.py test``, ``demo`` and ``reproduce`` build it in their setup). The
build needs a C compiler and Python's headers (numba.pycc compiles a small C shim),
and takes about as long as a cold JIT compile.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.machinery
import os
from pathlib import Path
from types import ModuleType
from typing import Any

#: the package whose sources are hashed and scanned for kernels (``src/puncture_rt``)
PACKAGE_ROOT = Path(__file__).resolve().parents[2]
#: where the extension module is built and loaded from (this package)
BUILD_DIR = Path(__file__).resolve().parent
#: the extension module's name is this prefix plus :func:`source_key`
PREFIX = "_aot_kernels_"
#: environment variable: ``0`` never uses the ahead-of-time module (numba's JIT instead)
ENV_VAR = "PUNCTURE_RT_AOT"
#: environment variable: ``1`` checks every call's arguments against the export's signature
CHECK_VAR = "PUNCTURE_RT_AOT_CHECK"
#: this interpreter's extension-module suffix (its ABI tag), e.g. ``.cpython-311-x86_64-linux-gnu.so``
_SUFFIX = importlib.machinery.EXTENSION_SUFFIXES[0]


def _cpu_flags() -> str:
    """The host CPU's model and feature flags (Linux), else the machine name: the module is built for it."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            model = flags = ""
            for line in fh:
                if not model and line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags"):
                    flags = line.split(":", 1)[1].strip()
                    break
        return f"{model}|{flags}"
    except OSError:
        import platform

        return platform.machine() + "|" + platform.processor()


def source_key(root: Path | None = None) -> str:
    """16 hex digits naming the sources and the host the kernels are compiled from.

    Reads every ``.py`` file under the package (about 0.8 MB, 2 ms: plain ``os.scandir``
    and ``open``, as pathlib's walk took ten times as long), plus the CPU's flags and the
    interpreter's ABI tag.
    """
    base = os.fspath(root or PACKAGE_ROOT)
    h = hashlib.sha256()
    cut = len(base) + 1

    def walk(d: str) -> None:
        with os.scandir(d) as it:
            entries = sorted(it, key=lambda e: e.name)
        for e in entries:
            if e.is_dir():
                if e.name != "__pycache__":
                    walk(e.path)
            elif e.name.endswith(".py"):
                with open(e.path, "rb") as fh:
                    h.update(e.path[cut:].replace(os.sep, "/").encode())
                    h.update(b"\0")
                    h.update(fh.read())
                    h.update(b"\0")

    walk(base)
    h.update(_cpu_flags().encode())
    h.update(_SUFFIX.encode())
    return h.hexdigest()[:16]


def module_name(key: str) -> str:
    """The extension module's name for ``key`` (:func:`source_key`)."""
    return PREFIX + key


def symbol(fn: Any) -> str:
    """The exported name of kernel ``fn``: its module and name, dots as double underscores."""
    return f"{fn.__module__}.{fn.__qualname__}".replace(".", "__")


def _built(directory: Path) -> list[Path]:
    suffix = _SUFFIX
    return sorted(p for p in directory.glob(PREFIX + "*") if p.name.endswith(suffix))


def load(key: str | None = None) -> tuple[ModuleType | None, str]:
    """The ahead-of-time module built from the current sources, or (None, why it is not used).

    ``key`` defaults to :func:`source_key`; a module built for another key is never
    imported (its name differs), only named in the reason.
    """
    key = key or source_key()
    name = module_name(key)
    suffix = _SUFFIX
    if not (BUILD_DIR / (name + suffix)).exists():
        others = _built(BUILD_DIR)
        if others:
            return None, (f"the ahead-of-time kernels ({others[0].name}) were built from other sources "
                          f"(these are {key})")
        return None, "no ahead-of-time kernels are built for these sources"
    try:
        mod = importlib.import_module(f"{__package__}.{name}")
    except Exception as exc:  # noqa: BLE001 - a broken or foreign build: fall back to the JIT
        return None, f"the ahead-of-time kernels cannot be imported ({type(exc).__name__}: {exc})"
    return mod, ""


def _manifest(mod: ModuleType) -> dict[str, Any]:
    """The manifest written beside the built module ``mod`` (``_aot_kernels_<key>.json``)."""
    import json

    path = Path(str(mod.__file__)).with_name(mod.__name__.rsplit(".", 1)[-1] + ".json")
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def arg_codes(mod: ModuleType) -> dict[str, list[str]]:
    """Each export's argument codes (``f8``, ``i8``, ``b1``, ``f8[::1]``, ``rec[::1]``, ...), from its manifest."""
    codes: dict[str, list[str]] = _manifest(mod)["args"]
    return codes


def built_with(mod: ModuleType) -> str | None:
    """The numba version that built ``mod``, from its manifest (None when unreadable)."""
    try:
        v = _manifest(mod).get("numba")
    except (OSError, ValueError):
        return None
    return str(v) if v is not None else None


def checked(f: Any, codes: list[str], name: str) -> Any:
    """``f`` behind a check of every argument against the export's signature (``codes``).

    Raises TypeError naming the kernel and the argument instead of letting the unchecked
    entry point misread or crash. Costs a few µs a call: for tests, not for the loop.
    """
    import numpy as np

    from puncture_rt.core.sample import SAMPLE_DTYPE

    dtypes = {"f8": np.dtype(np.float64), "i8": np.dtype(np.int64), "u1": np.dtype(np.uint8), "rec": SAMPLE_DTYPE}
    scalars: dict[str, tuple[type, ...]] = {"f8": (float, int, np.floating, np.integer),
                                            "i8": (int, np.integer), "b1": (bool, np.bool_)}

    def call(*args: Any) -> Any:
        if len(args) != len(codes):
            raise TypeError(f"{name}: {len(args)} arguments, the export takes {len(codes)}")
        for i, (a, c) in enumerate(zip(args, codes)):
            if c.endswith("[::1]"):
                want = dtypes[c[:-5]]
                if not (isinstance(a, np.ndarray) and a.ndim == 1 and a.flags.c_contiguous and a.dtype == want):
                    got = f"{a.dtype} array, ndim {a.ndim}, strides {a.strides}" if isinstance(a, np.ndarray) \
                        else type(a).__name__
                    raise TypeError(f"{name}: argument {i} must be a C-contiguous 1-D {want} array, got {got}")
            elif c in scalars:
                if not isinstance(a, scalars[c]) or (c != "b1" and isinstance(a, (bool, np.bool_))):
                    raise TypeError(f"{name}: argument {i} must be {c}, got {type(a).__name__} {a!r}")
            else:
                raise TypeError(f"{name}: argument {i} ({c}) cannot be passed from Python")
        return f(*args)

    call.__name__ = call.__qualname__ = name
    return call

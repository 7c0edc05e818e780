"""The kernels compiled ahead of time: one extension module that loads without numba.

``import numba`` alone costs 0.3–0.4 s on this machine and its first cache load another
0.1 s, so a process that uses numba's JIT cannot start (import + first call) in 0.5 s.
This module compiles the very same ``@njit`` sources ahead of time, with numba's
``numba.pycc`` (the AOT half of numba: the same typing and the same LLVM pipeline as
the JIT, so the machine code computes bit for bit what the JIT's does), into one
CPython extension module, ``puncture_rt/_aot_kernels_<key>.so``. Its only run-time
dependency is numpy.

* **Key.** ``<key>`` is :func:`source_key`: a hash of every ``.py`` file of the package
  (a kernel freezes constants and inlines callees from other modules, so any source
  can change what a kernel computes), the CPU's model and feature flags (the module is
  built for the host CPU, as the JIT compiles) and the interpreter's ABI tag. A module
  built from other sources has another name, so a stale module can never be imported;
  :func:`load` says why it is not used (missing, or built from other sources). The
  numba version that built it is recorded beside it (``_aot_kernels_<key>.json``).
* **Exports.** Every function the package decorates with :func:`puncture_rt.jit.njit`
  is exported under :func:`symbol` with the signature it has when Python calls it, read
  from its annotations (``FloatBuf``: a C-contiguous float64 array, ``int``: int64,
  ``float``: float64, ``bool``), and, for the few ``Any`` arguments, from the argument's
  name (:data:`_ANY_ARGS`: the sample record, the offsets table). A kernel that cannot
  be typed fails the build (no partial module is written): the JIT stays in use.
* **Calls.** An exported function unboxes its arguments by the signature and does not
  dispatch on types, nor check them: like the JIT's bare entry points
  (``controllers.kernel.step_entry``), it trusts its caller. A strided view is read as
  if contiguous, and a list or an array of another dtype can crash the process. The
  package's call sites pass the containers :func:`puncture_rt.jit.floats` and
  :func:`~puncture_rt.jit.zeros` make (C-contiguous float64) and ints and floats; with
  ``PUNCTURE_RT_AOT_CHECK=1`` every call is checked against its signature first
  (:func:`checked`: a TypeError naming the kernel and the argument), which the test
  pass on this path turns on. Kernels calling kernels are compiled together, with the
  same inlining as the JIT (``njit(inline=True)``).

Build on demand with ``python -m puncture_rt._aot build`` (``python3 tasks.py aot``;
``python3 tasks.py test``, ``demo`` and ``reproduce`` build it in their setup). The
build needs a C compiler and Python's headers (numba.pycc compiles a small C shim),
and takes about as long as a cold JIT compile.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.machinery
import os
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

PACKAGE_DIR = Path(__file__).resolve().parent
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
    base = os.fspath(root or PACKAGE_DIR)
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
    if not (PACKAGE_DIR / (name + suffix)).exists():
        others = _built(PACKAGE_DIR)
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

    from puncture_rt.recording.schema import SAMPLE_DTYPE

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


# ---------------------------------------------------------------- build side (imports numba)

def _code(t: Any) -> str:
    """The argument code of numba type ``t`` (see :func:`arg_codes`)."""
    from numba import types

    if isinstance(t, types.Array):
        inner = "rec" if isinstance(t.dtype, types.Record) else t.dtype.name.replace("float", "f").replace(
            "uint", "u").replace("int", "i")
        inner = {"f64": "f8", "i64": "i8", "u8": "u1"}.get(inner, inner)
        return f"{inner}[::1]"
    if isinstance(t, types.Record):
        return "rec"
    return {"float64": "f8", "int64": "i8", "bool": "b1"}.get(str(t), str(t))


def _any_args() -> dict[str, Any]:
    """numba types of the ``Any``-annotated kernel arguments, by argument name."""
    from numba import from_dtype, types

    from puncture_rt.recording.schema import SAMPLE_DTYPE

    rec = from_dtype(SAMPLE_DTYPE)
    return {"offs": types.Array(types.int64, 1, "C"),       # loop.kernel's offsets table
            "table": types.Array(types.int64, 1, "C"),      # loop.kernel.sim_tick's tick table (T_*)
            "buf": types.Array(rec, 1, "C", aligned=False),  # a structured SAMPLE_DTYPE buffer
            "rec": rec,                                     # one sample record
            "samples": types.Array(rec, 1, "C", aligned=False),  # analysis.metrics: sample records
            "state": types.Array(types.uint8, 1, "A"),      # analysis.metrics: a column of them, strided
            "values": types.Array(types.float64, 1, "A")}   # (the "state" and a float field)


#: the annotation of a kernel argument → its numba type (see the module docstring)
def _annotation_types() -> dict[str, Any]:
    from numba import types

    return {"FloatBuf": types.Array(types.float64, 1, "C"), "jit.FloatBuf": types.Array(types.float64, 1, "C"),
            "int": types.int64, "float": types.float64,
            "bool": types.boolean}


class BuildError(Exception):
    """A kernel cannot be exported (its signature is not known) or the compiler failed."""


def _signature(fn: Any, dispatcher: Any) -> Any:
    """The signature of ``fn`` when called from Python, with numba's inferred return type."""
    import inspect

    ann, anys = _annotation_types(), _any_args()
    args = []
    for pname, param in inspect.signature(fn).parameters.items():
        a = param.annotation
        a = a if isinstance(a, str) else getattr(a, "__name__", str(a))
        if a in ann:
            args.append(ann[a])
        elif a in ("Any", "object") and pname in anys:
            args.append(anys[pname])
        else:
            raise BuildError(f"{fn.__module__}.{fn.__qualname__}: argument {pname!r} is annotated {a!r}; "
                             f"no ahead-of-time type for it (puncture_rt._aot._any_args)")
    dispatcher.compile(tuple(args))
    return dispatcher.overloads[tuple(args)].signature


def _kernel_modules() -> list[str]:
    """The package's modules that define kernels (their source uses ``njit``)."""
    mods = []
    for p in sorted(PACKAGE_DIR.rglob("*.py")):
        if p.name.startswith("_aot") or "__pycache__" in p.parts:
            continue
        if "njit" in p.read_text(encoding="utf-8"):
            rel = p.relative_to(PACKAGE_DIR.parent).with_suffix("")
            mods.append(".".join(rel.parts).removesuffix(".__init__"))
    return mods


def build(force: bool = False, verbose: bool = False) -> Path:
    """Compile every kernel into ``puncture_rt/_aot_kernels_<key>.so``; return its path.

    Must run with the JIT on and the ahead-of-time module off (``python -m
    puncture_rt._aot build`` arranges it). Nothing is done when the module for the
    current key exists (unless ``force``). The module is compiled in a temporary
    directory and moved into place whole; modules of other keys are then removed.
    """
    import json
    import shutil
    import tempfile

    if os.environ.get(ENV_VAR) != "0":
        raise BuildError(f"build() needs {ENV_VAR}=0 in its process (run: python -m puncture_rt._aot build)")
    key = source_key()
    suffix = _SUFFIX
    target = PACKAGE_DIR / (module_name(key) + suffix)
    if target.exists() and not force:
        return target
    from puncture_rt import jit

    if not jit.ENABLED:
        raise BuildError(f"numba's JIT is off here, so nothing can be compiled: {jit.REASON or jit.ENV_VAR + '=0'}")
    for m in _kernel_modules():
        importlib.import_module(m)
    try:
        from numba.pycc import CC
    except Exception as exc:  # noqa: BLE001 - numba without pycc, or setuptools missing
        raise BuildError(f"numba.pycc is not usable ({type(exc).__name__}: {exc})") from exc
    import llvmlite.binding as llvm
    import numba

    cc = CC(module_name(key))
    cc.use_nrt = False          # like the JIT's kernels (_nrt=False): no allocation, no refcounts
    cc.target_cpu = llvm.get_host_cpu_name()  # as the JIT compiles (the key holds the CPU's flags)
    cc.verbose = verbose
    exports: dict[str, str] = {}
    codes: dict[str, list[str]] = {}
    for fn, dispatcher in jit.kernels():
        if not fn.__module__.startswith(__package__ + "."):
            continue
        sig = _signature(fn, dispatcher)
        cc.export(symbol(fn), sig)(fn)
        exports[symbol(fn)] = str(sig)
        codes[symbol(fn)] = [_code(t) for t in sig.args]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="puncture-rt-aot-") as tmp:
        cc.output_dir = tmp
        try:
            with _quiet(verbose):
                cc.compile()
        except Exception as exc:  # noqa: BLE001 - a C compiler or linker failure
            raise BuildError(f"numba.pycc failed ({type(exc).__name__}: {exc})") from exc
        built = Path(tmp, cc.output_file)
        staged = target.with_name(f"{target.name}.{os.getpid()}.tmp")  # two builds at once never share it
        shutil.copyfile(built, staged)
        os.replace(staged, target)
    for old in _built(PACKAGE_DIR):
        if old != target:
            old.unlink(missing_ok=True)
    manifest = {"key": key, "numba": numba.__version__, "cpu": cc.target_cpu, "python": sys.version.split()[0],
                "compile_s": round(time.perf_counter() - t0, 2), "exports": exports, "args": codes}
    target.with_name(module_name(key) + ".json").write_text(json.dumps(manifest, indent=1) + "\n")
    for old in PACKAGE_DIR.glob(PREFIX + "*.json"):
        if old.stem != module_name(key):
            old.unlink(missing_ok=True)
    return target


class _quiet:
    """Silence the C compiler's chatter (setuptools prints to stdout/stderr) unless verbose."""

    def __init__(self, verbose: bool) -> None:
        self.verbose = verbose
        self._saved: list[int] = []

    def __enter__(self) -> None:
        if self.verbose:
            return
        sys.stdout.flush()
        sys.stderr.flush()
        self._saved = [os.dup(1), os.dup(2)]
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.dup2(null, 2)
        os.close(null)

    def __exit__(self, *exc: object) -> None:
        if not self._saved:
            return
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(self._saved[0], 1)
        os.dup2(self._saved[1], 2)
        for fd in self._saved:
            os.close(fd)


def main(argv: list[str] | None = None) -> int:
    """``python -m puncture_rt._aot build [--force] [--verbose]`` | ``status``."""
    import json

    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] not in ("build", "status") or any(a not in ("--force", "--verbose") for a in args[1:]):
        print("usage: python -m puncture_rt._aot build [--force] [--verbose] | status", file=sys.stderr)
        return 2
    if args[0] == "status":
        mod, why = load()
        print(json.dumps({"key": source_key(), "fresh": mod is not None, "reason": why or None,
                          "module": getattr(mod, "__file__", None)}))
        return 0
    os.environ[ENV_VAR] = "0"  # the build compiles with the JIT
    byte_compile()  # first: numba's JIT path starts faster with it too, should the kernels' build fail
    t0 = time.perf_counter()
    try:
        path = build(force="--force" in args, verbose="--verbose" in args)
    except BuildError as exc:
        print(f"puncture-rt: the ahead-of-time kernels were not built: {exc}", file=sys.stderr)
        return 1
    print(f"puncture-rt: ahead-of-time kernels: {path.name} ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    return 0


def byte_compile() -> None:
    """Write the package's bytecode (``__pycache__/*.pyc``), as a non-editable ``pip install`` does.

    The same ahead-of-time idea as the kernels, for the Python modules: an editable
    install has none, and where ``PYTHONDONTWRITEBYTECODE`` is set (CI runners, shared
    hosts) every start compiled the ~50 modules of a first ``simulate`` from source, about
    a quarter of the warm start-up. Only missing or stale files are written; a stale one
    is harmless, as Python checks each against its source's mtime and size.
    """
    import compileall

    compileall.compile_dir(PACKAGE_DIR, quiet=1)


if __name__ == "__main__":
    sys.exit(main())

"""The build side of the ahead-of-time kernels: compile every ``@njit`` kernel with ``numba.pycc``.

Split from :mod:`~puncture_rt.core.compile.aot` (the load side, which :mod:`~puncture_rt.core.compile.jit`
imports at start-up) so that the two never import each other: this module imports the JIT
and numba; the load side imports neither. Run ``python -m puncture_rt.core.compile.aot_build
build [--force] [--verbose]`` or ``status``.

The kernels' modules are found by reading the package's sources (every module that uses
``njit``) and imported by name: the build is the one place that loads every floor's kernels,
as a plugin host loads its plugins, so no static import from this floor reaches up.
"""

from __future__ import annotations

import importlib
import os
import sys
import time
from pathlib import Path
from typing import Any

from puncture_rt.core.compile.aot import (_SUFFIX, BUILD_DIR, ENV_VAR, PACKAGE_ROOT, PREFIX, _built, load,
                                          module_name, source_key, symbol)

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


def _annotation_types() -> dict[str, Any]:
    """numba types of the argument annotations a kernel may carry (:data:`~puncture_rt.core.compile.jit.ARG_TYPES`)."""
    from numba import from_dtype, types

    from puncture_rt.core.compile.jit import ARG_TYPES
    from puncture_rt.core.sample import SAMPLE_DTYPE

    rec = from_dtype(SAMPLE_DTYPE)
    out: dict[str, Any] = {"int": types.int64, "float": types.float64, "bool": types.boolean}
    for name, (elem, layout) in ARG_TYPES.items():
        # a structured buffer may be a view at any byte offset (a ring slot, a tick table's bytes)
        t = (types.Array(rec, 1, layout, aligned=False) if elem == "rec"
             else types.Array(getattr(types, elem), 1, layout))
        out[name] = out[f"jit.{name}"] = t
    return out


class BuildError(Exception):
    """A kernel cannot be exported (its signature is not known) or the compiler failed."""


def _signature(fn: Any, dispatcher: Any) -> Any:
    """The signature of ``fn`` when called from Python, with numba's inferred return type."""
    import inspect

    ann = _annotation_types()
    args = []
    for pname, param in inspect.signature(fn).parameters.items():
        a = param.annotation
        a = a if isinstance(a, str) else getattr(a, "__name__", str(a))
        if a not in ann:
            raise BuildError(f"{fn.__module__}.{fn.__qualname__}: argument {pname!r} is annotated {a!r}; "
                             f"declare it with one of puncture_rt.core.compile.jit.ARG_TYPES")
        args.append(ann[a])
    dispatcher.compile(tuple(args))
    return dispatcher.overloads[tuple(args)].signature


def _kernel_modules() -> list[str]:
    """The package's modules that define kernels (their source uses ``njit``)."""
    mods = []
    for p in sorted(PACKAGE_ROOT.rglob("*.py")):
        if p.parent == BUILD_DIR or "__pycache__" in p.parts:
            continue
        if "njit" in p.read_text(encoding="utf-8"):
            rel = p.relative_to(PACKAGE_ROOT.parent).with_suffix("")
            mods.append(".".join(rel.parts).removesuffix(".__init__"))
    return mods


def build(force: bool = False, verbose: bool = False) -> Path:
    """Compile every kernel into ``puncture_rt/_aot_kernels_<key>.so``; return its path.

    Must run with the JIT on and the ahead-of-time module off (``python -m
    puncture_rt.core.compile.aot build`` arranges it). Nothing is done when the module for the
    current key exists (unless ``force``). The module is compiled in a temporary
    directory and moved into place whole; modules of other keys are then removed.
    """
    import json
    import shutil
    import tempfile

    if os.environ.get(ENV_VAR) != "0":
        raise BuildError(f"build() needs {ENV_VAR}=0 in its process (run: python -m puncture_rt.core.compile.aot_build build)")
    key = source_key()
    suffix = _SUFFIX
    target = BUILD_DIR / (module_name(key) + suffix)
    if target.exists() and not force:
        return target
    from puncture_rt.core.compile import jit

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
    nogil: set[Any] = set()
    for fn, dispatcher in jit.kernels():
        if not fn.__module__.startswith("puncture_rt."):
            continue
        sig = _signature(fn, dispatcher)
        cc.export(symbol(fn), sig)(fn)
        exports[symbol(fn)] = str(sig)
        codes[symbol(fn)] = [_code(t) for t in sig.args]
        if dispatcher.targetoptions.get("nogil"):
            nogil.add(fn)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="puncture-rt-aot-") as tmp:
        cc.output_dir = tmp
        try:
            with _quiet(verbose), _releasing_gil(nogil):
                cc.compile()
        except Exception as exc:  # noqa: BLE001 - a C compiler or linker failure
            raise BuildError(f"numba.pycc failed ({type(exc).__name__}: {exc})") from exc
        built = Path(tmp, cc.output_file)
        staged = target.with_name(f"{target.name}.{os.getpid()}.tmp")  # two builds at once never share it
        shutil.copyfile(built, staged)
        os.replace(staged, target)
    for old in _built(BUILD_DIR):
        if old != target:
            old.unlink(missing_ok=True)
    manifest = {"key": key, "numba": numba.__version__, "cpu": cc.target_cpu, "python": sys.version.split()[0],
                "compile_s": round(time.perf_counter() - t0, 2), "exports": exports, "args": codes,
                "release_gil": sorted(symbol(fn) for fn in nogil)}
    target.with_name(module_name(key) + ".json").write_text(json.dumps(manifest, indent=1) + "\n")
    for old in BUILD_DIR.glob(PREFIX + "*.json"):
        if old.stem != module_name(key):
            old.unlink(missing_ok=True)
    return target


class _releasing_gil:
    """Export the kernels in ``fns`` with a wrapper that releases the GIL, as their JIT twins do.

    ``cc.export`` takes no ``nogil`` (numba issue #6382, open): pycc lowers every export with
    one set of flags. Its wrapper already honours ``flags.release_gil``, so for the duration
    of the build the one call that lowers an export (``numba.pycc.compiler.compile_extra``)
    is given a copy of the flags with it set, for these kernels only. The per-tick kernels
    keep the GIL: taking it back costs a call about 0.1 µs.
    """

    def __init__(self, fns: set[Any]) -> None:
        self.fns = fns
        self._saved: Any = None

    def __enter__(self) -> None:
        from numba.pycc import compiler

        self._saved = original = compiler.compile_extra

        def compile_extra(*args: Any, **kw: Any) -> Any:
            # pycc calls it (typingctx, targetctx, func, args, return_type, flags, locals, library=...)
            if args[2] in self.fns:
                flags = args[5].copy()
                flags.release_gil = True
                args = (*args[:5], flags, *args[6:])
            return original(*args, **kw)

        compiler.compile_extra = compile_extra

    def __exit__(self, *exc: object) -> None:
        from numba.pycc import compiler

        compiler.compile_extra = self._saved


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
    """``python -m puncture_rt.core.compile.aot_build build [--force] [--verbose]`` | ``status``."""
    import json

    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] not in ("build", "status") or any(a not in ("--force", "--verbose") for a in args[1:]):
        print("usage: python -m puncture_rt.core.compile.aot_build build [--force] [--verbose] | status", file=sys.stderr)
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

    compileall.compile_dir(PACKAGE_ROOT, quiet=1)


if __name__ == "__main__":
    sys.exit(main())

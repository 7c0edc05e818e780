#!/usr/bin/env python
"""Per-cycle Python cost of the NI-DAQmx backend, measured without NI hardware.

Opens :class:`puncture_rt.hal.nidaq.NidaqBackend` on ``hal/nidaq-example.toml`` through
the real ``nidaqmx`` Python layer over the C-library stub of ``tests/nidaq_stub.py`` (no
NI driver needed), then times ``--cycles`` cycles of what the loop calls each tick:
``wait_sample`` (DAQmxWaitForNextSampleClock), ``read`` (one AI sample of two channels,
and the alarm line when wired) and ``write`` (one AO sample), in ``--blocks`` blocks.

Two ways to take the C side out, both printed:

``native_noop``
    The four per-cycle C functions are swapped for a native shared library whose
    functions return 0 at once (built here with ``cc``; skipped when there is none). This
    is the real ctypes path: nidaqmx-python's Python code, ctypes' argument conversion,
    a C call that costs nothing. The headline figure.
``stub_minus_self``
    The stub stays underneath and its own time (prototype checks, device model) is
    subtracted. It also removes nothing of ctypes' conversion, but counts Python-level
    conversion calls that ctypes makes in C, so it reads higher.

Medians over the blocks, beside the period. Not measured: the driver's own time inside
the C calls and the PCIe round trip to the board (no hardware here).

Usage::

    .venv/bin/python scripts/bench_nidaq.py [--cycles 20000] [--blocks 5] [--rate 10000]
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

_PER_CYCLE = ("DAQmxWaitForNextSampleClock", "DAQmxReadAnalogF64", "DAQmxReadDigitalLines",
              "DAQmxWriteAnalogScalarF64")


def _noop_library(tmp: Path) -> Any | None:
    """A native library whose per-cycle DAQmx functions return 0 at once (None without a C compiler)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    src = tmp / "noop.c"
    src.write_text("".join(f"int {name}(void) {{ return 0; }}\n" for name in _PER_CYCLE))
    so = tmp / "libnoop.so"
    if subprocess.run([cc, "-O2", "-shared", "-fPIC", str(src), "-o", str(so)], capture_output=True).returncode:
        return None
    return ctypes.CDLL(str(so))


def _time_cycles(be: Any, cycles: int, blocks: int, lib: Any, *, stub_self: bool) -> list[float]:
    from puncture_rt.hal.base import AnalogIn

    ain = AnalogIn()
    wait, read, write = be.wait_sample, be.read, be.write
    out: list[float] = []
    gc.disable()
    try:
        for _ in range(blocks):
            lib.stub_ns = 0
            lib.timed = stub_self
            t0 = time.perf_counter_ns()
            for k in range(cycles):
                wait()
                read(k, ain)
                write(1e-4 * (k & 1023))
            t1 = time.perf_counter_ns()
            lib.timed = False
            out.append((t1 - t0 - (lib.stub_ns if stub_self else 0)) / cycles / 1e3)
    finally:
        gc.enable()
    return out


def _measure(rig: Any, period_ns: int, cycles: int, blocks: int, noop: Any | None) -> dict[str, Any]:
    from nidaq_stub import StubLib, installed
    from nidaqmx._lib import DaqFunctionImporter, lib_importer

    from puncture_rt.hal.base import AnalogIn
    from puncture_rt.hal.nidaq import NidaqBackend

    lib = StubLib()
    res: dict[str, Any] = {"period_us": period_ns / 1e3}
    with installed(lib):
        be = NidaqBackend(rig, period_ns=period_ns)
        be.open()
        ain = AnalogIn()
        for _ in range(1000):  # warm-up; the first wait starts the tasks
            be.wait_sample()
            be.read(0, ain)
            be.write(0.0)
        n0 = len(lib.calls)
        stub = _time_cycles(be, cycles, blocks, lib, stub_self=True)
        res["c_calls_per_cycle"] = (len(lib.calls) - n0) / (cycles * blocks)
        res["stub_minus_self_us"] = statistics.median(stub)
        if noop is not None:
            saved = (lib_importer._windll, lib_importer._cdll)
            wait_fn = be._wait._fn
            lib_importer._windll = lib_importer._cdll = DaqFunctionImporter(noop)
            be._wait._fn = noop.DAQmxWaitForNextSampleClock
            be._wait._fn.argtypes = wait_fn.argtypes
            try:
                native = _time_cycles(be, cycles, blocks, lib, stub_self=False)
            finally:
                lib_importer._windll, lib_importer._cdll = saved
                be._wait._fn = wait_fn
            res["native_noop_us"] = statistics.median(native)
            res["native_noop_us_blocks"] = native
            res["native_noop_share_of_period"] = res["native_noop_us"] / res["period_us"]
        be.close()
        assert not lib.violations, lib.violations
        assert be.errors == 0, be.last_error
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=20_000)
    ap.add_argument("--blocks", type=int, default=5)
    ap.add_argument("--rate", type=float, default=10_000.0, help="loop rate, Hz")
    a = ap.parse_args()
    import nidaqmx  # noqa: F401 - fail early with a clear message when the test extra is missing
    from importlib.metadata import version

    from puncture_rt.config.loading import load_rig

    rig = load_rig(REPO / "hal" / "nidaq-example.toml")
    no_alarm = rig.model_copy(update={"channels": rig.channels.model_copy(update={"position_invalid_di": None})})
    period_ns = round(1e9 / a.rate)
    with tempfile.TemporaryDirectory() as tmp:
        noop = _noop_library(Path(tmp))
        out = {"what": "per-cycle Python cost of NidaqBackend (wait + read + write), no NI hardware",
               "nidaqmx": version("nidaqmx"), "python": sys.version.split()[0], "cycles": a.cycles,
               "blocks": a.blocks, "native_noop_available": noop is not None,
               "with_alarm_line": _measure(rig, period_ns, a.cycles, a.blocks, noop),
               "without_alarm_line": _measure(no_alarm, period_ns, a.cycles, a.blocks, noop),
               "not_measured": "driver time inside the C calls and the PCIe round trip (no hardware here)"}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

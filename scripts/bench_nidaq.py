#!/usr/bin/env python
"""Per-cycle Python cost of the NI-DAQmx backend, measured without NI hardware.

Opens :class:`puncture_rt.hal.nidaq.NidaqBackend` on ``hal/nidaq-example.toml`` through
the real ``nidaqmx`` Python layer over the C-library stub of ``tests/nidaq_stub.py`` (no
NI driver needed). Then the C functions of a tick (DAQmxWaitForNextSampleClock,
DAQmxReadAnalogF64, DAQmxReadDigitalLines, DAQmxWriteAnalogScalarF64, and with the
fail-safe tables DAQmxControlWatchdogTask and DAQmxWriteDigitalLines) are swapped for a
native shared library whose functions return 0 at once (built here with ``cc``), and
``--cycles`` cycles of what the loop calls each tick are timed in ``--blocks`` blocks:
``wait_sample``, ``read`` (two AI channels, and the alarm line when wired) and ``write``.
That is the real ctypes path (our code, nidaqmx-python's layer, ctypes' argument
conversion) with a C side that costs nothing.

Medians over the blocks, beside the period, as this thread's CPU time (``cpu_us``, the
cost; it does not count time other jobs take the CPU away) and wall time (``wall_us``,
what a loaded host adds). Not measured: the driver's own time inside the C calls and the
PCIe round trip to the board (no hardware here).

Usage::

    .venv/bin/python scripts/bench_nidaq.py [--cycles 20000] [--blocks 5] [--rate 10000]
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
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
              "DAQmxWriteAnalogScalarF64", "DAQmxControlWatchdogTask", "DAQmxWriteDigitalLines")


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


def _time_cycles(be: Any, cycles: int, blocks: int) -> tuple[list[float], list[float]]:
    """Per-cycle CPU time of this thread and wall time, µs, one value per block."""
    from puncture_rt.hal.base import AnalogIn

    ain = AnalogIn()
    wait, read, write = be.wait_sample, be.read, be.write
    cpu: list[float] = []
    wall: list[float] = []
    gc.disable()
    try:
        for _ in range(blocks):
            c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
            for k in range(cycles):
                wait()
                read(k, ain)
                write(1e-4 * (k & 1023))
            c1, t1 = time.thread_time_ns(), time.perf_counter_ns()
            cpu.append((c1 - c0) / cycles / 1e3)
            wall.append((t1 - t0) / cycles / 1e3)
    finally:
        gc.enable()
    return cpu, wall


def _measure(rig: Any, period_ns: int, cycles: int, blocks: int, noop: Any) -> dict[str, Any]:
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
        for k in range(100):
            be.wait_sample()
            be.read(k, ain)
            be.write(0.0)
        res["c_calls_per_cycle"] = (len(lib.calls) - n0) / 100
        saved = (lib_importer._windll, lib_importer._cdll)
        lib_importer._windll = lib_importer._cdll = DaqFunctionImporter(noop)
        # the direct per-tick calls hold their C function from open: point them at the no-op one
        direct = [(obj, obj._fn, name) for obj, name in ((be._wait, "DAQmxWaitForNextSampleClock"),
                                                         (be._wdt_reset, "DAQmxControlWatchdogTask"),
                                                         (be._hb_write, "DAQmxWriteDigitalLines")) if obj is not None]
        for obj, fn, name in direct:
            obj._fn = getattr(noop, name)
            obj._fn.argtypes = fn.argtypes
        try:
            cpu, wall = _time_cycles(be, cycles, blocks)
        finally:
            lib_importer._windll, lib_importer._cdll = saved
            for obj, fn, _ in direct:
                obj._fn = fn
        res["cpu_us"] = statistics.median(cpu)
        res["cpu_us_blocks"] = [round(v, 2) for v in cpu]
        res["wall_us"] = statistics.median(wall)
        res["cpu_share_of_period"] = res["cpu_us"] / res["period_us"]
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
    from puncture_rt.config.rig import Failsafe, Heartbeat

    guarded = rig.model_copy(update={"nidaq": rig.nidaq.model_copy(update={  # the watchdog reset + heartbeat
        "failsafe": Failsafe(line="port1/line0"), "heartbeat": Heartbeat(line="port1/line1")})})
    period_ns = round(1e9 / a.rate)
    load1 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        noop = _noop_library(Path(tmp))
        if noop is None:
            sys.exit("bench_nidaq: needs a C compiler (cc) to build the no-op DAQmx library")
        out = {"what": "per-cycle Python cost of NidaqBackend (wait + read + write), no NI hardware",
               "nidaqmx": version("nidaqmx"), "python": sys.version.split()[0], "cycles": a.cycles,
               "blocks": a.blocks, "load_average_1min": load1, "cpus": os.cpu_count(),
               "with_alarm_line": _measure(rig, period_ns, a.cycles, a.blocks, noop),
               "without_alarm_line": _measure(no_alarm, period_ns, a.cycles, a.blocks, noop),
               "with_alarm_failsafe_heartbeat": _measure(guarded, period_ns, a.cycles, a.blocks, noop),
               "not_measured": "driver time inside the C calls and the PCIe round trip (no hardware here)"}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

"""The one-call tick against the Python-I/O tick, sample for sample.

On the simulated rig every tick is one compiled call (``tick.kernel.sim_tick``, through
its entry point); a body whose containers are not in an arena (as on NI-DAQmx) reads and
writes in Python around the same kernels (``tick.kernel.compute`` and ``record``). Both
run the same kernel source, so a lockstep run ticked one by one (``block=False``) must
record the same samples and events either way, including the armed ticks, the stop ramp
and its FINISH, a fault tripped while armed, and every injected fault.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from puncture_rt.core.compile import jit
from puncture_rt.config import laws
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.tick.body import LoopBody
from puncture_rt.run.clocks.lockstep import SimResult, simulate
from puncture_rt.core.sample import SAMPLE_DTYPE

pytestmark = pytest.mark.skipif(not jit.ENABLED, reason="the compiled path is off (PUNCTURE_RT_JIT=0 or no numba)")


def _sim(controller: ControllerName, *overrides: str, duration_s: float = 0.12, arm_ticks: int = 300) -> SimResult:
    cfg = resolve("configs/paper-cosine.toml", overrides=["telemetry.enabled=false", *overrides])
    return simulate(cfg, controller=controller, duration_s=duration_s, arm_ticks=arm_ticks, block=False)


def _both(monkeypatch: pytest.MonkeyPatch, controller: ControllerName, *overrides: str) -> tuple[SimResult, SimResult]:
    """(compiled per-tick path, Python path) of the same run."""
    fast = _sim(controller, *overrides)
    place = LoopBody._place

    def no_arena(self: LoopBody) -> bool:
        place(self)  # the rig and backend are still found
        return False

    monkeypatch.setattr(LoopBody, "_place", no_arena)
    slow = _sim(controller, *overrides)
    return fast, slow


def _events(res: SimResult) -> list[tuple[Any, ...]]:
    return [(e["t_ns"], e["seq"], e["kind"], repr(e["detail"])) for e in res.events]


@pytest.mark.parametrize("controller", laws.names())
def test_compiled_ticks_match_python_path(monkeypatch: pytest.MonkeyPatch, controller: str) -> None:
    # TDIC with the paper's impedance is stopped by the chatter check in its first ms; without the
    # session checks it runs into its stop ramp, which this test also compares
    off = ("supervisor.saturation_share_max=1.0", "supervisor.chatter_max_V=1e9",
           "supervisor.force_error_max_uN=1e9", "supervisor.k_hat_max_um_s2=1e12")
    fast, slow = _both(monkeypatch, controller, *(off if controller == "tdic" else ()))
    # tdic trips the force limit during its stop ramp here: a fault found by the compiled STOPPING check
    assert fast.summary.final_state == slow.summary.final_state in ("finished", "fault")
    assert fast.summary.fault == slow.summary.fault
    states = set(int(s) for s in fast.samples["state"])
    assert {1, 2, 3} <= states  # armed, running and stopping ticks were all compared
    assert len(fast.samples) == len(slow.samples)
    for name in SAMPLE_DTYPE.names:
        np.testing.assert_array_equal(fast.samples[name], slow.samples[name], err_msg=name)
    assert _events(fast) == _events(slow)


def test_fault_while_armed_matches_python_path(monkeypatch: pytest.MonkeyPatch) -> None:
    # the needle rests outside this envelope: the first armed tick's input check trips
    fast, slow = _both(monkeypatch, ControllerName.ARETDIC, "supervisor.position_min_um=150",
                       "supervisor.position_max_um=200")
    assert fast.summary.final_state == slow.summary.final_state == "fault"
    assert fast.summary.fault is not None and fast.summary.fault.check == "position_envelope"
    assert fast.summary.fault == slow.summary.fault
    for name in SAMPLE_DTYPE.names:
        np.testing.assert_array_equal(fast.samples[name], slow.samples[name], err_msg=name)
    assert _events(fast) == _events(slow)


@pytest.mark.parametrize("kind", ["force_nan", "position_nan", "force_stuck", "position_invalid", "force_offset",
                                  "read_error", "write_error"])
def test_injected_faults_in_the_one_call_tick_match_the_python_io_tick(monkeypatch: pytest.MonkeyPatch,
                                                                        kind: str) -> None:
    """The fault injector is one kernel: the one-call tick and the Python-I/O tick corrupt the same samples."""
    fault = f'faults=[{{kind="{kind}", at_s=0.05, duration_s=0.01, value=40.0}}]'
    fast, slow = _both(monkeypatch, ControllerName.ARETDIC, fault)
    assert fast.summary.final_state == slow.summary.final_state
    assert fast.summary.fault == slow.summary.fault
    if kind != "force_offset" and kind != "force_stuck":  # those two may stay inside the limits
        assert fast.summary.fault is not None
    for name in SAMPLE_DTYPE.names:
        np.testing.assert_array_equal(fast.samples[name], slow.samples[name], err_msg=name)
    assert _events(fast) == _events(slow)


def test_fault_injector_kernel() -> None:
    """faults_on_read / faults_write_fails over the measurement container: windows, the stuck value, read errors."""
    import math

    from puncture_rt.blocks.faults import FaultInjector, apply_on_read
    from puncture_rt.config.run import FaultInjection, FaultKind
    from puncture_rt.hal.base import M_F_UN, M_SIZE, M_X_UM, M_X_VALID

    inj = FaultInjector([FaultInjection(kind=FaultKind.FORCE_STUCK, at_s=1e-3, duration_s=1e-3),
                         FaultInjection(kind=FaultKind.FORCE_OFFSET, at_s=5e-3, duration_s=1e-3, value=2.5),
                         FaultInjection(kind=FaultKind.READ_ERROR, at_s=7e-3, duration_s=1e-3),
                         FaultInjection(kind=FaultKind.POSITION_INVALID, at_s=7e-3, duration_s=1e-3),
                         FaultInjection(kind=FaultKind.WRITE_ERROR, at_s=9e-3, duration_s=1e-3)])
    m = jit.zeros(M_SIZE)

    def read(t_ns: int, f_uN: float) -> tuple[int, float]:
        m[M_F_UN], m[M_X_UM], m[M_X_VALID] = f_uN, 7.0, 1.0
        return int(apply_on_read(inj.table, t_ns, m, 0)), float(m[M_F_UN])

    assert read(0, 1.0) == (0, 1.0)
    assert read(1_000_000, 3.0) == (0, 3.0) and read(1_500_000, 4.0) == (0, 3.0)  # stuck at its first value
    assert read(2_000_000, 5.0) == (0, 5.0)  # the window ended: the stuck value is forgotten
    assert read(5_000_000, 1.0) == (0, 3.5)  # offset, µN
    st, _ = read(7_000_000, 1.0)
    assert st == 1 and m[M_X_VALID] == 0.0 and m[M_X_UM] == 7.0  # the read error keeps what was read
    assert not inj.write_fails(8_999_999) and inj.write_fails(9_000_000) and not inj.write_fails(10_000_000)
    assert not math.isnan(m[M_F_UN])


def test_tick_uses_the_compiled_entry_point() -> None:
    """The per-tick call skips numba's dispatcher, and the body falls back to Python without an arena."""
    from puncture_rt.config.loading import resolve as load
    from puncture_rt.tick.kernel import sim_tick
    from puncture_rt.run.sinks import BlockSink
    from puncture_rt.tick.compose import build_body

    cfg = load("configs/paper-cosine.toml", overrides=["telemetry.enabled=false"])
    body = build_body(cfg, BlockSink(lambda b: None, lambda *a: None))
    assert body._sim_tick is not sim_tick and body._sim_tick is not None
    assert type(body._sim_tick).__name__ == "builtin_function_or_method"

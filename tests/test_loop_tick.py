"""The per-tick compiled path of the loop body against its Python path, sample for sample.

On the simulated rig a RUNNING, ARMED or STOPPING tick is one compiled call
(``loop.kernel.sim_tick``, called through its entry point); any other tick, and every
tick of a body whose containers are not in an arena, goes through the HAL's
read/write and the supervisor's checks one call at a time. Both run the same
kernels, so a lockstep run ticked one by one (``block=False``) must record the same
samples and events either way, including the armed ticks, the stop ramp and its
FINISH, and a fault tripped while armed.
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
    fast, slow = _both(monkeypatch, controller)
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

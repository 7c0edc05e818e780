"""The Python side of the loop body: its lifecycle, the ticks Python finishes, the sample's assembly.

:class:`BodyShell` is the base of :class:`~puncture_rt.tick.body.LoopBody`, which wires the
components and runs the compiled tick. What is here runs only when the kernel hands a
tick back (a fault, a phase end, the scenario's end, a failed write), on a lifecycle
command, or on the interpreted path; its arithmetic is the kernels' (:mod:`puncture_rt.tick.kernel`).
"""

from __future__ import annotations

import math
from typing import Any

from puncture_rt.blocks.controllers.base import Controller
from puncture_rt.blocks.fault import Fault, blackbox_range
from puncture_rt.blocks.faults import FaultInjector
from puncture_rt.blocks.references.sequence import PhaseSequence
from puncture_rt.blocks.supervisor import Supervisor
from puncture_rt.core.compile import jit
from puncture_rt.core.lifecycle import Command, Lifecycle, State
from puncture_rt.hal.base import Measurement, Status
from puncture_rt.hal.rig import Rig
from puncture_rt.tick.kernel import (CORE_DUE, CORE_FAULT, EXIT_CORE, EXIT_WRITE, O_FAULT, O_FR, O_LIMITED, O_READ,
                                     O_U, O_U_RAW, O_XR, TickKernels, stop_ramp)
from puncture_rt.tick.phase import PhaseTable
from puncture_rt.tick.ports import RigPort, Sink
from puncture_rt.tick.table import TickTable

_RUNNING_STATE = State.RUNNING
_OK = Status.OK


class BodyShell:
    """Lifecycle, finishing and sample assembly of a :class:`~puncture_rt.tick.body.LoopBody` (its attributes)."""

    rig: RigPort
    ctl: Controller
    seqn: PhaseSequence
    sup: Supervisor
    faults: FaultInjector
    safe_V: float
    lifecycle: Lifecycle
    m: Measurement
    fault: Fault | None
    u_V: float
    last_seq: int
    last_t_ns: int
    phases: PhaseTable
    table: TickTable
    _sink: Sink
    _emit_row: Any
    _k: TickKernels
    _stop_step: float
    _t_run0: int
    _stop_reason: str
    _last_wst: Status
    _mc: Any
    _out: Any
    _hw: Rig
    _fused: bool
    _noise: Any
    _compute: Any
    _record: Any

    @property
    def sink(self) -> Sink:
        """Where samples and events go."""
        return self._sink

    @sink.setter
    def sink(self, sink: Sink) -> None:
        self._sink = sink
        self._emit_row = sink.emit_row  # bound once: the per-tick hand-off

    def _load_phase(self, idx: int) -> None:
        raise NotImplementedError  # LoopBody's: it places the containers for the one-call tick

    # --- lifecycle -------------------------------------------------------------------
    @property
    def stop_ramp_ticks_max(self) -> int:
        """The most ticks the stop ramp can take: the full voltage range at the stop slew."""
        span = self.sup.u_max - self.sup.u_min
        return math.ceil(span / self._stop_step) + 1

    @property
    def state(self) -> State:
        """Current lifecycle state."""
        return self.lifecycle.state

    @property
    def output_safe(self) -> bool:
        """The last write succeeded and the rig's output is the safe voltage."""
        return self._last_wst is Status.OK and abs(self.rig.applied_u_V - self.safe_V) <= 1e-9

    def activate(self) -> Status:
        """Rig on_activate: the output goes live at the safe voltage (the rig is already open)."""
        self._last_wst = self.rig.activate(self.safe_V)
        self.u_V = self.safe_V
        return self._last_wst

    def deactivate(self) -> Status:
        """Rig on_deactivate: leave the output at the safe voltage; safe to call twice.

        While an injected write error is active the rig is not touched (the write would
        fail), and :attr:`output_safe` stays false.
        """
        if self.faults.enabled and self.faults.write_fails(self.last_t_ns):
            self._last_wst = Status.ERROR
        else:
            self._last_wst = self.rig.deactivate(self.safe_V)
        return self._last_wst

    def command(self, cmd: Command, *, t_ns: int, seq: int, reason: str = "") -> None:
        """Apply a lifecycle command (raises LifecycleError out of order) and record it."""
        old, new = self.lifecycle.apply(cmd)
        self._hooks(old, new)
        if new is State.RUNNING:
            self._t_run0 = t_ns
            self.table.set_run0(t_ns)
            self.seqn.reset()
        if cmd is Command.STOP:
            self._stop_reason = reason or "stop"
        if self._fused and self._noise is not None:  # a read outside the tick (a tare) may have switched blocks
            self.table.sync_noise(self._noise)
        detail: dict[str, object] = {"from": old.name.lower(), "to": new.name.lower(), "command": cmd.value}
        if reason:
            detail["reason"] = reason
        self.sink.event(t_ns, seq, "transition", detail)

    def _hooks(self, old: State, new: State) -> None:
        """The components' activate/deactivate hooks for one transition."""
        if new is State.RUNNING:
            self.ctl.on_activate(self.rig.applied_u_V)
            self.sup.on_activate(self.u_V)
        elif old is State.RUNNING:
            self.ctl.on_deactivate()
        if new is State.ARMED:
            self.fault = None
            self.sup.on_activate(self.u_V)

    def _trip(self, fault: Fault) -> None:
        self.fault = fault
        old, new = self.lifecycle.apply(Command.TRIP)
        self._hooks(old, new)
        detail = fault.to_dict()
        n = self.sup.lim.blackbox_samples
        if n:  # every sample is recorded: the range before the fault is in the file
            detail["blackbox"] = blackbox_range(fault.seq, n)
        self.sink.event(fault.t_ns, fault.seq, "fault", detail)

    def _write(self, u_V: float, t_ns: int) -> Status:
        """One HAL write; an injected write error keeps the write from reaching the DAQ."""
        if self.faults.enabled and self.faults.write_fails(t_ns):
            st = Status.ERROR
        else:
            st = self.rig.write(u_V)
        self._last_wst = st
        return st

    def _entry_points(self) -> None:
        """The Python-I/O tick's kernels, bound to this body's argument types once."""
        ph = self.phases
        self._compute = jit.entry_point(self._k.compute, 0, 0, 0, 0, 0, 0, self._mc, self.faults.table, self.sup.state,
                                        self.sup.params, self.ctl.state, self.ctl.params, self.seqn.state, ph.ph,
                                        ph.pos_pr, ph.frc_pr, self._out)
        self._record = jit.entry_point(self._k.record, self.table.rec, 0, 0, 0, 0, 0, 0.0, False, self._mc, self._out,
                                       self.ctl.state, ph.ph, self.seqn.state)

    def _emit(self, seq: int, t_ns: int, lateness_ns: int, state_code: int, applied_V: float,
              write_error: bool) -> None:
        """The tick's sample, assembled by the kernel's one record (:func:`~puncture_rt.tick.kernel.record`), emitted."""
        if self._record is None:
            self._entry_points()
        self._record(self.table.rec, 0, seq, t_ns, lateness_ns, state_code, applied_V, write_error, self._mc,
                     self._out, self.ctl.state, self.phases.ph, self.seqn.state)
        self._emit_row(self.table.raw)
        self.last_seq = seq
        self.last_t_ns = t_ns

    def _kernel_stopped(self, seq: int, t_ns: int, lateness_ns: int, state: State, why: int, detail: int) -> State:
        """Finish a tick that the kernel stopped inside (``why``, ``detail``).

        RUNNING: as after :func:`~puncture_rt.tick.kernel.body_core` or a failed write.
        ARMED/STOPPING (a check tripped, or the stop ramp reached the safe output) and
        FAULT/FINISHED (only a failed write stops them): the write, the stop ramp's end,
        the trip and the sample in :meth:`_output`.
        """
        status = _OK if self._out[O_READ] == 0.0 else Status.ERROR
        if state is _RUNNING_STATE:
            if why == EXIT_CORE:
                return self._after_core(seq, t_ns, lateness_ns, status, detail)
            return self._after_write_failed(seq, t_ns, lateness_ns, status)
        if why == EXIT_CORE and detail == CORE_FAULT:
            self._trip(self.sup.fault_from(int(self._out[O_FAULT]), t_ns, seq))
            state = State.FAULT
        return self._output(seq, t_ns, lateness_ns, status, state, self.safe_V, False, 0.0, 0.0,
                            written=Status.ERROR if why == EXIT_WRITE else None)

    def _after_core(self, seq: int, t_ns: int, lateness_ns: int, status: Status, r: int) -> State:
        """Finish a RUNNING tick after :func:`~puncture_rt.tick.kernel.body_core` returned ``r``."""
        out = self._out
        state = State.RUNNING
        if r == CORE_FAULT:
            self._trip(self.sup.fault_from(int(out[O_FAULT]), t_ns, seq))
            return self._output(seq, t_ns, lateness_ns, status, State.FAULT, self.safe_V, False, 0.0, 0.0)
        if r == CORE_DUE:
            state = self._phase_change(seq, t_ns)
            if state is State.STOPPING:
                return self._output(seq, t_ns, lateness_ns, status, state, self.safe_V, False, 0.0, 0.0)
            ph = self.phases
            self._k.body_core(1, self.sup.state, self.sup.params, self.ctl.state, self.ctl.params, self.seqn.state, ph.ph,
                      ph.pos_pr, ph.frc_pr, self._mc, seq, t_ns - self._t_run0, 0, int(status), out)
        self.u_V = out[O_U]
        return self._output(seq, t_ns, lateness_ns, status, state, out[O_U_RAW], out[O_LIMITED] > 0.5,
                            out[O_XR], out[O_FR])

    def _phase_change(self, seq: int, t_ns: int) -> State:
        """The phase is due to end (or the run-length cap is reached): events, the next phase, or the stop."""
        m = self.m
        t_run = t_ns - self._t_run0
        seqn = self.seqn
        idx = seqn.index
        if seqn.due(t_run, m.f_uN, m.x_um):
            idx += 1
            if idx < len(seqn.phases):
                if idx > 0:
                    self.sink.event(t_ns, seq, "phase_end", {"index": idx - 1, "name": seqn.names[idx - 1],
                                                             "reason": seqn.end_reason})
                ph = seqn.enter(idx, t_run_ns=t_run, x_um=m.x_um, f_uN=m.f_uN)
                self.ctl.set_impedance(ph.impedance, bumpless=ph.bumpless)
                self._load_phase(idx)
                self.sink.event(t_ns, seq, "phase", {"index": idx, "name": ph.name,
                                                     "impedance": ph.impedance.model_dump()})
        limit = seqn.limit_ns
        if idx >= len(seqn.phases) or (limit is not None and t_run >= limit):
            self.command(Command.STOP, t_ns=t_ns, seq=seq, reason="scenario complete")
            return State.STOPPING
        return State.RUNNING

    # (10 parameters: the tick's times, its state and the command fields of its sample)
    def _output(self, seq: int, t_ns: int, lateness_ns: int, status: Status, state: State, u_raw: float,
                limited: bool, xr: float, fr: float, written: Status | None = None) -> State:
        """A tick Python finishes: the write, the stop ramp, a write fault, and the sample.

        ``written``: the write has been made already (by the kernel, or the Python-I/O
        tick) with this status.
        """
        rig = self.rig
        if state is State.STOPPING:
            u = float(stop_ramp(self.u_V, self.safe_V, self._stop_step))
            self.u_V = u
            u_raw = u
            if u == self.safe_V:
                self.command(Command.FINISH, t_ns=t_ns, seq=seq, reason=self._stop_reason)
                state = State.FINISHED
        elif state is not State.RUNNING:
            self.u_V = self.safe_V
        running = state is State.RUNNING
        if written is None:
            wst = self._write(self.u_V, t_ns)
        else:
            wst = self._last_wst = written
        applied = rig.applied_u_V
        if running:
            self.ctl.applied(applied)
        if wst is not Status.OK and (running or state is State.STOPPING or state is State.ARMED):
            check = getattr(getattr(self._hw, "backend", None), "fault_check", "") or "hal_write_error"
            self._trip(Fault(check, float(wst), 0.0, t_ns, seq))  # the backend may name the cause
            state = State.FAULT
            self.u_V = self.safe_V
            # the safe write is checked and recorded: this tick's sample shows what it left
            self._write(self.safe_V, t_ns)
            applied = rig.applied_u_V
        if self._last_wst is not Status.OK:
            wst = self._last_wst
        out = self._out
        out[O_XR] = xr
        out[O_FR] = fr
        out[O_U_RAW] = u_raw
        out[O_LIMITED] = 1.0 if limited else 0.0
        out[O_READ] = 0.0 if status is Status.OK else 1.0
        self._emit(seq, t_ns, lateness_ns, int(state), applied, wst is not Status.OK)
        return state

    def _after_write_failed(self, seq: int, t_ns: int, lateness_ns: int = 0, status: Status = _OK) -> State:
        """Finish a RUNNING tick whose write failed (as :meth:`_output` does after a failed write)."""
        out = self._out
        self.u_V = out[O_U]
        return self._output(seq, t_ns, lateness_ns, status, State.RUNNING, out[O_U_RAW], out[O_LIMITED] > 0.5,
                            out[O_XR], out[O_FR], written=Status.ERROR)

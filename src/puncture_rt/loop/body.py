"""The loop body, written once for both clocks (lockstep simulation and fixed-rate run).

    HAL.read → faults → supervisor.check → reference(t) → controller.step
      → supervisor.limit(u) → HAL.write(u) → controller.applied(u) → emit(sample)

The body owns the lifecycle. It does no I/O of its own: samples and events go to a
:class:`Sink` (a block buffer for MCAP in lockstep, the shared-memory ring in ``run``).
"""

from __future__ import annotations

import math
from typing import Protocol

from puncture_rt.controllers.base import Controller
from puncture_rt.hal.base import Measurement, Status
from puncture_rt.loop.faults import FaultInjector
from puncture_rt.loop.lifecycle import Command, Lifecycle, State
from puncture_rt.loop.supervisor import Fault, Supervisor, blackbox_range
from puncture_rt.recording.schema import FLAG_F_VALID, FLAG_LIMITED, FLAG_READ_ERROR, FLAG_WRITE_ERROR, FLAG_X_VALID
from puncture_rt.references.sequence import PhaseSequence


class RigPort(Protocol):
    """What the body needs of a rig (see :class:`puncture_rt.hal.rig.Rig`)."""

    applied_u_V: float

    def open(self) -> None: ...
    def close(self) -> None: ...
    def activate(self, safe_u_V: float) -> Status: ...
    def deactivate(self, safe_u_V: float) -> Status: ...
    def read(self, t_ns: int, m: Measurement) -> Status: ...
    def write(self, u_V: float) -> Status: ...


class Sink(Protocol):
    """Where the body hands samples (tuples in FIELD_NAMES order) and events."""

    def emit(self, rec: tuple[int | float, ...]) -> None: ...
    def event(self, t_ns: int, seq: int, kind: str, detail: dict[str, object]) -> None: ...


class LoopBody:
    """One control tick, any clock.

    Parameters
    ----------
    rig
        The HAL rig (physical units).
    controller
        One of the four controllers.
    sequence
        The scenario's phases.
    supervisor
        Safety checks and output limits.
    faults
        Configured fault injection (empty: off).
    sink
        Receives every sample and event.
    safe_voltage_V, stop_slew_V_per_s, dt_s
        Safe output, stop-ramp rate and control period.
    gap_policy
        Call :meth:`Controller.on_gap` on a running tick that follows missed periods
        (``loop.gap_policy = "hold"``); False feeds the controller as if Δt were constant.

    Lifecycle hooks (ros2_control's on_activate / on_deactivate): :meth:`activate` and
    :meth:`deactivate` bracket a run (the rig's output goes live at the safe voltage and
    is left there); START activates the controller (a fresh state: clean integrators,
    k̂ = k̂(0), primed histories) and the supervisor (watchdogs, slew limiter); leaving
    RUNNING deactivates the controller; ARM and RECOVER re-activate the supervisor.
    """

    def __init__(self, *, rig: RigPort, controller: Controller, sequence: PhaseSequence,
                 supervisor: Supervisor, faults: FaultInjector, sink: Sink,
                 safe_voltage_V: float, stop_slew_V_per_s: float, dt_s: float, gap_policy: bool = True) -> None:
        self.rig = rig
        self.ctl = controller
        self.seqn = sequence
        self.sup = supervisor
        self.faults = faults
        self.sink = sink
        self.safe_V = safe_voltage_V
        self._stop_step = stop_slew_V_per_s * dt_s
        self.lifecycle = Lifecycle()
        self.m = Measurement()
        self.fault: Fault | None = None
        self.u_V = safe_voltage_V
        self._t_run0 = 0
        self._k_f = sequence.phases[0].impedance.k_f
        self._stop_reason = ""
        self.last_seq = -1
        self.last_t_ns = 0
        self.gap_policy = gap_policy
        self._last_wst = Status.OK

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
            self.seqn.reset()
        if cmd is Command.STOP:
            self._stop_reason = reason or "stop"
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

    # --- one tick ------------------------------------------------------------------
    def tick(self, seq: int, t_ns: int, lateness_ns: int = 0, missed: int = 0) -> State:
        """Run one tick at time t_ns (ns since t0). Returns the state after the tick."""
        m = self.m
        rig = self.rig
        status = rig.read(t_ns, m)
        m.t_ns = t_ns
        if self.faults.enabled:
            status = self.faults.on_read(t_ns, m, status)
        state = self.lifecycle.state
        sup = self.sup
        fault: Fault | None = None
        if state is State.RUNNING or state is State.STOPPING:
            fault = sup.check_timing(missed, seq, t_ns)
        if fault is None and (state is State.RUNNING or state is State.STOPPING or state is State.ARMED):
            fault = sup.check_inputs(m, status, seq)
        if fault is not None:
            self._trip(fault)
            state = State.FAULT

        ctl_out = self.ctl.out
        xr = fr = 0.0
        u_raw = self.safe_V
        limited = False
        phase = max(self.seqn.index, 0)
        if state is State.RUNNING:
            t_run = t_ns - self._t_run0
            seqn = self.seqn
            idx = seqn.index
            if seqn.due(t_run, m.f_uN):
                idx += 1
                if idx < len(seqn.phases):
                    if idx > 0:
                        self.sink.event(t_ns, seq, "phase_end", {"index": idx - 1, "name": seqn.names[idx - 1],
                                                                 "reason": seqn.end_reason})
                    ph = seqn.enter(idx, t_run_ns=t_run, x_um=m.x_um, f_uN=m.f_uN)
                    self.ctl.set_impedance(ph.impedance, bumpless=ph.bumpless)
                    self._k_f = ph.impedance.k_f
                    self.sink.event(t_ns, seq, "phase", {"index": idx, "name": ph.name,
                                                         "impedance": ph.impedance.model_dump()})
            limit = seqn.limit_ns
            if idx >= len(seqn.phases) or (limit is not None and t_run >= limit):
                self.command(Command.STOP, t_ns=t_ns, seq=seq, reason="scenario complete")
                state = State.STOPPING
            else:
                ph = seqn.phases[idx]
                phase = idx
                tau = (t_run - seqn.entered_ns) * 1e-9
                xr, xrd, xrdd = ph.position.at(tau)
                fr, _, _ = ph.force.at(tau)
                if missed and self.gap_policy:
                    self.ctl.on_gap(missed)
                ctl_out = self.ctl.step(m.x_um, m.f_uN, xr, xrd, xrdd, fr)
                u_raw = ctl_out.u_V
                self.u_V, limited = sup.limit(u_raw)
        if state is State.STOPPING:
            u = self.u_V
            d = self.safe_V - u
            step = self._stop_step
            u = self.safe_V if abs(d) <= step else u + (step if d > 0 else -step)
            self.u_V = u
            u_raw = u
            if u == self.safe_V:
                self.command(Command.FINISH, t_ns=t_ns, seq=seq, reason=self._stop_reason)
                state = State.FINISHED
        elif state is not State.RUNNING:
            self.u_V = self.safe_V

        wst = self._write(self.u_V, t_ns)
        applied = rig.applied_u_V
        if state is State.RUNNING:
            self.ctl.applied(applied)
        if wst is not Status.OK and (state is State.RUNNING or state is State.STOPPING or state is State.ARMED):
            self._trip(Fault("hal_write_error", float(wst), 0.0, t_ns, seq))
            state = State.FAULT
            self.u_V = self.safe_V
            # the safe write is checked and recorded: this tick's sample shows what it left
            self._write(self.safe_V, t_ns)
            applied = rig.applied_u_V
        if self._last_wst is not Status.OK:
            wst = self._last_wst
        flags = ((FLAG_X_VALID if m.x_valid else 0) | (FLAG_F_VALID if m.f_valid else 0)
                 | (FLAG_READ_ERROR if status is not Status.OK else 0)
                 | (FLAG_WRITE_ERROR if wst is not Status.OK else 0) | (FLAG_LIMITED if limited else 0))
        self.sink.emit((seq, t_ns, lateness_ns, t_ns * 1e-9, m.x_um, m.f_uN, xr, fr, applied, u_raw,
                        ctl_out.s, ctl_out.sigma, ctl_out.k_hat, ctl_out.H_hat, ctl_out.Xi, self._k_f,
                        phase, int(state), flags, 0))
        self.last_seq = seq
        self.last_t_ns = t_ns
        return state

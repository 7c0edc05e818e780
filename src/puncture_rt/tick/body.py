"""The loop body, written once for both clocks (lockstep simulation and fixed-rate run).

    HAL.read → faults → supervisor.check → reference(t) → controller.step
      → supervisor.limit(u) → HAL.write(u) → controller.applied(u) → emit(sample)

The body owns the lifecycle. It does no I/O of its own: samples and events go to a
:class:`Sink` (a block buffer for MCAP in lockstep, the shared-memory ring in ``run``).
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from puncture_rt.core.compile import jit
from puncture_rt.blocks.controllers.base import Controller
from puncture_rt.blocks.controllers.kernel import OUT_H_HAT, OUT_K_HAT, OUT_S, OUT_SIGMA, OUT_XI
from puncture_rt.hal.base import Measurement, Status

from puncture_rt.hal.base import AIN_SIZE, M_F_UN, M_F_VALID, M_SIZE, M_T_NS, M_X_UM, M_X_VALID
from puncture_rt.blocks.faults import FaultInjector
from puncture_rt.core.lifecycle import Command, Lifecycle, State
from puncture_rt.blocks.supervisor import Fault, Supervisor, blackbox_range
from puncture_rt.tick.kernel import (C_AIN, C_CTL_PR, C_CTL_ST, C_DPR, C_DST, C_FRC_PR, C_M, C_NOISE_F, C_NOISE_X,
                                     C_OUT, C_PH, C_POS_PR, C_PPR, C_PST, C_RPR, C_SQ_ST, C_SUP_PR, C_SUP_ST,
                                     T_REC, T_RUN0, T_SIZE, BUILTIN, TickKernels)
from puncture_rt.tick.kernel import (CORE_DUE, CORE_FAULT, EXIT_CORE, EXIT_DONE, EXIT_NOISE, EXIT_WRITE, O_APPLIED,
                                     O_FAULT, O_LIMITED, O_SIZE, O_U, O_U_RAW, O_XR, O_FR, PH_DROP_UN, PH_DURATION_NS,
                                     PH_FRC_KIND, PH_INDEX, PH_K_F, PH_LAST_RUNS_ON, PH_LIMIT_NS, PH_POS_KIND, PH_SAFE_V,
                                     PH_SIZE, PH_STOP_STEP, sample_flags, stop_ramp)
from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.blocks.references.sequence import PhaseSequence

_RUNNING = int(State.RUNNING)
_RUNNING_STATE = State.RUNNING
_ARMED_STATE = State.ARMED
_FAULT_STATE = State.FAULT
_FAULT = int(State.FAULT)
_STOPPING_STATE = State.STOPPING
_ARMED = int(State.ARMED)
_STOPPING = int(State.STOPPING)
_OK = Status.OK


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
    def emit_row(self, raw: memoryview) -> None: ...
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
                 safe_voltage_V: float, stop_slew_V_per_s: float, dt_s: float, gap_policy: bool = True,
                 arena: jit.Arena | None = None, kernels: TickKernels = BUILTIN) -> None:
        self.rig = rig
        self._k = kernels  # the tick's kernels: the package's, or linked against a plugin's law (tick.compose)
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
        # the kernels' containers (hal.rig M_*, loop.kernel O_* and PH_*); the components keep theirs
        self._mc = jit.zeros(M_SIZE)
        self._out = jit.zeros(O_SIZE)
        self._ph = jit.zeros(PH_SIZE)
        self._ctl_st, self._ctl_pr = controller.state, controller.params
        self._sup_st, self._sup_pr = supervisor.state, supervisor.params
        self._sq_st = sequence.state
        self._pos_pr: jit.FloatBuf = None
        self._frc_pr: jit.FloatBuf = None
        self._ain = jit.zeros(AIN_SIZE)
        self._arena = arena
        self._hw: Any = rig          # the rig itself (behind a timing proxy in `run`): see _place
        self._backend: Any = None    # its DAQ backend
        self._offs = np.full(T_SIZE, -1, dtype=np.int64)  # sim_tick's table: offsets, START time, the sample
        self._offs[T_RUN0] = 0
        self._raw = self._offs[T_REC:].view(np.uint8)[:SAMPLE_DTYPE.itemsize]
        self._raw_mv: memoryview = self._raw.data   # what the sinks copy from (no buffer export per tick)
        self._arena_buf: Any = arena.buf if arena is not None else None
        self._sim_tick: Any = None  # sim_tick's entry point (set with the arena, _load_phase)
        self._noise_offs: dict[int, int] = {}  # id → arena offset of the DAQ's four noise containers (_place)
        self._sim_noise = False  # the backend is the simulated DAQ, with its two noise pairs (_place)
        self._load_phase(0)

    @property
    def sink(self) -> Sink:
        """Where samples and events go."""
        return self._sink

    @sink.setter
    def sink(self, sink: Sink) -> None:
        self._sink = sink
        self._emit_row = sink.emit_row  # bound once: the per-tick hand-off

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
            self._offs[T_RUN0] = t_ns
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
        """Run one tick at time t_ns (ns since t0). Returns the state after the tick.

        A RUNNING, ARMED, STOPPING or FAULT tick on the simulated rig without injected faults is
        one compiled call (:func:`~puncture_rt.tick.kernel.sim_tick`), finished in Python
        only when the kernel stops inside it (:meth:`_kernel_stopped`); any other goes
        through the HAL's ``read``/``write`` around :func:`~puncture_rt.tick.kernel.body_core`.
        """
        if self._kernel_ok and self._backend.fast_ok:  # _rig_in_kernel, inlined: this is the per-tick path
            state = self.lifecycle.state
            code = -1
            if state is _RUNNING_STATE:
                if missed and self.gap_policy:
                    self.ctl.on_gap(missed)
                code = _RUNNING
            elif state is _ARMED_STATE or state is _STOPPING_STATE:
                self._out[O_U] = self.u_V  # the stop ramp's start
                code = _ARMED if state is _ARMED_STATE else _STOPPING
            elif state is _FAULT_STATE:  # latched (run --wait-for-start): the safe output, no checks
                code = _FAULT
            if code >= 0:  # one compiled call; Python finishes what the kernel hands back
                why, detail, applied, u = self._sim_tick(self._arena_buf, self._offs, seq, t_ns, lateness_ns, missed,
                                                         code)
                if why == EXIT_NOISE:
                    self._next_noise()
                    why, detail, applied, u = self._sim_tick(self._arena_buf, self._offs, seq, t_ns, lateness_ns,
                                                             missed, code)
                rig = self._hw
                rig.last_t_ns = t_ns
                self.last_seq = seq
                self.last_t_ns = t_ns
                if why == EXIT_DONE:
                    rig.applied_u_V = applied
                    self.u_V = u
                    self._last_wst = _OK
                    self._emit_row(self._raw_mv)
                    return state
                self._from_kernel(t_ns)
                return self._kernel_stopped(seq, t_ns, lateness_ns, state, why, detail)
        m = self.m
        status = self.rig.read(t_ns, m)
        if self._fast_ok:  # the read may have switched noise blocks: the compiled tick must see the new pair
            self._sync_noise()
        m.t_ns = t_ns
        if self.faults.enabled:
            status = self.faults.on_read(t_ns, m, status)
        if self.lifecycle.state is State.RUNNING:
            if missed and self.gap_policy:
                self.ctl.on_gap(missed)
            mc = self._mc
            mc[M_F_UN] = m.f_uN
            mc[M_X_UM] = m.x_um
            mc[M_F_VALID] = 1.0 if m.f_valid else 0.0
            mc[M_X_VALID] = 1.0 if m.x_valid else 0.0
            mc[M_T_NS] = t_ns
            r = self._k.body_core(0, self._sup_st, self._sup_pr, self._ctl_st, self._ctl_pr, self._sq_st, self._ph,
                          self._pos_pr, self._frc_pr, mc, seq, t_ns - self._t_run0, missed, int(status), self._out)
            return self._after_core(seq, t_ns, lateness_ns, status, r)
        return self._not_running(seq, t_ns, lateness_ns, missed, status)

    @property
    def _rig_in_kernel(self) -> bool:
        """Whether the rig side of a tick can run in compiled code now: the simulated rig with every
        container in the arena (compiled path), and no fault injected (by the run or into the rig)."""
        return self._kernel_ok and self._backend.fast_ok

    def _in_kernel(self) -> bool:
        """Whether a tick runs wholly in compiled code now: :attr:`_rig_in_kernel`, and RUNNING."""
        return self._rig_in_kernel and self.lifecycle.state is _RUNNING_STATE

    def _kernel_stopped(self, seq: int, t_ns: int, lateness_ns: int, state: State, why: int, detail: int) -> State:
        """Finish a tick that :func:`~puncture_rt.tick.kernel.sim_tick` stopped inside (``why``, ``detail``).

        RUNNING: as after :func:`~puncture_rt.tick.kernel.body_core` or a failed write.
        ARMED/STOPPING (the kernel ran :meth:`_not_running`'s checks and stopped before the
        write when one tripped or the stop ramp reached the safe output) and FAULT (only a
        failed write stops it): as :meth:`_not_running`.
        """
        if state is _RUNNING_STATE:
            if why == EXIT_CORE:
                return self._after_core(seq, t_ns, lateness_ns, Status.OK, detail)
            return self._after_write_failed(seq, t_ns, lateness_ns)
        if why == EXIT_CORE and detail == CORE_FAULT:
            self._trip(self.sup.fault_from(int(self._out[O_FAULT]), t_ns, seq))
            state = State.FAULT
        return self._output(seq, t_ns, lateness_ns, Status.OK, state, self.safe_V, False, 0.0, 0.0,
                            written=Status.ERROR if why == EXIT_WRITE else None)

    def _not_running(self, seq: int, t_ns: int, lateness_ns: int, missed: int, status: Status) -> State:
        """The tick in ARMED, STOPPING, FAULT or FINISHED (the supervisor's checks, the stop ramp)."""
        state = self.lifecycle.state
        sup = self.sup
        fault: Fault | None = None
        if state is State.STOPPING:
            fault = sup.check_timing(missed, seq, t_ns)
        if fault is None and (state is State.STOPPING or state is State.ARMED):
            fault = sup.check_inputs(self.m, status, seq)
        if fault is not None:
            self._trip(fault)
            state = State.FAULT
        return self._output(seq, t_ns, lateness_ns, status, state, self.safe_V, False, 0.0, 0.0)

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
            self._k.body_core(1, self._sup_st, self._sup_pr, self._ctl_st, self._ctl_pr, self._sq_st, self._ph,
                      self._pos_pr, self._frc_pr, self._mc, seq, t_ns - self._t_run0, 0, int(status), out)
        self.u_V = out[O_U]
        return self._output(seq, t_ns, lateness_ns, status, state, out[O_U_RAW], out[O_LIMITED] > 0.5,
                            out[O_XR], out[O_FR])

    def _phase_change(self, seq: int, t_ns: int) -> State:
        """The phase is due to end (or the run-length cap is reached): events, the next phase, or the stop."""
        m = self.m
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
                self._load_phase(idx)
                self.sink.event(t_ns, seq, "phase", {"index": idx, "name": ph.name,
                                                     "impedance": ph.impedance.model_dump()})
        limit = seqn.limit_ns
        if idx >= len(seqn.phases) or (limit is not None and t_run >= limit):
            self.command(Command.STOP, t_ns=t_ns, seq=seq, reason="scenario complete")
            return State.STOPPING
        return State.RUNNING

    def _load_phase(self, idx: int) -> None:
        """Point the kernels at phase ``idx``: its end conditions and references."""
        seqn = self.seqn
        cp = seqn.phases[idx]
        ph = self._ph
        ph[PH_DURATION_NS] = float(cp.duration_ns)
        ph[PH_DROP_UN] = math.nan if cp.force_drop_uN is None else float(cp.force_drop_uN)
        ph[PH_LAST_RUNS_ON] = 1.0 if (seqn.limit_ns is not None and idx == len(seqn.phases) - 1) else 0.0
        ph[PH_LIMIT_NS] = -1.0 if seqn.limit_ns is None else float(seqn.limit_ns)
        ph[PH_POS_KIND] = float(cp.position.kind)
        ph[PH_FRC_KIND] = float(cp.force.kind)
        ph[PH_K_F] = float(cp.impedance.k_f)
        ph[PH_INDEX] = float(idx)
        ph[PH_SAFE_V] = self.safe_V
        ph[PH_STOP_STEP] = self._stop_step
        self._pos_pr = cp.position.params
        self._frc_pr = cp.force.params
        self._fast_ok = self._place()
        if self._fast_ok and self._sim_tick is None:  # the arena and the table stay the same objects
            self._sim_tick = jit.entry_point(self._k.sim_tick, self._arena_buf, self._offs, 0, 0, 0, 0, _RUNNING)
        self._kernel_ok = self._fast_ok and not self.faults.enabled  # the injector's faults are fixed at build

    def _place(self) -> bool:
        """Fill the offsets table of :func:`~puncture_rt.tick.kernel.sim_tick`; whether every container is in the arena."""
        ar = self._arena
        self._hw = getattr(self.rig, "inner", self.rig)
        backend: Any = getattr(self._hw, "backend", None)
        self._backend = backend
        self._sim_noise = hasattr(backend, "noise_blocks")  # the simulated DAQ's two noise pairs (idle)
        if ar is None or not self._sim_noise:
            return False
        parts = {C_DST: backend.state, C_DPR: backend.params, C_PST: backend.physics.state,
                 C_PPR: backend.physics.params, C_NOISE_F: backend.noise_f, C_NOISE_X: backend.noise_x,
                 C_AIN: self._ain, C_RPR: self._hw.params, C_M: self._mc, C_SUP_ST: self._sup_st,
                 C_SUP_PR: self._sup_pr, C_CTL_ST: self._ctl_st, C_CTL_PR: self._ctl_pr, C_SQ_ST: self._sq_st,
                 C_PH: self._ph, C_POS_PR: self._pos_pr, C_FRC_PR: self._frc_pr, C_OUT: self._out}
        offs = self._offs
        for c, buf in parts.items():
            o = ar.offset(buf)
            if o < 0:
                return False
            offs[2 * c] = o
            offs[2 * c + 1] = len(buf)
        # the DAQ's two noise pairs change places at every refill: where each one starts
        noise_offs = {id(buf): ar.offset(buf) for buf in backend.noise_blocks}
        if min(noise_offs.values()) < 0:
            return False
        self._noise_offs = noise_offs
        return True

    def idle(self, until_ns: int) -> None:
        """The loop's slack: the fixed-rate clock calls this after a tick's work, before its wait.

        First, on the simulated rig, a noise-block switch that the next tick would make,
        made now when the next block is drawn already (a swap and two stores, off the
        next tick's path); then the HAL's background work (:meth:`DaqBackend.idle
        <puncture_rt.hal.base.DaqBackend.idle>`: the simulated DAQ draws the following
        block in pieces). No I/O, no allocation.

        Parameters
        ----------
        until_ns
            The next deadline, ``time.monotonic_ns()`` time, ns.
        """
        backend = self._backend
        if backend is None:
            return
        if self._sim_noise and backend.next_block_ready:
            backend.refill()
            if self._fast_ok:
                self._sync_noise()
        backend.idle(until_ns)

    def _next_noise(self) -> None:
        """The kernel found the noise block used up: the DAQ's next one becomes current
        (:meth:`SimDaq.refill <puncture_rt.hal.sim.daq.SimDaq.refill>`: drawn ahead in the
        loop's slack, or now), and the tick table points at its pair (two stores)."""
        self._backend.refill()
        self._sync_noise()

    def _sync_noise(self) -> None:
        """Point the tick table's noise entries at the DAQ's current pair (it moves at every refill)."""
        backend = self._backend
        offs = self._offs
        noise_offs = self._noise_offs
        offs[2 * C_NOISE_F] = noise_offs[id(backend.noise_f)]
        offs[2 * C_NOISE_X] = noise_offs[id(backend.noise_x)]

    def _output(self, seq: int, t_ns: int, lateness_ns: int, status: Status, state: State, u_raw: float,
                limited: bool, xr: float, fr: float, written: Status | None = None) -> State:
        """The tick's write, the stop ramp, a write fault, and the sample.

        ``written``: the write has been made already (by the block kernel) with this status.
        """
        rig = self.rig
        m = self.m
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
            self._trip(Fault("hal_write_error", float(wst), 0.0, t_ns, seq))
            state = State.FAULT
            self.u_V = self.safe_V
            # the safe write is checked and recorded: this tick's sample shows what it left
            self._write(self.safe_V, t_ns)
            applied = rig.applied_u_V
        if self._last_wst is not Status.OK:
            wst = self._last_wst
        c = self._ctl_st
        phase = max(self.seqn.index, 0)
        flags = sample_flags(m.x_valid, m.f_valid, status is not Status.OK, wst is not Status.OK, limited)
        self.sink.emit((seq, t_ns, lateness_ns, t_ns * 1e-9, m.x_um, m.f_uN, xr, fr, applied, u_raw,
                        c[OUT_S], c[OUT_SIGMA], c[OUT_K_HAT], c[OUT_H_HAT], c[OUT_XI], self._k_f,
                        phase, int(state), flags, 0))
        self.last_seq = seq
        self.last_t_ns = t_ns
        return state

    def _from_kernel(self, t_ns: int) -> None:
        """After a block stopped inside a tick: the measurement the kernel read, in :attr:`m`."""
        m = self.m
        mc = self._mc
        m.f_uN = mc[M_F_UN]
        m.x_um = mc[M_X_UM]
        m.f_valid = mc[M_F_VALID] > 0.5
        m.x_valid = mc[M_X_VALID] > 0.5
        m.t_ns = t_ns
        self._hw.last_t_ns = t_ns

    def _after_write_failed(self, seq: int, t_ns: int, lateness_ns: int = 0) -> State:
        """Finish a kernel tick whose write failed (as :meth:`_output` does after a failed write)."""
        out = self._out
        self.u_V = out[O_U]
        return self._output(seq, t_ns, lateness_ns, Status.OK, State.RUNNING, out[O_U_RAW], out[O_LIMITED] > 0.5,
                            out[O_XR], out[O_FR], written=Status.ERROR)

    # --- whole blocks (lockstep) ---------------------------------------------------------
    @property
    def block_ready(self) -> bool:
        """Whether :meth:`run_block` can run now: a tick could run in the kernel
        (:meth:`_in_kernel`), a phase is active, and there is a block buffer to write into."""
        return self._in_kernel() and self.seqn.index >= 0 and self._block_sink is not None

    @property
    def _block_sink(self) -> Any:
        """The sink, when it offers its buffer's rows to the block kernel (:class:`~puncture_rt.run.sinks.BlockSink`)."""
        return self.sink if hasattr(self.sink, "rows") else None

    def run_block(self, seq0: int, k0: int, period_ns: int, n: int) -> int:
        """Run up to ``n`` RUNNING lockstep ticks (seq0.., deadline index k0..) in compiled code.

        Only when :attr:`block_ready`. A tick that Python must see (a fault, a phase end,
        the scenario's end, a failed write) is finished here in Python, exactly as
        :meth:`tick` would finish it, and the block ends after it.

        Returns
        -------
        int
            Ticks completed (≥ 1 when n ≥ 1).
        """
        sink = self._block_sink
        rig = self._hw
        done = 0
        out = self._out
        running = int(State.RUNNING)
        while done < n:
            buf, b0 = sink.rows()
            k, why, detail = self._k.lockstep_block(n - done, seq0 + done, k0 + done, period_ns, self._t_run0, running,
                                            self._arena_buf, self._offs, buf, b0)
            if k:
                sink.advance(k)
                done += k
                rig.applied_u_V = out[O_APPLIED]
                self.u_V = out[O_U]
            if why == EXIT_DONE:
                break
            if why == EXIT_NOISE:
                self._next_noise()
                continue
            if why == EXIT_CORE or why == EXIT_WRITE:
                seq = seq0 + done
                t_ns = (k0 + done) * period_ns
                self._from_kernel(t_ns)
                if why == EXIT_CORE:
                    self._after_core(seq, t_ns, 0, Status.OK, detail)
                else:
                    self._after_write_failed(seq, t_ns)
                done += 1
                break
            # EXIT_FULL: advance() has handed the full block on; go on
        self.last_seq = seq0 + done - 1
        self.last_t_ns = (k0 + done - 1) * period_ns
        rig.last_t_ns = self.last_t_ns
        return done

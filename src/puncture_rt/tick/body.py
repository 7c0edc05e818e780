"""The loop body: a thin shell around the one compiled tick, for every backend and clock.

    HAL.read → faults → supervisor.check → reference(t) → controller.step
      → supervisor.limit(u) → HAL.write(u) → controller.applied(u) → sample

The arithmetic of a tick is one kernel source (:mod:`puncture_rt.tick.kernel`):

* a backend with compiled I/O (the simulated DAQ, :meth:`DaqBackend.compiled_io
  <puncture_rt.hal.base.DaqBackend.compiled_io>`), with every container in the body's
  arena: the whole tick is one compiled call (:func:`~puncture_rt.tick.kernel.sim_tick`),
  and whole lockstep blocks are one more (:func:`~puncture_rt.tick.kernel.lockstep_block`);
* any other (NI-DAQmx; every backend on the interpreted path): a Python read, the same
  kernel (:func:`~puncture_rt.tick.kernel.compute`), a Python write, and the same sample
  assembly (:func:`~puncture_rt.tick.kernel.record`).

Python finishes only what the kernel hands back: a fault, a phase end, the scenario's end,
a failed write (events, lifecycle, impedance changes). The body owns the lifecycle. It does
no I/O of its own: samples and events go to a :class:`Sink` (a block buffer for MCAP in
lockstep, the shared-memory ring in ``run``).
"""

from __future__ import annotations

from typing import Any

from puncture_rt.blocks.controllers.base import Controller
from puncture_rt.blocks.faults import FaultInjector
from puncture_rt.blocks.references.sequence import PhaseSequence
from puncture_rt.blocks.fault import Fault
from puncture_rt.blocks.supervisor import Supervisor
from puncture_rt.core.compile import jit
from puncture_rt.core.lifecycle import Lifecycle, State
from puncture_rt.hal.base import AIN_SIZE, M_F_UN, M_F_VALID, M_SIZE, M_T_NS, M_X_UM, M_X_VALID, Measurement, Status
from puncture_rt.hal.base import CompiledIO, NoiseBlocks
from puncture_rt.hal.rig import Rig
from puncture_rt.tick.ports import RigPort, RowSink, Sink
from puncture_rt.tick.kernel import (C_AIN, C_CTL_PR, C_CTL_ST, C_DPR, C_DST, C_FRC_PR, C_FT, C_M, C_OUT, C_PH,
                                     C_POS_PR, C_PPR, C_PST, C_RPR, C_SQ_ST, C_SUP_PR, C_SUP_ST, BUILTIN,
                                     TickKernels)
from puncture_rt.tick.kernel import (EXIT_CORE, EXIT_DONE, EXIT_NOISE, EXIT_WRITE, O_APPLIED,
                                     O_SIZE, O_U)
from puncture_rt.tick.phase import PhaseTable
from puncture_rt.tick.shell import BodyShell
from puncture_rt.tick.table import TickTable

_RUNNING = int(State.RUNNING)
_RUNNING_STATE = State.RUNNING
_ARMED_STATE = State.ARMED
_STOPPING_STATE = State.STOPPING
_OK = Status.OK


class LoopBody(BodyShell):
    """One control tick, any backend, any clock.

    Parameters
    ----------
    rig
        The HAL rig (physical units).
    controller
        The control law.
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
    arena
        The arena every container was made in (None: the interpreted path).

    Lifecycle hooks (ros2_control's on_activate / on_deactivate): :meth:`activate` and
    :meth:`deactivate` bracket a run (the rig's output goes live at the safe voltage and
    is left there); START activates the controller (a fresh state: clean integrators,
    k̂ = k̂(0), primed histories) and the supervisor (watchdogs, slew limiter); leaving
    RUNNING deactivates the controller; ARM and RECOVER re-activate the supervisor.
    """

    # (10 keyword parameters: the components a body is wired from, and its four constants)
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
        self._stop_reason = ""
        self.last_seq = -1
        self.last_t_ns = 0
        self.gap_policy = gap_policy
        self._last_wst = Status.OK
        # the kernels' containers (hal.base M_*, tick.kernel O_*, PH_*); the components keep theirs
        self._mc = jit.zeros(M_SIZE)
        self._out = jit.zeros(O_SIZE)
        self.phases = PhaseTable(sequence, safe_voltage_V, self._stop_step)
        self._ain = jit.zeros(AIN_SIZE)
        self._hw: Rig = rig.inner   # the rig itself (behind a timing proxy in `run`)
        self._io: CompiledIO | None = self._hw.backend.compiled_io()
        self._noise: NoiseBlocks | None = self._io.noise if self._io is not None else None
        self._arena = arena
        self._arena_buf: Any = arena.buf if arena is not None else None
        self.table = TickTable()
        self._fused = False         # the one-call tick runs (compiled I/O, every container in the arena)
        self._sim_tick: Any = None  # its entry point (set once placed)
        self._compute: Any = None   # the Python-I/O tick's entry points (set on first use)
        self._record: Any = None
        self._load_phase(0)

    # --- one tick ------------------------------------------------------------------
    def tick(self, seq: int, t_ns: int, lateness_ns: int = 0, missed: int = 0) -> State:
        """Run one tick at time t_ns (ns since t0). Returns the state after the tick.

        One compiled call on a backend with compiled I/O (:func:`~puncture_rt.tick.kernel.sim_tick`);
        else a Python read, the same kernel, a Python write (:meth:`_io_tick`). Either is
        finished in Python only when the kernel stops inside it (:meth:`_kernel_stopped`).
        """
        state = self.lifecycle.state
        code = int(state)
        if state is _RUNNING_STATE:
            if missed and self.gap_policy:
                self.ctl.on_gap(missed)
        elif state is _ARMED_STATE or state is _STOPPING_STATE:
            self._out[O_U] = self.u_V  # the stop ramp's start
        if not self._fused:
            return self._io_tick(seq, t_ns, lateness_ns, missed, state, code)
        offs = self.table.offs
        why, detail, applied, u = self._sim_tick(self._arena_buf, offs, seq, t_ns, lateness_ns, missed, code)
        if why == EXIT_NOISE:
            self._next_noise()
            why, detail, applied, u = self._sim_tick(self._arena_buf, offs, seq, t_ns, lateness_ns, missed, code)
        rig = self._hw
        rig.last_t_ns = t_ns
        self.last_seq = seq
        self.last_t_ns = t_ns
        if why == EXIT_DONE:
            rig.applied_u_V = applied
            self.u_V = u
            self._last_wst = _OK
            self._emit_row(self.table.raw)
            return state
        self._from_kernel(t_ns)
        return self._kernel_stopped(seq, t_ns, lateness_ns, state, why, detail)

    def _io_tick(self, seq: int, t_ns: int, lateness_ns: int, missed: int, state: State, code: int) -> State:
        """The tick of a backend whose read and write are Python's, around the same kernel."""
        m = self.m
        status = self.rig.read(t_ns, m)
        mc = self._mc
        mc[M_F_UN] = m.f_uN
        mc[M_X_UM] = m.x_um
        mc[M_F_VALID] = 1.0 if m.f_valid else 0.0
        mc[M_X_VALID] = 1.0 if m.x_valid else 0.0
        mc[M_T_NS] = t_ns
        if self._compute is None:
            self._entry_points()
        ph = self.phases
        out = self._out
        why, detail = self._compute(code, seq, t_ns, t_ns - self._t_run0, missed, int(status), mc, self.faults.table,
                                    self.sup.state, self.sup.params, self.ctl.state, self.ctl.params, self.seqn.state,
                                    ph.ph, ph.pos_pr, ph.frc_pr, out)
        self._from_kernel(t_ns)  # the injected faults may have changed the measurement
        if why != EXIT_DONE:
            return self._kernel_stopped(seq, t_ns, lateness_ns, state, why, detail)
        if self._write(out[O_U], t_ns) is not _OK:
            return self._kernel_stopped(seq, t_ns, lateness_ns, state, EXIT_WRITE, 1)
        applied = self.rig.applied_u_V
        if state is _RUNNING_STATE:
            self.ctl.applied(applied)
        self.u_V = out[O_U]
        self._emit(seq, t_ns, lateness_ns, code, applied, False)
        return state

    def _load_phase(self, idx: int) -> None:
        """Point the kernels at phase ``idx`` (:meth:`PhaseTable.load`), and place the containers anew."""
        self.phases.load(idx)
        self._fused = self._place()
        if self._fused and self._sim_tick is None:  # the arena and the table stay the same objects
            self._sim_tick = jit.entry_point(self._k.sim_tick, self._arena_buf, self.table.offs, 0, 0, 0, 0, _RUNNING)

    def _place(self) -> bool:
        """Fill the tick table (:meth:`TickTable.place`); whether the one-call tick can run."""
        io = self._io
        if io is None:
            return False
        dst, dpr, pst, ppr = io.containers
        ph = self.phases
        parts = {C_DST: dst, C_DPR: dpr, C_PST: pst, C_PPR: ppr, C_AIN: self._ain, C_RPR: self._hw.params,
                 C_M: self._mc, C_SUP_ST: self.sup.state, C_SUP_PR: self.sup.params, C_CTL_ST: self.ctl.state,
                 C_CTL_PR: self.ctl.params, C_SQ_ST: self.seqn.state, C_PH: ph.ph, C_POS_PR: ph.pos_pr,
                 C_FRC_PR: ph.frc_pr, C_OUT: self._out, C_FT: self.faults.table}
        return self.table.place(self._arena, parts, self._noise)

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
        noise = self._noise
        if noise is not None and noise.next_block_ready:
            noise.refill()
            if self._fused:
                self.table.sync_noise(noise)
        self._hw.backend.idle(until_ns)

    def _next_noise(self) -> None:
        """The kernel found the noise block used up: the next one becomes current (drawn ahead in
        the loop's slack, or now), and the tick table points at its pair (two stores)."""
        noise = self._noise
        assert noise is not None  # only the one-call tick, on compiled I/O, asks
        noise.refill()
        self.table.sync_noise(noise)

    def _from_kernel(self, t_ns: int) -> None:
        """After the kernel: the measurement it read (and the faults changed), in :attr:`m`."""
        m = self.m
        mc = self._mc
        m.f_uN = float(mc[M_F_UN])
        m.x_um = float(mc[M_X_UM])
        m.f_valid = mc[M_F_VALID] > 0.5
        m.x_valid = mc[M_X_VALID] > 0.5
        m.t_ns = t_ns
        self._hw.last_t_ns = t_ns

    # --- whole blocks (lockstep) ---------------------------------------------------------
    @property
    def block_ready(self) -> bool:
        """Whether :meth:`run_block` can run now: the one-call tick, RUNNING in a phase, no injected fault
        (an injected stall is the clock's, tick by tick)."""
        return (self._fused and not self.faults.enabled and self.lifecycle.state is _RUNNING_STATE
                and self.seqn.index >= 0)

    def run_block(self, sink: RowSink, seq0: int, k0: int, period_ns: int, n: int) -> int:
        """Run up to ``n`` RUNNING lockstep ticks (seq0.., deadline index k0..) in compiled code, rows into ``sink``.

        Only when :attr:`block_ready`; ``sink`` is :attr:`sink` itself. A tick that Python
        must see (a fault, a phase end, the scenario's end, a failed write) is finished
        here in Python, exactly as :meth:`tick` would finish it, and the block ends after it.

        Returns
        -------
        int
            Ticks completed (≥ 1 when n ≥ 1).
        """
        rig = self._hw
        done = 0
        out = self._out
        while done < n:
            buf, b0 = sink.rows()
            k, why, detail = self._k.lockstep_block(n - done, seq0 + done, k0 + done, period_ns, self._t_run0, _RUNNING,
                                            self._arena_buf, self.table.offs, buf, b0)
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

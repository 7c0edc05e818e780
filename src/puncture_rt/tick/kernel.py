"""The one tick, as compiled kernels, for every backend, clock and lifecycle state.

* :func:`tick_compute`: the tick between the HAL read and the write: the injected faults
  (:mod:`puncture_rt.blocks.faults`), the supervisor's checks, the phase-end test, the
  references, the law and the output limits (:func:`body_core`, RUNNING), or the checks
  and the stop ramp of the other states.
* :func:`tick_record`: the tick's sample, the one SAMPLE_DTYPE record.
* :func:`sim_tick` / :func:`lockstep_block`: one tick, or whole lockstep blocks, on a
  backend with compiled I/O (the simulated DAQ), read and write included, in one call.
* :func:`compute` / :func:`record`: the same two kernels called from Python, for a
  backend whose read and write are Python's (NI-DAQmx; any backend interpreted).

Each stops *before* finishing a tick that Python must see (a fault, a phase end, the
scenario's end, a failed write) and says where it stopped; the body finishes that tick.
The call into the law is here only (``controller_step`` in :func:`body_core`,
``controller_applied`` in :func:`_sim_tick`). Every equation used here lives in its own
module; this module only composes them.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from puncture_rt.blocks.controllers.dispatch import law_applied, law_step
from puncture_rt.blocks.controllers.kernel import OUT_H_HAT, OUT_K_HAT, OUT_S, OUT_SIGMA, OUT_XI
from puncture_rt.hal.base import M_F_UN, M_F_VALID, M_T_NS, M_X_UM, M_X_VALID
from puncture_rt.hal.convert import rig_command, rig_convert, rig_to_daq
from puncture_rt.hal.sim.daq import NOISE_BLOCK, NOISE_I, daq_read, daq_write
from puncture_rt.core.compile.jit import FloatBuf, IntBuf, SampleBuf, njit
from puncture_rt.blocks.faults import FT_N, faults_on_read, faults_write_fails
from puncture_rt.blocks.supervisor import (supervisor_check_inputs, supervisor_check_timing, supervisor_limit,
                                          supervisor_observe)
from puncture_rt.core.sample import SAMPLE_DTYPE as _REC
from puncture_rt.core.sample import FLAG_F_VALID, FLAG_LIMITED, FLAG_READ_ERROR, FLAG_WRITE_ERROR, FLAG_X_VALID
from puncture_rt.core.lifecycle import State
from puncture_rt.blocks.references.sequence import SQ_ENTERED_NS, SQ_INDEX, phase_due
from puncture_rt.blocks.references.trajectory import trajectory_at

# --- the phase container (one per body, rewritten in place at every phase entry) ------------
PH_DURATION_NS = 0     #: phase duration, ns
PH_DROP_UN = 1         #: force drop that ends the phase, µN (NaN: none)
PH_LAST_RUNS_ON = 2    #: 1.0: the last phase runs on past its duration (a --duration cap is set)
PH_LIMIT_NS = 3        #: run-length cap, ns since START (−1: none)
PH_POS_KIND = 4        #: position reference kind (references.trajectory)
PH_FRC_KIND = 5        #: force reference kind
PH_K_F = 6             #: the phase impedance's k_f (recorded)
PH_INDEX = 7           #: phase index (recorded)
PH_SAFE_V = 8          #: the body's safe output, V (a body constant, written with every phase)
PH_STOP_STEP = 9       #: the stop ramp's step per tick, V (a body constant, written with every phase)
PH_SIZE = 10

# --- the per-tick outputs of body_core ---------------------------------------------------------
O_XR = 0        #: desired position, µm
O_FR = 1        #: desired force, µN
O_U_RAW = 2     #: controller output before limits, V
O_U = 3         #: limited command, V
O_LIMITED = 4   #: 1.0 when the limits changed the command
O_FAULT = 5     #: supervisor fault code (supervisor.FAULT_CHECKS)
O_APPLIED = 6   #: voltage that reached the plant (lockstep_block), V
O_READ = 7      #: the read's status after the injected faults (0: OK)
O_SIZE = 8

# --- body_core results --------------------------------------------------------------------------
CORE_OK = 0     #: the command is in out[O_U]
CORE_FAULT = 1  #: a check tripped: code in out[O_FAULT], value/limit in the supervisor's state
CORE_DUE = 2    #: the phase is due to end, or the run-length cap is reached: Python takes over

# --- lockstep_block exits ------------------------------------------------------------------------
EXIT_DONE = 0    #: all requested ticks ran
EXIT_CORE = 1    #: stopped inside tick i after body_core (its result in the return value)
EXIT_WRITE = 2   #: stopped inside tick i after a failed write (status returned)
EXIT_NOISE = 3   #: stopped before tick i: the noise block is used up
EXIT_FULL = 4    #: the sample buffer is full (before tick i)

_RUNNING = int(State.RUNNING)
_STOPPING = int(State.STOPPING)
_ARMED = int(State.ARMED)
_FAULT = int(State.FAULT)


@njit
def sample_flags(x_valid: bool, f_valid: bool, read_error: bool, write_error: bool, limited: bool) -> int:
    """The sample's ``flags`` byte (recording.schema FLAG_*)."""
    flags = 0
    if x_valid:
        flags |= FLAG_X_VALID
    if f_valid:
        flags |= FLAG_F_VALID
    if read_error:
        flags |= FLAG_READ_ERROR
    if write_error:
        flags |= FLAG_WRITE_ERROR
    if limited:
        flags |= FLAG_LIMITED
    return flags


@njit
def stop_ramp(u_V: float, safe_V: float, step_V: float) -> float:
    """One tick of the stop ramp: ``u_V`` moved toward ``safe_V`` by at most ``step_V``, V."""
    d = safe_V - u_V
    if abs(d) <= step_V:
        return safe_V
    return u_V + (step_V if d > 0 else -step_V)


# (15 parameters: a kernel takes containers, not objects; inlined into the tick, so they cost nothing)
@njit(inline=True)
def body_core(stage: int, sup_st: FloatBuf, sup_pr: FloatBuf, ctl_st: FloatBuf, ctl_pr: FloatBuf,
              sq_st: FloatBuf, ph: FloatBuf, pos_pr: FloatBuf, frc_pr: FloatBuf, m: FloatBuf,
              seq: int, t_run_ns: int, missed: int, read_status: int, out: FloatBuf) -> int:
    """One RUNNING tick after the HAL read.

    Parameters
    ----------
    stage
        0: the whole tick (checks, phase-end test, step); 1: the step only (Python has
        just handled a phase entry for this tick).
    sup_st, sup_pr, ctl_st, ctl_pr, sq_st
        The supervisor's, controller's and phase sequence's containers.
    ph, pos_pr, frc_pr
        The current phase (PH_*) and its references' parameters.
    m
        The measurement (hal.rig M_*): µN, µm, validity, ns.
    seq, t_run_ns, missed, read_status
        Tick index, time since START (ns), periods skipped before this tick, the read's status.
    out
        Receives the outputs (O_*).

    Returns
    -------
    int
        CORE_OK, CORE_FAULT or CORE_DUE.
    """
    f_uN = m[M_F_UN]
    x_um = m[M_X_UM]
    if stage == 0:
        code = supervisor_check_timing(sup_st, sup_pr, missed, seq)
        if code == 0:
            code = supervisor_check_inputs(sup_st, sup_pr, f_uN, x_um, m[M_F_VALID] > 0.5, m[M_X_VALID] > 0.5,
                                           read_status)
        if code != 0:
            out[O_FAULT] = code
            return CORE_FAULT
        if phase_due(sq_st, ph[PH_DURATION_NS], ph[PH_DROP_UN], ph[PH_LAST_RUNS_ON] > 0.5, t_run_ns, f_uN,
                     x_um) != 0:
            return CORE_DUE
        if ph[PH_LIMIT_NS] >= 0.0 and t_run_ns >= ph[PH_LIMIT_NS]:
            return CORE_DUE
    tau = (t_run_ns - sq_st[SQ_ENTERED_NS]) * 1e-9
    xr, xrd, xrdd = trajectory_at(int(ph[PH_POS_KIND]), pos_pr, tau)
    fr, _fd, _fdd = trajectory_at(int(ph[PH_FRC_KIND]), frc_pr, tau)
    u_raw = law_step(ctl_st, ctl_pr, x_um, f_uN, xr, xrd, xrdd, fr)
    u, limited = supervisor_limit(sup_st, sup_pr, u_raw)
    # the session checks; a trip is reported by the next tick's supervisor_check_inputs
    supervisor_observe(sup_st, sup_pr, u, limited, ctl_st[OUT_K_HAT], f_uN - fr if ph[PH_K_F] > 0.0 else 0.0)
    out[O_XR] = xr
    out[O_FR] = fr
    out[O_U_RAW] = u_raw
    out[O_U] = u
    out[O_LIMITED] = 1.0 if limited else 0.0
    return CORE_OK


# (17 parameters: the tick's times and status, then its containers as flat arrays: a kernel takes
# containers, not objects, so that it compiles allocation-free; inlined into the tick)
@njit(inline=True)
def tick_compute(state_code: int, seq: int, t_ns: int, t_run_ns: int, missed: int, read_status: int,
                 m: FloatBuf, ft: FloatBuf, sup_st: FloatBuf, sup_pr: FloatBuf, ctl_st: FloatBuf, ctl_pr: FloatBuf,
                 sq_st: FloatBuf, ph: FloatBuf, pos_pr: FloatBuf, frc_pr: FloatBuf, out: FloatBuf) -> tuple[int, int]:
    """The tick between the HAL read and the write, for every backend, clock and state.

    (17 parameters: a kernel takes containers, not objects; the one-call tick
    :func:`_sim_tick` cuts them from an arena, the Python-I/O tick passes them.)

    The injected faults (:func:`~puncture_rt.blocks.faults.faults_on_read`) corrupt ``m``
    first; the read status after them is left in ``out[O_READ]``. RUNNING
    (``state_code``) runs :func:`body_core`; ARMED and STOPPING run their checks
    (STOPPING: the deadline watchdogs first, then the inputs) and command the safe
    output, or the stop ramp's next step from ``out[O_U]`` (the body's last command, V);
    FAULT (latched) and FINISHED command the safe output with no checks.

    Returns
    -------
    tuple of int
        (EXIT_DONE, 0): the command is in ``out[O_U]``, to be written; or (EXIT_CORE,
        body_core's result: CORE_FAULT also for ARMED/STOPPING, CORE_DUE when the stop
        ramp reaches the safe output), which Python finishes.
    """
    if ft[FT_N] > 0.0:
        read_status = faults_on_read(ft, t_ns, m, read_status)
    out[O_READ] = float(read_status)
    if state_code == _RUNNING:
        r = body_core(0, sup_st, sup_pr, ctl_st, ctl_pr, sq_st, ph, pos_pr, frc_pr, m, seq, t_run_ns, missed,
                      read_status, out)
        if r != CORE_OK:
            return EXIT_CORE, r
        return EXIT_DONE, 0
    code = 0
    if state_code == _STOPPING:
        code = supervisor_check_timing(sup_st, sup_pr, missed, seq)
    if code == 0 and (state_code == _STOPPING or state_code == _ARMED):
        code = supervisor_check_inputs(sup_st, sup_pr, m[M_F_UN], m[M_X_UM], m[M_F_VALID] > 0.5,
                                       m[M_X_VALID] > 0.5, read_status)
    if code != 0:
        out[O_FAULT] = code
        return EXIT_CORE, CORE_FAULT
    u_cmd = ph[PH_SAFE_V]
    if state_code == _STOPPING:
        u_cmd = stop_ramp(out[O_U], u_cmd, ph[PH_STOP_STEP])
        if u_cmd == ph[PH_SAFE_V]:
            return EXIT_CORE, CORE_DUE  # the ramp is done: the FINISH transition is Python's
    out[O_XR] = 0.0
    out[O_FR] = 0.0
    out[O_U_RAW] = u_cmd
    out[O_U] = u_cmd
    out[O_LIMITED] = 0.0
    return EXIT_DONE, 0


# (13 parameters: the sample's fields and the containers they come from, flat arrays; inlined)
@njit(inline=True)
def tick_record(buf: SampleBuf, i: int, seq: int, t_ns: int, lateness_ns: int, state_code: int, applied_V: float,
                write_error: bool, m: FloatBuf, out: FloatBuf, ctl_st: FloatBuf, ph: FloatBuf,
                sq_st: FloatBuf) -> None:
    """The tick's sample, written once for every path: record ``buf[i]`` (core.sample.SAMPLE_DTYPE).

    (13 parameters: the containers the sample is read from, as :func:`tick_compute`.)
    The command fields come from ``out`` (O_XR, O_FR, O_U_RAW, O_LIMITED, O_READ), the
    controller's signals from ``ctl_st``, the phase from ``ph`` when RUNNING (else the
    sequence's index, at least 0); ``applied_V`` is what reached the plant, V.
    """
    rec = buf[i]
    running = state_code == _RUNNING
    rec["seq"] = seq
    rec["t_ns"] = t_ns
    rec["lateness_ns"] = lateness_ns
    rec["t_s"] = t_ns * 1e-9
    rec["x_um"] = m[M_X_UM]
    rec["f_un"] = m[M_F_UN]
    rec["x_ref_um"] = out[O_XR]
    rec["f_ref_un"] = out[O_FR]
    rec["u_v"] = applied_V
    rec["u_raw_v"] = out[O_U_RAW]
    rec["s"] = ctl_st[OUT_S]
    rec["sigma"] = ctl_st[OUT_SIGMA]
    rec["k_hat"] = ctl_st[OUT_K_HAT]
    rec["h_hat"] = ctl_st[OUT_H_HAT]
    rec["xi"] = ctl_st[OUT_XI]
    rec["k_f"] = ph[PH_K_F]
    rec["phase"] = int(ph[PH_INDEX]) if running else max(int(sq_st[SQ_INDEX]), 0)
    rec["state"] = state_code
    rec["flags"] = sample_flags(m[M_X_VALID] > 0.5, m[M_F_VALID] > 0.5, out[O_READ] != 0.0, write_error,
                                out[O_LIMITED] > 0.5)
    rec["pad"] = 0


# (17 parameters: tick_compute's, the entry point of the Python-I/O tick)
@njit
def compute(state_code: int, seq: int, t_ns: int, t_run_ns: int, missed: int, read_status: int,
            m: FloatBuf, ft: FloatBuf, sup_st: FloatBuf, sup_pr: FloatBuf, ctl_st: FloatBuf, ctl_pr: FloatBuf,
            sq_st: FloatBuf, ph: FloatBuf, pos_pr: FloatBuf, frc_pr: FloatBuf, out: FloatBuf) -> tuple[int, int]:
    """:func:`tick_compute` called from Python: the tick of a backend whose read and write are Python's
    (NI-DAQmx; any backend on the interpreted path). (17 parameters: as :func:`tick_compute`.)"""
    return tick_compute(state_code, seq, t_ns, t_run_ns, missed, read_status, m, ft, sup_st, sup_pr, ctl_st, ctl_pr,
                        sq_st, ph, pos_pr, frc_pr, out)


# (13 parameters: tick_record's, the entry point of the Python-I/O tick)
@njit
def record(buf: SampleBuf, i: int, seq: int, t_ns: int, lateness_ns: int, state_code: int, applied_V: float,
           write_error: bool, m: FloatBuf, out: FloatBuf, ctl_st: FloatBuf, ph: FloatBuf, sq_st: FloatBuf) -> None:
    """:func:`tick_record` called from Python (a tick Python finished). (13 parameters: as :func:`tick_record`.)"""
    tick_record(buf, i, seq, t_ns, lateness_ns, state_code, applied_V, write_error, m, out, ctl_st, ph, sq_st)


# --- the containers of one body, as slices of its arena (sim_tick) --------------------------------
C_DST, C_DPR, C_PST, C_PPR, C_NOISE_F, C_NOISE_X, C_AIN, C_RPR, C_M = range(9)
C_SUP_ST, C_SUP_PR, C_CTL_ST, C_CTL_PR, C_SQ_ST, C_PH, C_POS_PR, C_FRC_PR, C_OUT, C_FT = range(9, 19)
#: containers in the offsets table (two entries each: start, length)
N_CONTAINERS = 19
#: the tick table of :func:`sim_tick` (int64): the offsets table, then the time of START (ns)
#: and the bytes of one sample record; one argument for the three
T_RUN0 = 2 * N_CONTAINERS
T_REC = T_RUN0 + 1
_REC_BYTES = _REC.itemsize
T_SIZE = T_REC + (_REC_BYTES + 7) // 8


# (10 parameters: the arena and its table, then the tick's times and state as scalars: no object crosses)
@njit
def _sim_tick(arena: FloatBuf, offs: IntBuf, seq: int, t_ns: int, lateness_ns: int, t_run_ns: int, missed: int,
              state_code: int, buf: SampleBuf, i: int) -> tuple[int, int]:
    """One tick on a backend whose I/O is compiled (the simulated DAQ): read, :func:`tick_compute`, write, record.

    (10 parameters: the tick's times and the arena's table; see :func:`lockstep_block`.)
    The body's containers are cut from its arena by the offsets table (``C_*``: start,
    length; views, no allocation: a kernel without NRT cannot return a view, hence the
    slices written out here). A call between kernels passes every array as seven machine
    words, so one arena and one table cost less than the nineteen containers.

    Returns (EXIT_DONE, 0) with the sample in ``buf[i]``; (EXIT_NOISE, 0), nothing done,
    when the noise block is used up; where :func:`tick_compute` stopped (EXIT_CORE, its
    result), before any write; or, when the write failed or an injected write error
    kept it from the DAQ, (EXIT_WRITE, the status).
    """
    dst = arena[offs[2 * C_DST]:offs[2 * C_DST] + offs[2 * C_DST + 1]]
    if dst[NOISE_I] >= NOISE_BLOCK:
        return EXIT_NOISE, 0
    dpr = arena[offs[2 * C_DPR]:offs[2 * C_DPR] + offs[2 * C_DPR + 1]]
    pst = arena[offs[2 * C_PST]:offs[2 * C_PST] + offs[2 * C_PST + 1]]
    ppr = arena[offs[2 * C_PPR]:offs[2 * C_PPR] + offs[2 * C_PPR + 1]]
    noise_f = arena[offs[2 * C_NOISE_F]:offs[2 * C_NOISE_F] + offs[2 * C_NOISE_F + 1]]
    noise_x = arena[offs[2 * C_NOISE_X]:offs[2 * C_NOISE_X] + offs[2 * C_NOISE_X + 1]]
    ain = arena[offs[2 * C_AIN]:offs[2 * C_AIN] + offs[2 * C_AIN + 1]]
    rpr = arena[offs[2 * C_RPR]:offs[2 * C_RPR] + offs[2 * C_RPR + 1]]
    m = arena[offs[2 * C_M]:offs[2 * C_M] + offs[2 * C_M + 1]]
    sup_st = arena[offs[2 * C_SUP_ST]:offs[2 * C_SUP_ST] + offs[2 * C_SUP_ST + 1]]
    sup_pr = arena[offs[2 * C_SUP_PR]:offs[2 * C_SUP_PR] + offs[2 * C_SUP_PR + 1]]
    ctl_st = arena[offs[2 * C_CTL_ST]:offs[2 * C_CTL_ST] + offs[2 * C_CTL_ST + 1]]
    ctl_pr = arena[offs[2 * C_CTL_PR]:offs[2 * C_CTL_PR] + offs[2 * C_CTL_PR + 1]]
    sq_st = arena[offs[2 * C_SQ_ST]:offs[2 * C_SQ_ST] + offs[2 * C_SQ_ST + 1]]
    ph = arena[offs[2 * C_PH]:offs[2 * C_PH] + offs[2 * C_PH + 1]]
    pos_pr = arena[offs[2 * C_POS_PR]:offs[2 * C_POS_PR] + offs[2 * C_POS_PR + 1]]
    frc_pr = arena[offs[2 * C_FRC_PR]:offs[2 * C_FRC_PR] + offs[2 * C_FRC_PR + 1]]
    out = arena[offs[2 * C_OUT]:offs[2 * C_OUT] + offs[2 * C_OUT + 1]]
    ft = arena[offs[2 * C_FT]:offs[2 * C_FT] + offs[2 * C_FT + 1]]
    daq_read(dst, dpr, pst, ppr, noise_f, noise_x, t_ns, ain)
    rig_convert(rpr, ain, m)
    m[M_T_NS] = t_ns
    why, detail = tick_compute(state_code, seq, t_ns, t_run_ns, missed, 0, m, ft, sup_st, sup_pr, ctl_st, ctl_pr,
                               sq_st, ph, pos_pr, frc_pr, out)
    if why != EXIT_DONE:
        return why, detail
    if ft[FT_N] > 0.0 and faults_write_fails(ft, t_ns):
        return EXIT_WRITE, 1
    u = rig_command(rpr, out[O_U])
    wst = daq_write(dst, dpr, pst, ppr, rig_to_daq(rpr, u))
    if wst != 0:
        return EXIT_WRITE, wst
    out[O_APPLIED] = u
    if state_code == _RUNNING:
        law_applied(ctl_st, ctl_pr, u)
    tick_record(buf, i, seq, t_ns, lateness_ns, state_code, u, False, m, out, ctl_st, ph, sq_st)
    return EXIT_DONE, 0


@njit
def sim_tick(arena: FloatBuf, table: IntBuf, seq: int, t_ns: int, lateness_ns: int, missed: int,
             state_code: int) -> tuple[int, int, float, float]:
    """:func:`_sim_tick` called from Python with few arguments.

    ``table`` starts with the offsets table of the body's containers in ``arena`` (as
    :func:`_sim_tick`); the time since START is ``t_ns − table[T_RUN0]``, and the sample
    goes to ``table[T_REC:]``, the bytes of one SAMPLE_DTYPE record (numba types an int64
    array far faster than a structured one; each argument of a call from Python costs
    about 0.1 µs). Returns EXIT_NOISE (nothing done) when the noise block is used up.

    Returns
    -------
    tuple
        (exit, detail) as :func:`_sim_tick`, then the voltage applied and the limited
        command (V), so the caller need not read them back from ``out``.
    """
    rec = table[T_REC:].view(np.uint8)[:_REC_BYTES].view(_REC)
    why, detail = _sim_tick(arena, table, seq, t_ns, lateness_ns, t_ns - table[T_RUN0], missed, state_code, rec, 0)
    o = table[2 * C_OUT]
    return why, detail, arena[o + O_APPLIED], arena[o + O_U]


# (10 parameters: the block's ticks and times, the arena's table and the sample buffer).
# nogil: a block runs for milliseconds, and the recorder's writer thread lays chunks out meanwhile
@njit(nogil=True)
def lockstep_block(n: int, seq0: int, k0: int, period_ns: int, t_start_ns: int, state_code: int,
                   arena: FloatBuf, offs: IntBuf, buf: SampleBuf, b0: int) -> tuple[int, int, int]:
    """Up to ``n`` RUNNING lockstep ticks on the simulated rig, samples into ``buf[b0:]``.

    Tick i runs at t = (k0 + i)·Δt with no lateness and no missed period (the lockstep
    clock's stalls come from fault injection, which keeps the per-tick path).

    Parameters
    ----------
    n, seq0, k0, period_ns
        Ticks at most, the first tick's seq and deadline index, Δt (ns).
    t_start_ns
        Time of START, ns (t_run = t − t_start).
    state_code
        ``int(State.RUNNING)``, recorded in each sample.
    arena, offs
        The body's arena and its offsets table, as :func:`sim_tick`.
    buf, b0
        The structured sample buffer (core.sample.SAMPLE_DTYPE) and the first free row.

    Returns
    -------
    tuple of int
        (ticks completed, exit reason EXIT_*, detail: body_core's result or the write status).
    """
    cap = len(buf) - b0
    for i in range(n):
        if i >= cap:
            return i, EXIT_FULL, 0
        t_ns = (k0 + i) * period_ns
        why, detail = _sim_tick(arena, offs, seq0 + i, t_ns, 0, t_ns - t_start_ns, 0, state_code, buf, b0 + i)
        if why != EXIT_DONE:
            return i, why, detail
    return n, EXIT_DONE, 0


class TickKernels(NamedTuple):
    """The kernels a loop body calls: the package's (:data:`BUILTIN`), or twins linked against a plugin's law."""

    body_core: Any
    compute: Any
    record: Any
    sim_tick: Any
    lockstep_block: Any


#: the tick of every in-package law (blocks.controllers.dispatch): compiled once, cached, exported ahead of time
BUILTIN = TickKernels(body_core, compute, record, sim_tick, lockstep_block)

"""Reference trajectories and the phase sequence's due check (references/).

Every shape is evaluated by one kernel, ``trajectory_at``; it is checked against the
closed forms of config/scenario.py, and (when the compiled path is on) the compiled
kernel against its own Python source (``.py_func``), bit for bit.
"""

from __future__ import annotations

import math

import pytest

from puncture_rt.core.compile import jit
from puncture_rt.config.controller import Impedance
from puncture_rt.config.scenario import Compound, Constant, Cosine, Hold, Move, Quadratic, Scenario, Step
from puncture_rt.core.compile.jit import FloatBuf
from puncture_rt.blocks.references import sequence, trajectory
from puncture_rt.blocks.references.sequence import (DUE_DURATION, DUE_FORCE_DROP, DUE_NO, DUE_START, SQ_ENTERED_NS,
                                             SQ_INDEX, SQ_PEAK_F, PhaseSequence, phase_due)
from puncture_rt.blocks.references.trajectory import (KIND_COMPOUND, KIND_CONSTANT, KIND_HOLD, KIND_MOVE,
                                               KIND_QUADRATIC, KIND_STEP, compile_trajectory, trajectory_at)

TAUS = [0.0, 1e-4, 0.0137, 0.1, 0.25, 0.4999, 0.5, 0.5001, 0.73, 1.0, 1.9999, 2.0, 2.5, 3.7, 10.0, 123.456]

_W1 = 2.0 * math.pi / 2.0
_W2 = 2.0 * math.pi / 0.3


def _cos(tau: float) -> tuple[float, float, float]:
    return (100.0 - 50.0 * math.cos(_W1 * tau), 50.0 * _W1 * math.sin(_W1 * tau),
            50.0 * _W1 ** 2 * math.cos(_W1 * tau))


def _compound(tau: float) -> tuple[float, float, float]:
    return (10.0 - 4.0 * math.cos(_W1 * tau) - 1.5 * math.cos(_W2 * tau),
            4.0 * _W1 * math.sin(_W1 * tau) + 1.5 * _W2 * math.sin(_W2 * tau),
            4.0 * _W1 ** 2 * math.cos(_W1 * tau) + 1.5 * _W2 ** 2 * math.cos(_W2 * tau))


def _quadratic(tau: float) -> tuple[float, float, float]:
    if tau >= 2.0:
        return 500.0, 0.0, 0.0
    return 20.0 + 480.0 * (tau / 2.0) ** 2, 480.0 * 2.0 * tau / 4.0, 480.0 * 2.0 / 4.0


def _move(tau: float) -> tuple[float, float, float]:  # latched r0 = 7, target 40, T = 0.5
    if tau >= 0.5:
        return 40.0, 0.0, 0.0
    d, T, u = 33.0, 0.5, tau / 0.5
    return (7.0 + d * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5), d * (30 * u ** 2 - 60 * u ** 3 + 30 * u ** 4) / T,
            d * (60 * u - 180 * u ** 2 + 120 * u ** 3) / T ** 2)


# (config, value latched by start(), closed form, expected kind)
SHAPES = {
    "constant": (Constant(value=42.5), None, lambda t: (42.5, 0.0, 0.0), KIND_CONSTANT),
    "step": (Step(initial=1.0, final=9.0, t_step_s=0.5), None,
             lambda t: (9.0 if t >= 0.5 else 1.0, 0.0, 0.0), KIND_STEP),
    "cosine": (Cosine(offset=100.0, amplitude=50.0, period_s=2.0), None, _cos, KIND_COMPOUND),
    "compound": (Compound(offset=10.0, amplitudes=[4.0, 1.5], periods_s=[2.0, 0.3]), None, _compound,
                 KIND_COMPOUND),
    "quadratic": (Quadratic(start=20.0, end=500.0, duration_s=2.0), None, _quadratic, KIND_QUADRATIC),
    "hold": (Hold(), 3.25, lambda t: (3.25, 0.0, 0.0), KIND_HOLD),
    "move": (Move(target=40.0, duration_s=0.5), 7.0, _move, KIND_MOVE),
}


def _ref(name: str) -> trajectory.Reference:
    cfg, latch, _, _ = SHAPES[name]
    ref = compile_trajectory(cfg)  # type: ignore[arg-type]
    if latch is not None:
        ref.start(latch)
    return ref


@pytest.mark.parametrize("name", list(SHAPES))
def test_shape_matches_closed_form(name: str) -> None:
    ref = _ref(name)
    assert ref.kind == SHAPES[name][3]
    closed = SHAPES[name][2]
    for tau in TAUS:
        got = ref.at(tau)
        want = closed(tau)
        for g, w in zip(got, want, strict=True):
            assert g == pytest.approx(w, rel=1e-11, abs=1e-9), (name, tau, got, want)
        assert all(type(v) is float for v in got)


@pytest.mark.parametrize("name", list(SHAPES))
def test_kernel_compiled_equals_python(name: str) -> None:
    if not jit.ENABLED:
        pytest.skip("compiled path off (PUNCTURE_RT_JIT=0 or no numba)")
    ref = _ref(name)
    for tau in TAUS:
        py = trajectory_at.py_func(ref.kind, ref.params, tau)  # type: ignore[attr-defined]
        assert trajectory_at(ref.kind, ref.params, tau) == py


def test_start_latches_in_place() -> None:
    ref = compile_trajectory(Move(target=40.0, duration_s=0.5))
    params = ref.params
    ref.start(7.0)
    assert ref.params is params and ref.params[0] == 7.0
    assert ref.at(0.0) == (7.0, 0.0, 0.0) and ref.at(0.5) == (40.0, 0.0, 0.0)
    ref.start(-2.0)  # a later phase entry latches anew
    assert ref.at(0.0)[0] == -2.0
    const = compile_trajectory(Constant(value=5.0))
    const.start(99.0)  # shapes without a latch ignore it
    assert const.at(1.0) == (5.0, 0.0, 0.0)


def _st(index: float, entered_ns: float, peak: float) -> FloatBuf:
    st = jit.zeros(sequence.SQ_SIZE)
    st[SQ_INDEX], st[SQ_ENTERED_NS], st[SQ_PEAK_F] = index, entered_ns, peak
    st[sequence.SQ_TOL_UM] = math.nan  # no on-target end
    return st


@pytest.mark.parametrize("fn", ["kernel", "py_func"])
def test_phase_due_four_outcomes(fn: str) -> None:
    if fn == "py_func" and not jit.ENABLED:
        pytest.skip("compiled path off")
    due = phase_due if fn == "kernel" else phase_due.py_func  # type: ignore[attr-defined]
    nan = math.nan
    assert due(_st(-1, 0, 0), 0, nan, False, 0, 0.0, 0.0) == DUE_START
    assert due(_st(0, 1000, 0), 5000, nan, False, 5999, 0.0, 0.0) == DUE_NO
    assert due(_st(0, 1000, 0), 5000, nan, False, 6000, 0.0, 0.0) == DUE_DURATION
    assert due(_st(0, 1000, 0), 5000, nan, True, 6000, 0.0, 0.0) == DUE_NO  # the last phase runs on to the cap
    st = _st(0, 0, 10.0)
    assert due(st, 10**9, 5.0, False, 10, 20.0, 0.0) == DUE_NO and st[SQ_PEAK_F] == 20.0  # new peak
    assert due(st, 10**9, 5.0, False, 20, 15.0, 0.0) == DUE_NO  # exactly the drop: not yet
    assert due(st, 10**9, 5.0, False, 30, 14.9, 0.0) == DUE_FORCE_DROP
    st = _st(0, 0, 10.0)
    assert due(st, 10**9, nan, False, 30, -1e6, 0.0) == DUE_NO and st[SQ_PEAK_F] == 10.0  # no drop end: no peak kept
    assert due(st, 100, 5.0, False, 100, -1e6, 0.0) == DUE_DURATION  # duration is checked first


def test_sequence_due_sets_end_reason_and_state() -> None:
    sc = Scenario(phases=[
        {"name": "approach", "duration_s": 1e-3, "position": {"kind": "move", "target": 30.0, "duration_s": 5e-4}},
        {"name": "push", "duration_s": 1.0, "force": {"kind": "hold"}, "end_on_force_drop_uN": 50.0},
    ])
    seq = PhaseSequence(sc, Impedance())
    assert seq.phases[0].drop_uN != seq.phases[0].drop_uN and seq.phases[1].drop_uN == 50.0
    state = seq.state
    assert seq.index == -1 and seq.due(0, 0.0, 0.0) and seq.end_reason == "start"
    ph = seq.enter(0, t_run_ns=0, x_um=2.0, f_uN=1.0)
    assert seq.index == 0 and seq.entered_ns == 0 and ph.position.at(0.0)[0] == 2.0
    assert not seq.due(999_999, 0.0, 0.0)
    assert seq.due(1_000_000, 0.0, 0.0) and seq.end_reason == "duration"
    ph = seq.enter(1, t_run_ns=1_000_000, x_um=30.0, f_uN=100.0)
    assert ph.force.at(0.3) == (100.0, 0.0, 0.0) and seq._peak_f == 100.0
    assert not seq.due(1_000_100, 200.0, 0.0) and seq._peak_f == 200.0
    assert seq.due(1_000_200, 149.0, 0.0) and seq.end_reason == "force_drop"
    seq.reset()
    assert seq.index == -1 and seq.entered_ns == 0 and seq.state is state


@jit.njit
def _block(kind: int, pr: FloatBuf, sq: FloatBuf, dt_ns: int, n: int, drop_uN: float) -> tuple[float, int, int]:
    """A loop like the compiled block's: evaluate the reference and the due check each tick."""
    acc = 0.0
    for k in range(n):
        r, rd, rdd = trajectory_at(kind, pr, k * dt_ns * 1e-9)
        acc += r + 1e-3 * rd + 1e-6 * rdd
        code = phase_due(sq, 10**12, drop_uN, False, k * dt_ns, r, 0.0)
        if code != DUE_NO:
            return acc, k, code
    return acc, n, DUE_NO


@pytest.mark.parametrize("name", ["cosine", "compound", "move"])
def test_kernels_run_inside_a_compiled_caller(name: str) -> None:
    """The kernels are callable from compiled code (the loop's block) and agree with Python there."""
    ref = _ref(name)
    drop = 1.0 if name == "cosine" else math.nan  # the cosine falls from its peak: a force-drop end
    st = _st(0, 0, -math.inf)
    acc, k, code = _block(ref.kind, ref.params, st, 100_000, 30_000, drop)
    want_acc, want_k, want_code = 0.0, 30_000, DUE_NO
    peak = -math.inf
    for i in range(30_000):
        r, rd, rdd = ref.at(i * 100_000 * 1e-9)
        want_acc += r + 1e-3 * rd + 1e-6 * rdd
        if drop == drop:
            if r > peak:
                peak = r
            elif r < peak - drop:
                want_k, want_code = i, DUE_FORCE_DROP
                break
    assert (acc, k, code) == (want_acc, want_k, want_code)
    assert (name == "cosine") == (code == DUE_FORCE_DROP)


@pytest.mark.parametrize("fn", ["kernel", "py_func"])
def test_phase_due_on_target_after_the_dwell(fn: str) -> None:
    """The on-target end: tested from the reference's end on, and only after the dwell inside the band."""
    if fn == "py_func" and not jit.ENABLED:
        pytest.skip("compiled path off")
    due = phase_due if fn == "kernel" else phase_due.py_func  # type: ignore[attr-defined]
    nan = math.nan
    st = _st(0, 0, 0.0)
    st[sequence.SQ_TARGET_UM], st[sequence.SQ_TOL_UM] = 5.0, 0.5
    st[sequence.SQ_TEST_FROM_NS], st[sequence.SQ_DWELL_NS] = 1000.0, 100.0
    assert due(st, 10**9, nan, False, 900, 0.0, 5.0) == DUE_NO          # on target, but before the test starts
    assert due(st, 10**9, nan, False, 1000, 0.0, 5.4) == DUE_NO         # enters the band
    assert due(st, 10**9, nan, False, 1050, 0.0, 4.6) == DUE_NO         # in it, not long enough
    assert due(st, 10**9, nan, False, 1060, 0.0, 5.6) == DUE_NO         # out again: the dwell restarts
    assert due(st, 10**9, nan, False, 1070, 0.0, 5.0) == DUE_NO
    assert due(st, 10**9, nan, False, 1169, 0.0, 5.0) == DUE_NO
    assert due(st, 10**9, nan, False, 1170, 0.0, 5.0) == sequence.DUE_ON_TARGET
    assert due(st, 10**9, nan, False, 1170, 0.0, nan) == DUE_NO         # a NaN position is never on target
    assert due(st, 1000, nan, False, 1170, 0.0, 5.0) == DUE_DURATION    # the cap comes first


def test_sequence_on_target_tests_the_move_end_from_its_duration() -> None:
    sc = Scenario(phases=[{"name": "back", "duration_s": 10.0, "end_on_target_um": 0.5, "target_dwell_s": 1e-3,
                           "position": {"kind": "move", "target": 0.0, "duration_s": 1.0}}])
    seq = PhaseSequence(sc, Impedance())
    seq.enter(0, t_run_ns=2_000_000_000, x_um=40.0, f_uN=0.0)
    assert not seq.due(2_500_000_000, 0.0, 0.0)          # on the target, but the move is not over
    assert not seq.due(3_000_000_000, 0.0, 0.2)          # the move's end: the dwell starts
    assert seq.due(3_001_000_000, 0.0, -0.3) and seq.end_reason == "on_target"


def test_on_target_end_needs_a_reference_with_an_end_value() -> None:
    with pytest.raises(ValueError, match="needs a position reference with an end value"):
        Scenario(phases=[{"name": "x", "duration_s": 1.0, "end_on_target_um": 0.5,
                          "position": {"kind": "cosine", "offset": 0.0, "amplitude": 1.0, "period_s": 1.0}}])


def test_repeat_names_each_cycle_and_bounds_the_phase_count() -> None:
    sc = Scenario(repeat=12, phases=[{"name": "a", "duration_s": 1.0}, {"name": "b", "duration_s": 2.0}])
    names = [p.name for p in sc.run_phases]
    assert names[:3] == ["a-01", "b-01", "a-02"] and names[-1] == "b-12" and sc.duration_s == 36.0
    assert PhaseSequence(sc, Impedance()).names == names
    with pytest.raises(ValueError, match="more than the 255"):
        Scenario(repeat=128, phases=[{"name": "a", "duration_s": 1.0}, {"name": "b", "duration_s": 1.0}])

"""Each supervisor check trips on its injected fault, naming check, value and limit.

Input checks run in lockstep (``loop.lockstep.simulate`` with ``[[faults]]`` in the
config: the same body as in real time). The deadline watchdogs are driven directly
through ``Supervisor.check_timing`` (and, in test_fixed_rate, through the real-time
clock with a ``late_tick`` fault).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import SupervisorLimits
from puncture_rt.hal.base import Measurement, Status
from puncture_rt.run.clocks.lockstep import simulate
from puncture_rt.blocks.supervisor import Supervisor
from puncture_rt.core.sample import SAMPLE_DTYPE


def _sim(*overrides: str, duration_s: float = 0.6, block: bool = True):
    cfg = resolve("configs/paper-cosine.toml", overrides=["telemetry.enabled=false", *overrides])
    return simulate(cfg, controller=ControllerName("artdic"), duration_s=duration_s, block=block)


def _fault(kind: str, at_s: float = 0.2, duration_s: float = 0.05, value: float = 0.0) -> str:
    return f'faults=[{{kind="{kind}", at_s={at_s}, duration_s={duration_s}, value={value}}}]'


def test_no_fault_baseline() -> None:
    res = _sim()
    assert res.summary["final_state"] == "finished" and res.summary["fault"] is None


@pytest.mark.parametrize(("kind", "value", "extra", "check"), [
    ("force_nan", 0.0, [], "force_nan"),
    ("position_nan", 0.0, [], "position_nan"),
    ("position_invalid", 0.0, [], "position_invalid"),
    ("force_offset", 5000.0, [], "force_limit"),
    ("force_stuck", 0.0, ["supervisor.stuck_samples=50"], "force_stuck"),
    ("read_error", 0.0, [], "hal_read_error"),
    ("write_error", 0.0, [], "hal_write_error"),
])
def test_injected_fault_trips_its_check(kind: str, value: float, extra: list[str], check: str) -> None:
    res = _sim(_fault(kind, value=value), *extra)
    s = res.summary
    assert s["final_state"] == "fault"
    f = s["fault"]
    assert f["check"] == check
    assert f["t_ns"] >= round(0.2e9)  # not before the fault started
    faults = [e for e in res.events if e["kind"] == "fault"]
    assert len(faults) == 1
    d = faults[0]["detail"]
    assert {"check", "value", "limit", "t_ns", "seq"} <= set(d)
    assert d["check"] == check
    # the sample of the tripping tick is recorded in state FAULT, output at the safe voltage
    # (after a write error the safe voltage is written after the sample's u_V was taken)
    last = res.samples[-1]
    assert int(last["state"]) == 5
    if kind != "write_error":
        assert last["u_v"] == pytest.approx(0.0)


def test_position_envelope_trips() -> None:
    res = _sim("supervisor.position_max_um=20.0")
    assert res.summary["fault"]["check"] == "position_envelope"
    assert res.summary["fault"]["limit"] == 20.0
    assert res.summary["fault"]["value"] > 20.0


def test_force_limit_value_and_limit() -> None:
    res = _sim(_fault("force_offset", value=1800.0))
    f = res.summary["fault"]
    assert f["check"] == "force_limit" and f["limit"] == 1500.0 and abs(f["value"]) > 1500.0


def _sup(**limits: object) -> Supervisor:
    return Supervisor(SupervisorLimits(**limits), RigConfig(), 1e-4)  # type: ignore[arg-type]


def test_watchdog_consecutive_missed() -> None:
    sup = _sup(missed_deadlines_max=20)
    assert sup.check_timing(5, 1, 100) is None
    assert sup.check_timing(0, 2, 200) is None   # an on-time tick resets the run
    assert sup.check_timing(10, 3, 300) is None
    f = sup.check_timing(10, 4, 400)
    assert f is not None and f.check == "watchdog_missed_deadlines" and f.value == 20.0 and f.limit == 20.0


def test_watchdog_success_rate() -> None:
    sup = _sup(missed_deadlines_max=10_000, success_window=100, success_min=0.9)
    fault = None
    for seq in range(300):
        fault = sup.check_timing(1 if seq % 2 else 0, seq, seq * 100_000)
        if fault is not None:
            break
    assert fault is not None and fault.check == "watchdog_success_rate"
    assert fault.value < 0.9 and fault.limit == 0.9


def test_output_limits() -> None:
    sup = _sup(slew_max_V_per_s=1e5)  # 10 V per 100 µs tick
    u, limited = sup.limit(1000.0)
    assert limited and u == pytest.approx(10.0)
    for _ in range(30):
        u, _ = sup.limit(1000.0)
    assert u == pytest.approx(150.0)  # amplifier out_max_V
    u2, limited = sup.limit(math.nan)
    assert limited and u2 == pytest.approx(150.0)  # NaN holds the last output


def test_check_inputs_direct() -> None:
    sup = _sup()
    m = Measurement(f_uN=10.0, x_um=5.0, x_valid=True, f_valid=True, t_ns=1)
    assert sup.check_inputs(m, Status.OK, 0) is None
    assert sup.check_inputs(m, Status.ERROR, 1).check == "hal_read_error"  # type: ignore[union-attr]


def test_nonfinite_command_trips_instead_of_holding(monkeypatch: pytest.MonkeyPatch) -> None:
    """A reference (hence a command) that goes NaN at run time faults the run (issue 10).

    Config can no longer give a NaN reference, so the position reference's parameters
    (which the compiled tick reads) are made NaN 50 ms into the run, from the sink's
    side; before, the NaN command was held at the last output every tick and the run
    reported "finished".
    """
    from puncture_rt.tick import compose as wiring

    real_build = wiring.build_body

    class Poisoner:
        """The body's sink, which makes the position reference NaN after the sample of seq 500 (50 ms)."""

        def __init__(self, body: Any) -> None:
            self.body, self.sink = body, body.sink

        def _after(self, seq: int) -> None:
            if seq == 500:
                p = self.body.seqn.phases[0].position.params
                for k in range(len(p)):
                    p[k] = math.nan

        def emit_row(self, raw: Any) -> None:
            self.sink.emit_row(raw)
            self._after(int(np.frombuffer(raw, dtype=SAMPLE_DTYPE)[0]["seq"]))

        def emit(self, rec: tuple[Any, ...]) -> None:
            self.sink.emit(rec)
            self._after(int(rec[0]))

        def event(self, *args: Any) -> None:
            self.sink.event(*args)

    def build(*args: Any, **kwargs: Any) -> Any:
        body = real_build(*args, **kwargs)
        body.sink = Poisoner(body)
        return body

    monkeypatch.setattr("puncture_rt.run.clocks.lockstep.build_body", build)
    res = _sim('scenario.phases[0].position={kind="constant", value=50.0}', duration_s=0.2, block=False)
    assert res.summary["final_state"] == "fault", res.summary
    assert res.summary["fault"]["check"] == "command_nonfinite"
    assert 500 < res.summary["fault"]["seq"] <= 500 + 3


def test_supervisor_flags_inf_command_at_next_check() -> None:
    sup = Supervisor(SupervisorLimits(), RigConfig(), 1e-4)
    u, limited = sup.limit(math.inf)
    assert math.isfinite(u) and limited
    m = Measurement()
    m.f_uN, m.x_um, m.x_valid, m.f_valid = 0.0, 0.0, True, True
    fault = sup.check_inputs(m, Status.OK, 7)
    assert fault is not None and fault.check == "command_nonfinite" and fault.value == math.inf
    sup.reset_output(0.0)
    assert sup.check_inputs(m, Status.OK, 8) is None


def test_overflowing_power_reaches_the_supervisor_as_inf() -> None:
    """float ** raises OverflowError; sig() turns it into ±inf, which the supervisor trips on."""
    from puncture_rt.blocks.controllers.manifolds import sig

    assert sig(1e300, 5.0) == math.inf and sig(-1e300, 5.0) == -math.inf and sig(0.0, 5.0) == 0.0
    assert sig(4.0, 0.5) == 2.0


def test_kernels_compiled_equal_python_over_random_inputs() -> None:
    """The compiled check/limit kernels and their Python source agree, code for code, bit for bit."""
    import numpy as np

    from puncture_rt.core.compile import jit
    from puncture_rt.blocks import supervisor as sv

    if not jit.ENABLED:
        pytest.skip("compiled path off (PUNCTURE_RT_JIT=0 or no numba)")
    sup = _sup(stuck_samples=3, success_window=10, success_min=0.7, missed_deadlines_max=4,
               slew_max_V_per_s=2e5, position_min_um=-50.0, position_max_um=200.0)
    pr = np.asarray(sup.params, dtype=np.float64)
    st_c = np.array(sup.state, dtype=np.float64)
    st_p = st_c.copy()
    rng = np.random.default_rng(7)
    special = [math.nan, math.inf, -math.inf, 1e9, -1e9, 0.0]
    codes: set[int] = set()
    f = x = 0.0
    for seq in range(4000):
        r, q = rng.random(), rng.random()
        if r > 0.35:  # else repeat the last value: a stuck sensor
            f = float(rng.choice(special)) if r < 0.40 else float(rng.normal(0.0, 900.0))
        if q > 0.35:
            x = float(rng.choice(special)) if q < 0.40 else float(rng.normal(60.0, 90.0))
        fv, xv = bool(rng.random() > 0.03), bool(rng.random() > 0.03)
        status = int(rng.random() < 0.02)
        missed = int(rng.integers(1, 3)) if rng.random() < 0.3 else 0
        u = float(rng.choice(special)) if rng.random() < 0.05 else float(rng.normal(40.0, 80.0))
        got = (sv.supervisor_check_timing(st_c, pr, missed, seq),
               sv.supervisor_check_inputs(st_c, pr, f, x, fv, xv, status),
               sv.supervisor_limit(st_c, pr, u))
        want = (sv.supervisor_check_timing.py_func(st_p, pr, missed, seq),  # type: ignore[attr-defined]
                sv.supervisor_check_inputs.py_func(st_p, pr, f, x, fv, xv, status),  # type: ignore[attr-defined]
                sv.supervisor_limit.py_func(st_p, pr, u))  # type: ignore[attr-defined]
        assert got == want or (got[:2] == want[:2] and got[2][0] != got[2][0] and want[2][0] != want[2][0])
        assert np.array_equal(st_c, st_p, equal_nan=True), seq
        codes.update(got[:2])
        if got[1] == sv.FAULT_COMMAND_NONFINITE:  # reset_output forgets it, so later checks run
            st_c[sv._BAD_U_SET] = st_p[sv._BAD_U_SET] = 0.0
    # the sequence exercised every check these kernels own (the session checks: test_observe_* below)
    session = {sv.FAULT_SATURATION, sv.FAULT_CHATTER, sv.FAULT_FORCE_ERROR_ENVELOPE, sv.FAULT_K_HAT_BOUND}
    assert codes >= set(range(len(sv.FAULT_CHECKS))) - session - {sv.FAULT_HAL_WRITE_ERROR}, sorted(codes)


def test_fault_codes_name_the_checks() -> None:
    from puncture_rt.blocks import supervisor as sv

    assert sv.FAULT_CHECKS[sv.FAULT_NONE] == ""
    assert sv.FAULT_CHECKS[sv.FAULT_FORCE_LIMIT] == "force_limit"
    assert sv.FAULT_CHECKS[sv.FAULT_COMMAND_NONFINITE] == "command_nonfinite"
    assert sv.FAULT_CHECKS[sv.FAULT_HAL_WRITE_ERROR] == "hal_write_error"
    assert len(set(sv.FAULT_CHECKS)) == len(sv.FAULT_CHECKS)


def test_containers_are_rewritten_in_place() -> None:
    from puncture_rt.blocks.supervisor import LIMITED_COUNT

    sup = _sup(slew_max_V_per_s=1e5)
    st, pr = sup.state, sup.params
    sup.limit(1000.0)
    assert sup.limited_count == 1 and st[LIMITED_COUNT] == 1.0
    sup.check_timing(3, 0, 0)
    assert sup._missed_run == 3 and sup._late_in_window == 1
    sup.on_activate(0.0)
    sup.reset_output(1.0)
    assert sup.state is st and sup.params is pr
    assert sup._missed_run == 0 and sup._late_in_window == 0 and sup.limited_count == 1  # a run total


def test_kernels_run_inside_a_compiled_caller() -> None:
    """The block calls the checks from compiled code, with float validity flags (1.0/0.0)."""
    from puncture_rt.core.compile import jit
    from puncture_rt.blocks import supervisor as sv

    @jit.njit
    def block(st: object, pr: object, f: float, n: int) -> tuple[int, int, float]:
        u = 0.0
        for k in range(n):
            code = sv.supervisor_check_timing(st, pr, 0, k)
            if code == sv.FAULT_NONE:
                code = sv.supervisor_check_inputs(st, pr, f + k, 5.0, 1.0, 1.0 if k < n - 1 else 0.0, 0)
            if code != sv.FAULT_NONE:
                return code, k, u
            u, _ = sv.supervisor_limit(st, pr, 1000.0)
        return sv.FAULT_NONE, n, u

    sup = _sup(slew_max_V_per_s=1e5)
    code, k, u = block(sup.state, sup.params, 10.0, 50)
    assert (sv.FAULT_CHECKS[code], k, u) == ("position_invalid", 49, 150.0)
    assert sup.limited_count == 49 and sup.state[sv.FAULT_VALUE] == 5.0


# --- session checks (issue 19): saturation, chatter, force-error envelope, k̂ bound --------------

from puncture_rt.blocks import fault as _flt  # noqa: E402
from puncture_rt.blocks import supervisor as _sv  # noqa: E402

#: the session checks off: the supervisor of 0cd5528
_CLASSIC = ("supervisor.saturation_share_max=1.0", "supervisor.chatter_max_V=1e9",
            "supervisor.force_error_max_uN=1e9", "supervisor.k_hat_max_um_s2=1e12")


def _stiff(law: str, *overrides: str, duration_s: float = 1.0):
    cfg = resolve("configs/paper-cosine.toml", overrides=["telemetry.enabled=false", "rig=../hal/sim-stiff.toml",
                                                          "gains.adaptation=paper", *overrides])
    return simulate(cfg, controller=ControllerName(law), duration_s=duration_s)


def test_the_fault_line_gives_check_value_limit_units_time_and_seq() -> None:
    line = _flt.fault_line("force_limit", 1734.7412109375, 1500.0, 6_000_500_000, 60005)
    assert line == "FAULT force_limit: 1734.7 µN > 1500 µN at t = 6.0005 s (seq 60005)"
    assert _flt.fault_line("chatter", 31.25, 10.0, 1_000, 0).startswith("FAULT chatter: 31.25 V > 10 V at t = ")
    assert "µm/s²" in _flt.fault_line("k_hat_bound", 2e6, 1e6, 0, 0)


def test_every_check_has_a_unit_entry() -> None:
    assert set(_flt.FAULT_CHECKS[1:]) <= set(_flt._CHECK_UNITS)


def test_aretdic_limit_cycle_on_the_stiff_rig_trips_within_100_ms_of_its_onset() -> None:
    """Onset: the first tick the amplifier's range clips the command in the run without session checks."""
    free = _stiff("aretdic", *_CLASSIC)
    s = free.samples
    run = s[s["state"] == 2]
    limited = np.flatnonzero(run["flags"] & (1 << 4))
    assert len(limited), "the stiff rig's limit cycle must reach the rails (else the test proves nothing)"
    onset_seq = int(run["seq"][limited[0]])
    res = _stiff("aretdic")
    f = res.summary.fault
    assert f is not None and f.check in ("chatter", "saturation")
    assert f.seq - onset_seq <= 1000, (f.line(), onset_seq)  # 100 ms at 10 kHz
    before = res.samples[res.samples["seq"] < f.seq]["state"]
    assert (before <= 2).all()  # tripped while RUNNING, not in the stop ramp (STOPPING = 3)


def test_tdic_saturation_is_a_fault() -> None:
    cfg = resolve("configs/paper-cosine.toml", overrides=["telemetry.enabled=false"])
    res = simulate(cfg, controller=ControllerName("tdic"), duration_s=1.0)
    f = res.summary.fault
    # TDIC with the paper's impedance bangs between the rails from the first ticks (docs/session.md)
    assert f is not None and f.check in ("saturation", "chatter", "force_error_envelope"), res.summary.final_state
    assert f.t_ns < 0.5e9


def test_k_hat_bound_trips_on_the_papers_law() -> None:
    res = _sim("gains.adaptation=paper", "supervisor.k_hat_max_um_s2=5000", duration_s=0.6)
    f = res.summary.fault
    assert f is not None and f.check == "k_hat_bound" and f.limit == 5000.0
    assert isinstance(f.value, float) and f.value > 5000.0
    k = res.samples["k_hat"]
    first = int(np.flatnonzero(k > 5000.0)[0])
    assert abs(f.seq - int(res.samples["seq"][first])) <= 2  # reported on the next tick


def test_the_default_adaptation_keeps_k_hat_under_the_bound() -> None:
    res = _sim("gains.k_max=5000", "supervisor.k_hat_max_um_s2=5001", duration_s=0.6)
    assert res.summary.fault is None
    assert res.samples["k_hat"].max() == 5000.0


def test_force_error_envelope_trips_on_a_sustained_offset() -> None:
    # the offset drives the command onto the lower rail, which the saturation check sees first; here
    # it is off, so the envelope must catch the force error the rail leaves
    res = _sim(_fault("force_offset", at_s=0.2, duration_s=0.8, value=1000.0), "supervisor.saturation_share_max=1.0",
               duration_s=1.1)
    f = res.summary.fault
    assert f is not None and f.check == "force_error_envelope" and f.limit == 200.0, res.summary.final_state
    # ≈ 1000 µN of error against 200 µN rms averaged over 0.5 s: 0.5·ln(1/(1 − 0.04)) ≈ 20 ms after 0.2 s
    assert 0.21e9 < f.t_ns < 0.26e9, f.line()
    assert f.value > 200.0


@pytest.mark.skipif(not hasattr(_sv.supervisor_observe, "py_func"),
                    reason="compares numba's JIT kernel with its py_func; interpreted, the kernel is the py_func")
@pytest.mark.parametrize("limited", [False, True])
def test_observe_compiled_equals_interpreted(limited: bool) -> None:
    lims = SupervisorLimits(saturation_window_s=0.001)
    rig = RigConfig()
    a, b = Supervisor(lims, rig, 1e-4), Supervisor(lims, rig, 1e-4)
    st_a, st_b = a.state, b.state
    rng = np.random.default_rng(1)
    for k in range(200):
        u, e = float(rng.normal(0.0, 20.0)), float(rng.normal(0.0, 300.0))
        ca = _sv.supervisor_observe(st_a, a.params, u, limited, 1e3 * k, e)
        cb = _sv.supervisor_observe.py_func(st_b, b.params, u, limited, 1e3 * k, e)  # type: ignore[attr-defined]
        assert ca == cb
    assert a.state is st_a  # rewritten in place
    np.testing.assert_array_equal(st_a, st_b)
    # the first check that trips is latched: saturation once its ring is full, else the 20 V rms chatter
    want = _sv.FAULT_SATURATION if limited else _sv.FAULT_CHATTER
    assert st_a[_sv._PEND_CODE] == want


def test_on_activate_forgets_a_latched_session_fault() -> None:
    sup = Supervisor(SupervisorLimits(k_hat_max_um_s2=10.0), RigConfig(), 1e-4)
    assert sup.observe(0.0, False, 11.0, 0.0) == _sv.FAULT_K_HAT_BOUND
    m = Measurement(t_ns=0, f_uN=0.0, x_um=0.0, f_valid=True, x_valid=True)
    f = sup.check_inputs(m, Status.OK, 5)
    assert f is not None and f.check == "k_hat_bound" and f.value == 11.0 and f.limit == 10.0
    sup.on_activate(0.0)
    assert sup.check_inputs(m, Status.OK, 6) is None

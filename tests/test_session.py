"""The per-embryo summary of a puncture session (analysis/session.py) on configs/puncture-session.toml."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from puncture_rt.analysis.session import FINAL_ERROR_MAX_UM, SessionSummary, session_summary
from puncture_rt.blocks.supervisor import CHATTER_MS, Supervisor, supervisor_observe
from puncture_rt.core.compile import jit
from puncture_rt.core.lifecycle import State
from puncture_rt.config.loading import load_rig, resolve
from puncture_rt.replay.metrics import metrics, recording_session
from puncture_rt.run.clocks.lockstep import simulate

ROOT = Path(__file__).resolve().parent.parent
SESSION = ROOT / "configs" / "puncture-session.toml"
#: embryos in the suite's session: short enough for the suite, more than one so the dish is switched
N_SUITE = 5  # embryo 4 of seed 0 is where a drop threshold too close to the ringing ended on a false give-way


@pytest.fixture(scope="module")
def session_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, Path]:
    out = tmp_path_factory.mktemp("session") / "s.mcap"
    cfg = resolve(SESSION, overrides=[f"scenario.repeat={N_SUITE}"])
    return simulate(cfg, out_path=out), out


def test_every_embryo_gives_way_and_returns_within_a_micrometre(session_run: tuple[object, Path]) -> None:
    """ARETDIC on the default dish: no fault, each chorion gives way, each retraction ends ≤ 1 µm off target."""
    res, _ = session_run
    s = res.summary  # type: ignore[attr-defined]
    assert s.fault is None and s.final_state == "finished"
    sess = s.session
    assert isinstance(sess, SessionSummary) and len(sess.embryos) == N_SUITE
    for e in sess.embryos:
        assert e.gave_way is True
        assert e.retraction_final_error_um is not None and abs(e.retraction_final_error_um) <= FINAL_ERROR_MAX_UM
        assert e.settle_s is not None and e.settle_s < 15.0  # ended on target, not at the cap
        assert e.injection_rmse_um is not None and e.injection_rmse_um < 1.0
    assert sess.gave_way == N_SUITE and sess.within_final_error == N_SUITE


def test_give_way_matches_the_drawn_chorion(session_run: tuple[object, Path]) -> None:
    """The measured give-way is the embryo's drawn chorion: its strength, and the Hertzian depth of that force.

    Not exactly: the chorion breaks on the true contact force of a substep, which the force loop's
    ripple and the sensor's 5 kHz filter do not pass whole, and the depth is taken from the sensed
    contact, 1–2 µm in (embryo 1 of seed 0: 719 µN measured for 726 µN drawn, 66 µm for 71 µm).
    The depth is short, never long: the ringing's velocity adds the Hunt–Crossley damping force,
    so the chorion breaks before the static Hertzian depth. Embryo 4 of seed 0 (the softest and
    among the strongest, and the one that rings most) breaks 5 % short: 72 µm for 76 µm (16 %
    short, 64 µm, with the paper's k_f = 10 000, which rings more).
    """
    res, _ = session_run
    dish = load_rig(ROOT / "hal" / "sim-embryos.toml").sim.environment.dish_draws(0)  # type: ignore[union-attr]
    for e, (k_e, pf) in zip(res.summary.session.embryos, dish):  # type: ignore[attr-defined]
        assert e.give_way_force_uN == pytest.approx(pf, rel=0.15)
        depth_true = (pf / k_e) ** (1 / 1.5)  # Hertzian chorion: f = k_e·δ^1.5
        assert 0.8 * depth_true <= e.give_way_depth_um <= 1.02 * depth_true, (e.embryo, depth_true)


@jit.njit
def _chatter_peak_ms(st: np.ndarray, pr: np.ndarray, u_V: np.ndarray) -> float:
    best = 0.0
    for k in range(u_V.shape[0]):
        supervisor_observe(st, pr, u_V[k], False, 0.0, 0.0)  # the chatter check's own filter
        best = max(best, st[CHATTER_MS])
    return best


def test_the_session_force_loop_stays_far_from_the_chatter_limit(session_run: tuple[object, Path]) -> None:
    """The session's k_f (7 000) keeps the supervisor's chatter measure under half its limit on every
    embryo of the suite. With the paper's 10 000 embryo 4 of seed 0 rang to 6.86 V of the 10 V limit
    in lockstep, and `run`'s missed periods took it over once (docs/session.md, *The force gain*)."""
    res, _ = session_run
    cfg = resolve(SESSION, overrides=[f"scenario.repeat={N_SUITE}"])
    s = res.samples  # type: ignore[attr-defined]
    u = np.ascontiguousarray(s["u_v"][s["state"] == int(State.RUNNING)], dtype=np.float64)
    sup = Supervisor(cfg.run.supervisor, cfg.rig, cfg.run.gains.dt_s)
    sup.on_activate(float(u[0]))
    peak_V = float(np.sqrt(_chatter_peak_ms(sup.state, sup.params, u)))
    assert 0.5 < peak_V < 0.5 * cfg.run.supervisor.chatter_max_V, peak_V


def test_simulate_and_replay_metrics_agree(session_run: tuple[object, Path]) -> None:
    res, out = session_run
    want = res.summary.session.model_dump()  # type: ignore[attr-defined]
    assert metrics(out)["session"] == want
    got = recording_session(out)
    assert got is not None and got.model_dump() == want


def test_no_session_without_a_penetration_role() -> None:
    cfg = resolve(ROOT / "configs" / "paper-cosine.toml")
    empty = np.zeros(0, dtype=[("state", "u1")])
    assert session_summary(empty, [], cfg.run.scenario, {}) is None


def test_dish_draws_are_the_seeds_and_inside_the_spread() -> None:
    env = load_rig(ROOT / "hal" / "sim-embryos.toml").sim.environment  # type: ignore[union-attr]
    a, b, c = env.dish_draws(0), env.dish_draws(0), env.dish_draws(1)  # type: ignore[union-attr]
    assert a == b and a != c and len(a) == 20
    ke = np.array([x[0] for x in a])
    pf = np.array([x[1] for x in a])
    assert np.all(np.abs(ke / 1.4 - 1) <= 0.3) and np.all(np.abs(pf / 650.0 - 1) <= 0.15)
    assert ke.std() > 0.05 and pf.std() > 10.0  # they differ

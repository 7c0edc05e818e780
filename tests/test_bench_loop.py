"""scripts/bench_loop.py's C anchor (scripts/busywait.c) and the wait strategy it mirrors (loop.scheduler).

No timing is asserted: the anchor's missed periods depend on the host. What is checked is
that it runs the strategy it was asked for (policy, busy/sleep split and its cap, skip
bookkeeping), the rules of run/clocks/rt_setup.py, and that bench_loop pairs each of our
runs with the C anchor of the same strategy.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from puncture_rt.config.run import LoopScheduler, LoopSettings
from puncture_rt.run.clocks.rt_setup import RealtimeSetup, loop_steps, spin_budget_ns

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import bench_loop  # noqa: E402


def test_other_never_asks_for_sched_fifo() -> None:
    assert "sched_fifo" not in loop_steps(LoopScheduler.OTHER)
    assert loop_steps(LoopScheduler.FIFO) == RealtimeSetup.ALL_STEPS
    assert LoopSettings().scheduler is LoopScheduler.FIFO  # the default, argued in docs/realtime.md


@pytest.fixture(scope="module")
def anchor(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which(os.environ.get("CC", "cc")) is None:
        pytest.skip("no C compiler")
    exe, build = bench_loop.build_busywait(tmp_path_factory.mktemp("cc"))
    assert exe is not None, build
    return exe


@pytest.mark.parametrize("strategy", bench_loop.STRATEGIES)
def test_anchor_runs_the_strategy_it_is_given(anchor: Path, strategy: str) -> None:
    cpu = max(os.sched_getaffinity(0))
    out = bench_loop.run_busywait(anchor, {}, 1000.0, 0.02, cpu, strategy=strategy, work_ns=1000,
                                  busy_wait_ns=200_000)
    assert out["ok"] and out["policy"] == strategy and out["cpu"] == cpu and out["work_ns"] == 1000
    assert out["ticks"] + out["missed_periods"] == out["deadlines"] == 20
    fifo = bool(out["sched_fifo_ok"])
    if strategy == "other":
        assert out["sched_fifo"] == "not asked" and not fifo
    # the busy/sleep split of rt_setup.spin_budget_ns, read from the same /proc file
    assert out["busy_wait_ns"] == spin_budget_ns(200_000, 1_000_000, fifo)
    assert out["sleeps"] >= 1  # 1 ms periods with at most 200 µs of spin: the loop sleeps


def test_anchor_refuses_a_bad_policy_in_one_line(anchor: Path) -> None:
    proc = subprocess.run([str(anchor), "--policy", "rr"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "fifo or other" in proc.stderr


def test_targets_judge_each_strategy_against_its_own_anchor() -> None:
    def entry(strategy: str, ours: float, c: float) -> dict[str, object]:
        o = {"ok": True, "missed_fraction": ours}
        cc = {"missed_fraction": c, "deadlines": 30000}
        return {"rate_hz": 10000.0, "strategy": strategy, "loop": {"compiled": o}, "c_busywait": cc,
                "compare": {"compiled": bench_loop._compare(o, cc)}}

    res = {"default_strategy": "fifo", "runs": [entry("other", 0.004, 0.001), entry("fifo", 0.001, 0.001)]}
    rows = {r["key"]: r for r in bench_loop.targets(res)}
    assert rows["missed_ratio_10000_other"]["compiled"] == pytest.approx(4.0)
    assert rows["missed_ratio_10000_other"]["met"] is False
    assert rows["missed_ratio_10000_fifo"]["met"] is True and "(the default)" in rows["missed_ratio_10000_fifo"]["what"]
    json.dumps(rows)

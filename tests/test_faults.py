"""Fault campaign, the fast part: every fault kind, a few process kills, a full disk, bad Zenoh configs.

The trials are those of ``scripts/crash_campaign.py`` (imported, not copied), each a real CLI
subprocess judged as a user would judge it (exit code, stderr, ``replay info``, /dev/shm).
The script runs the ≥ 20 random-time kills of each process; here a couple of each keep
the suite fast. docs/reliability.md lists every fault with its reaction and its test.
"""

from __future__ import annotations

import os
import random
import sys
from pathlib import Path

import pytest

from puncture_rt.service import ring as R
from puncture_rt.service.io_process import count_kept, max_samples_per_chunk

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import crash_campaign as C  # noqa: E402

def _assert_handled(t: C.Trial) -> None:
    # a kill trial is void when the run ended by itself before the kill (a host stall can
    # trip the supervisor); _until_tried retries those with a new kill time
    assert t.handled, (t.scenario, t.rc, t.problems, t.detail)


@pytest.mark.parametrize("kind", sorted(C.FAULTS))
def test_fault_kind_in_run(kind: str, tmp_path: Path, tolerant_rig: Path) -> None:
    """Each fault trips the supervisor with its own check, run exits 4, the file has the fault and its black box."""
    _assert_handled(C.fault_trial("run", kind, tmp_path, tolerant_rig))


@pytest.mark.parametrize("kind", sorted(C.FAULTS))
def test_fault_kind_in_simulate(kind: str, tmp_path: Path, tolerant_rig: Path) -> None:
    """The same faults in lockstep: a fault is simulate's result (exit 0), same check, black box in the file."""
    _assert_handled(C.fault_trial("simulate", kind, tmp_path, tolerant_rig))


def test_sigkill_of_main_process_leaves_a_closed_file_and_no_shm(tmp_path: Path, tolerant_rig: Path) -> None:
    """The I/O process notices its parent died, drains the ring, closes the file, unlinks the ring, quietly."""
    t = C._until_tried(lambda j: C.kill_main_trial(tmp_path, tolerant_rig, random.Random(3), j), 0)[-1]
    _assert_handled(t)
    assert t.lost == 0


def test_sigkill_of_io_process_exits_5_and_says_what_was_kept(tmp_path: Path, tolerant_rig: Path) -> None:
    """run stops, exits 5 naming the cause and the samples kept; loss inside the I/O process ≤ one chunk."""
    t = C._until_tried(lambda j: C.kill_io_trial(tmp_path, tolerant_rig, random.Random(4), j), 0)[-1]
    _assert_handled(t)
    assert t.bound is not None and t.lost <= t.bound


def test_sigstopped_io_process_does_not_hang_the_run(tmp_path: Path, tolerant_rig: Path) -> None:
    """A stopped I/O process is detected by its stale heartbeat; every join is bounded, then it is killed."""
    t = C._until_tried(lambda j: C.kill_io_trial(tmp_path, tolerant_rig, random.Random(5), j, stop=True), 0)[-1]
    _assert_handled(t)  # the campaign counts a run not ended by itself within its hang timeout as a problem
    assert t.rc == C.EXIT_RECORDING_LOST and not any("unbounded wait" in p for p in t.problems)


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a small tmpfs needs root")
def test_full_disk_exits_5_naming_enospc(tmp_path: Path, tolerant_rig: Path) -> None:
    """ENOSPC mid-run: the loop stops, exit 5, 'No space left on device', the kept samples stated and readable."""
    t = C.disk_full_tmpfs_trial(tmp_path, tolerant_rig)
    if t.detail.get("skipped"):
        pytest.skip(t.detail["skipped"])
    _assert_handled(t)


def test_file_that_cannot_grow_exits_5_without_root(tmp_path: Path, tolerant_rig: Path) -> None:
    """The disk-full trial without root: RLIMIT_FSIZE on the running I/O process, exit 5, 'File too large'."""
    _assert_handled(C.disk_full_fsize_trial(tmp_path, tolerant_rig))


@pytest.mark.parametrize("kind", ["missing", "garbage"])
def test_bad_zenoh_config_is_exit_2_one_line(kind: str, tmp_path: Path, tolerant_rig: Path) -> None:
    """Not 'exit 0, telemetry silently off': one line naming the file, exit 2, no recording started."""
    _assert_handled(C.zenoh_config_trial(tmp_path, tolerant_rig, kind))


# ------------------------------------------------------------------------------ in-process pieces
def test_sweep_removes_segments_of_dead_pids_only(tmp_path: Path) -> None:
    import subprocess

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    stale = tmp_path / f"{R.SEGMENT_PREFIX}{dead_pid}_deadbeef"
    live = tmp_path / f"{R.SEGMENT_PREFIX}{os.getpid()}_cafef00d"
    other = tmp_path / "psm_12345"
    for p in (stale, live, other):
        p.write_bytes(b"x")
    assert R.sweep_stale(str(tmp_path)) == [stale.name]
    assert not stale.exists() and live.exists() and other.exists()


def test_ring_is_named_and_unlinked_without_resource_tracker() -> None:
    ring = R.SharedRing.create(1024, 16)
    name = ring.spec.name
    assert name.startswith(f"{R.SEGMENT_PREFIX}{os.getpid()}_")
    assert os.path.exists(f"/dev/shm/{name}")
    ring.close()
    assert not os.path.exists(f"/dev/shm/{name}")


def test_mailbox_is_bounded_and_answers_in_order() -> None:
    ring = R.SharedRing.create(1024, 16)
    try:
        seqs = [ring.post_command(R.CMD_ARM) for _ in range(R.MAILBOX_SLOTS)]
        assert None not in seqs and ring.post_command(R.CMD_START) is None  # full: refused, not queued
        taken = []
        seq, code = ring.next_command()
        while seq:
            taken.append(seq)
            ring.ack_command(seq, accepted=seq % 2 == 0)
            seq, code = ring.next_command()
        assert taken == seqs
        assert [ring.command_result(s) for s in seqs] == [s % 2 == 0 for s in seqs]  # type: ignore[operator]
        assert ring.post_command(R.CMD_START) is not None
    finally:
        ring.close()


def test_chunk_bound_and_count_kept(tmp_path: Path) -> None:
    from puncture_rt.recording.writer import McapRecorder
    from puncture_rt.core.sample import SAMPLE_DTYPE

    recs = __import__("numpy").zeros(5000, dtype=SAMPLE_DTYPE)
    recs["seq"] = range(5000)
    path = tmp_path / "cut.mcap"
    w = McapRecorder(path, t0_ns=0, chunk_size=4096, compression="none")
    w.write_samples(recs, ["p"])
    w._stream.flush()  # what a kill -9 leaves: the chunks flushed so far, no footer
    kept = count_kept(str(path))
    assert kept is not None and 5000 - max_samples_per_chunk(4096) <= kept < 5000
    w.abort()
    assert count_kept(str(tmp_path / "absent.mcap")) is None

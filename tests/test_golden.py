"""Golden samples: what a user sees must not change when the code underneath is rebuilt.

Issue 18 rebuilds the tick, the controllers' layout and the package's floors; every sample
must stay bit-identical. Each case simulates a short run and hashes every recorded field
(as little-endian float64 or int64, so a change of a field's storage type alone does not
count, a change of any value does) and the events. The hashes in ``golden/samples.json``
were taken on main at 0cd5528, before the rebuild.

A change that is *meant* to change samples (a new default, a bug fix in a kernel) rewrites
the file with ``PUNCTURE_RT_GOLDEN_REGEN=1 pytest tests/test_golden.py`` and says why in
its commit; the diff of the JSON shows which cases moved.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from puncture_rt.config.loading import resolve

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).resolve().parent / "golden" / "samples.json"
SCHEDULE = Path(__file__).resolve().parent / "golden" / "run-schedule.npz"
LAWS = ("tdic", "artdic", "aretdic_i", "aretdic", "aretdic_nozdot")
#: the paper's eq. 27 as printed, and the supervisor of 0cd5528 (no session checks)
PAPER_LAW = ["gains.adaptation=paper", "supervisor.saturation_share_max=1.0", "supervisor.chatter_max_V=1e9",
             "supervisor.force_error_max_uN=1e9", "supervisor.k_hat_max_um_s2=1e12"]
#: fields that carry no value (reserved padding)
_SKIP = {"pad"}


def _digest(samples: np.ndarray, events: list[dict[str, object]]) -> str:
    h = hashlib.sha256()
    for name in sorted(n for n in samples.dtype.names or () if n not in _SKIP):
        col = samples[name]
        kind = np.float64 if col.dtype.kind == "f" else np.int64
        h.update(name.encode())
        h.update(np.ascontiguousarray(col.astype(kind)).astype(kind().dtype.newbyteorder("<")).tobytes())
    for e in events:
        h.update(json.dumps([e["t_ns"], e["seq"], e["kind"], e["detail"]], sort_keys=True, default=str).encode())
    return h.hexdigest()


def _cases() -> list[tuple[str, str, list[str], dict[str, object]]]:
    """(case id, run file, overrides, simulate keywords)."""
    out: list[tuple[str, str, list[str], dict[str, object]]] = []
    for traj in ("paper-cosine", "paper-compound"):
        for law in LAWS:
            for seed in (0, 1):
                out.append((f"{traj}-{law}-seed{seed}", traj, [f"seed={seed}"],
                            {"controller": law, "duration_s": 0.5}))
            out.append((f"{traj}-{law}-per-tick", traj, [], {"controller": law, "duration_s": 0.3, "block": False}))
    for traj in ("paper-cosine", "paper-compound"):
        # eq. 27 verbatim with the session checks off: must give the hashes of 0cd5528 (issue 19),
        # which samples.json holds for these ids, copied from the seed-0 cases before the new default
        for law in LAWS:
            out.append((f"{traj}-{law}-seed0-paper-law", traj, ["seed=0", *PAPER_LAW],
                        {"controller": law, "duration_s": 0.5}))
    out.append(("cell-puncture-aretdic_i", "cell-puncture", [], {"controller": "aretdic_i", "duration_s": 2.0}))
    out.append(("cosine-force-offset-fault", "paper-cosine",
                ['faults=[{kind="force_offset", at_s=0.1, duration_s=0.05, value=30.0}]'],
                {"controller": "artdic", "duration_s": 0.3}))
    out.append(("cosine-write-error", "paper-cosine",
                ['faults=[{kind="write_error", at_s=0.2, duration_s=0.02}]'],
                {"controller": "artdic", "duration_s": 0.4}))
    out.append(("cosine-late-tick", "paper-cosine",
                ['faults=[{kind="late_tick", at_s=0.2, duration_s=0.0001, value=1.0}]'],
                {"controller": "aretdic", "duration_s": 0.4}))
    out.append(("cosine-run-schedule-replayed", "paper-cosine", [], {"controller": "aretdic", "schedule": True}))
    return out


CASES = _cases()


def _run(case: tuple[str, str, list[str], dict[str, object]]) -> str:
    from puncture_rt.run.clocks.lockstep import TickTime, simulate

    _, traj, overrides, kw = case
    kw = dict(kw)
    cfg = resolve(ROOT / "configs" / f"{traj}.toml", overrides=["telemetry.enabled=false", *overrides])
    if kw.pop("schedule", False):
        z = np.load(SCHEDULE)
        kw["tick_schedule"] = [TickTime(int(a), int(b), int(c))
                               for a, b, c in zip(z["t_ns"], z["lateness_ns"], z["missed"])]
        kw["duration_s"] = float(z["duration_s"])
    res = simulate(cfg, **kw)  # type: ignore[arg-type]
    return _digest(res.samples, res.events)


def _golden() -> dict[str, str]:
    return json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}


@pytest.mark.skipif(os.environ.get("PUNCTURE_RT_GOLDEN_REGEN") != "1", reason="regenerates the golden file")
def test_regenerate() -> None:
    GOLDEN.write_text(json.dumps({c[0]: _run(c) for c in CASES}, indent=1, sort_keys=True) + "\n")


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_samples_are_bit_identical_to_the_golden_run(case: tuple[str, str, list[str], dict[str, object]]) -> None:
    want = _golden().get(case[0])
    assert want is not None, f"no golden hash for {case[0]}: regenerate with PUNCTURE_RT_GOLDEN_REGEN=1"
    assert _run(case) == want


def test_the_digest_sees_a_one_ulp_change() -> None:
    """The comparison must be able to fail: one value moved by one ulp changes the digest."""
    from puncture_rt.core.sample import SAMPLE_DTYPE

    a = np.zeros(4, dtype=SAMPLE_DTYPE)
    a["f_un"] = [1.0, 2.0, 3.0, 4.0]
    b = a.copy()
    b["f_un"][2] = np.nextafter(3.0, 4.0)
    assert _digest(a, []) != _digest(b, [])

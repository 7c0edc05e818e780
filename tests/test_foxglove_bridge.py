"""The Foxglove bridge sends one CDR message per sample that decodes to the same values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from puncture_rt.recording.schema import SAMPLE_DTYPE, SCHEMA_NAME, decode_cdr
from puncture_rt.telemetry.payloads import SampleBatch

fg = pytest.importorskip("foxglove", reason="foxglove-sdk (optional extra) not installed")


def _records(n: int) -> np.ndarray:
    r = np.zeros(n, dtype=SAMPLE_DTYPE)
    r["seq"] = np.arange(n)
    r["t_ns"] = np.arange(n) * 100_000
    r["f_un"] = np.linspace(0, 500, n)
    r["x_um"] = np.linspace(0, 100, n)
    r["phase"] = (np.arange(n) >= n // 2).astype(np.uint8)
    return r


def test_forwarder_one_message_per_sample(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    from puncture_rt.telemetry.foxglove_bridge import FoxgloveForwarder

    ctx = fg.Context()
    out = tmp_path / "fox.mcap"
    writer = fg.open_mcap(str(out), context=ctx)
    fwd = FoxgloveForwarder(context=ctx)
    recs = _records(2000)
    for i in range(0, 2000, 100):  # batches as the telemetry sends them
        fwd("samples", "sim", SampleBatch(first_seq=i, records=recs[i:i + 100], phase_names=("a", "b")))
    fwd("status", "sim", {"state": "running"})
    writer.close()
    assert fwd.sample_messages == 2000
    with out.open("rb") as fh:
        reader = make_reader(fh)
        got = [(s, m) for s, c, m in reader.iter_messages(topics=["/puncture/sample"])]
    assert len(got) == 2000
    schema, msg = got[1234]
    assert schema.name == SCHEMA_NAME and schema.encoding == "ros2msg"
    rec, phase = decode_cdr(msg.data)
    assert rec.tobytes() == recs[1234].tobytes() and phase == "b"
    times = [m.log_time for _, m in got]
    assert times == sorted(times) and times[1] - times[0] == 100_000

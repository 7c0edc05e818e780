"""Recordings decoded by the ecosystem's own tools, compared value by value with our reader.

- ``mcap-ros2-support`` (``mcap_ros2.decoder.DecoderFactory``): every message;
- ``rosbags`` (``AnyReader``): the file read as a ROS 2 bag, QoS included;
- Node.js with ``@mcap/core``, ``@foxglove/rosmsg`` and ``@foxglove/rosmsg2-serialization``
  (the libraries the Foxglove app decodes with), when ``node`` and ``npm`` are present;
- ``pymcap-cli doctor``: the container against the MCAP specification.

The recording is a real lockstep run (ARETDIC as printed, which faults, so the file has a
fault event and a stop ramp), plus a NaN written into a float field.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from _node import require_node_packages
from puncture_rt.config.loading import resolve
from puncture_rt.run.clocks.lockstep import simulate
from puncture_rt.recording.layout import EVENT_TOPIC, SAMPLE_TOPIC
from puncture_rt.recording.reader import Recording, read_recording
from puncture_rt.core.sample import FIELD_NAMES, HIDDEN_FIELDS, SAMPLE_DTYPE

#: the fields of the .msg: every field but the layout padding, which CDR's alignment keeps
MSG_NAMES = tuple(n for n in FIELD_NAMES if n not in HIDDEN_FIELDS)
from puncture_rt.recording.writer import McapRecorder


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recording]:
    tmp = tmp_path_factory.mktemp("interop")
    src = tmp / "run.mcap"
    # the paper's ARETDIC on the stiff stage limit-cycles into a fault: events of every kind
    stiff = Path(__file__).resolve().parents[1] / "hal" / "sim-stiff.toml"
    res = simulate(resolve(None, rig_path=stiff), duration_s=0.4, out_path=src)
    assert res.summary["samples_recorded"] > 0
    # one more file with a NaN in a float field, rewritten through our writer
    rec = read_recording(src)
    s = rec.samples.copy()
    s["k_hat"][7] = np.nan
    out = tmp / "nan.mcap"
    with McapRecorder(out, t0_ns=int(rec.metadata["run"]["start_time_ns"])) as w:
        w.write_run_metadata(rec.metadata["run"]["config"], rec.phase_names)
        done = 0  # in time order, as the recorder writes them live
        for ev in rec.events:
            upto = int(np.searchsorted(s["t_ns"], ev["t_ns"], side="right"))
            if upto > done:
                w.write_samples(s[done:upto], rec.phase_names)
                done = upto
            w.write_event(ev["t_ns"], ev["seq"], ev["kind"], ev["detail"])
        w.write_samples(s[done:], rec.phase_names)
    back = read_recording(out)
    assert any(e["kind"] == "fault" for e in back.events)
    return out, back


def mismatches(columns: dict[str, list[Any] | np.ndarray], rec: Recording) -> int:
    """Number of (message, field) pairs where a decoder disagrees with our reader."""
    s = rec.samples
    bad = 0
    assert not HIDDEN_FIELDS & set(columns), "a decoder shows the padding byte as a field"
    for name in MSG_NAMES:
        got = np.asarray([np.nan if v is None else v for v in columns[name]], dtype=SAMPLE_DTYPE[name]
                         if SAMPLE_DTYPE[name].kind != "f" else np.float64)
        assert len(got) == len(s), name
        if SAMPLE_DTYPE[name].kind == "f":
            same = (got == s[name]) | (np.isnan(got) & np.isnan(s[name]))
        else:
            same = got == s[name]
        bad += int(np.count_nonzero(~same))
    names = [rec.phase_names[p] for p in s["phase"].tolist()]
    bad += sum(a != b for a, b in zip(columns["phase_name"], names, strict=True))
    return bad


def same_events(decoded: list[dict[str, Any]], rec: Recording) -> bool:
    """Equal as values (JavaScript prints 300.0 as 300, so compare parsed, not text)."""
    def fin(obj: Any) -> Any:  # NaN is stored as null in the JSON detail
        if isinstance(obj, float) and not math.isfinite(obj):
            return None
        if isinstance(obj, dict):
            return {k: fin(v) for k, v in obj.items()}
        return obj

    return decoded == [fin(e) for e in rec.events]


def _columns() -> dict[str, list[Any]]:
    return {n: [] for n in (*MSG_NAMES, "phase_name")}


def decode_mcap_ros2(path: Path) -> tuple[dict[str, list[Any]], list[dict[str, Any]]]:
    """Every message through ``mcap_ros2.decoder.DecoderFactory``: sample columns and events."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    cols = _columns()
    events: list[dict[str, Any]] = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _msg, decoded in reader.iter_decoded_messages():
            if channel.topic == SAMPLE_TOPIC:
                assert not any(hasattr(decoded, n) for n in HIDDEN_FIELDS)
                for n in cols:
                    cols[n].append(getattr(decoded, n))
            else:
                assert channel.topic == EVENT_TOPIC
                events.append({"t_ns": decoded.t_ns, "seq": decoded.seq, "kind": decoded.kind,
                               "detail": json.loads(decoded.detail_json)})
    return cols, events


def decode_rosbags(path: Path) -> tuple[dict[str, list[Any]], list[dict[str, Any]]]:
    """The file read as a ROS 2 bag by ``rosbags.highlevel.AnyReader`` (types and QoS checked)."""
    from rosbags.highlevel import AnyReader

    cols = _columns()
    events: list[dict[str, Any]] = []
    with AnyReader([path]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns[SAMPLE_TOPIC].msgtype == "puncture_rt/msg/Sample"
        assert conns[EVENT_TOPIC].msgtype == "puncture_rt/msg/Event"
        qos = conns[SAMPLE_TOPIC].ext.offered_qos_profiles  # type: ignore[union-attr]
        assert qos and qos[0].reliability.name == "RELIABLE" and qos[0].durability.name == "VOLATILE"
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == SAMPLE_TOPIC:
                for n in cols:
                    cols[n].append(getattr(msg, n))
            else:
                events.append({"t_ns": msg.t_ns, "seq": msg.seq, "kind": msg.kind,
                               "detail": json.loads(msg.detail_json)})
    return cols, events


def decode_foxglove_js(path: Path, js_dir: Path) -> tuple[dict[str, list[Any]], list[dict[str, Any]], dict[str, Any]]:
    """``tests/js/decode_mcap.mjs``: @mcap/core + @foxglove/rosmsg + @foxglove/rosmsg2-serialization."""
    done = subprocess.run(["node", str(js_dir / "decode_mcap.mjs"), str(path)], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    return out["sample"], out["events"], out


def mcap_doctor(path: Path) -> dict[str, Any]:
    """``pymcap-cli doctor --strict-message-order``: its summary line plus the non-info findings."""
    exe = Path(sys.executable).parent / "pymcap-cli"
    done = subprocess.run([str(exe), "doctor", str(path), "--strict-message-order", "--format", "jsonl"],
                          capture_output=True, text=True, timeout=300)
    lines = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    summary = next(x for x in lines if x.get("type") == "summary")
    findings = [x for x in lines if x.get("type") == "finding" and x.get("severity") != "info"]
    return {**summary, "returncode": done.returncode, "findings": findings}


def test_mcap_ros2_support_decodes_every_message(recording: tuple[Path, Recording]) -> None:
    path, rec = recording
    cols, events = decode_mcap_ros2(path)
    assert len(cols["seq"]) == len(rec.samples) and len(events) == len(rec.events)
    assert mismatches(cols, rec) == 0
    assert same_events(events, rec)


def test_rosbags_reads_it_as_a_ros2_bag(recording: tuple[Path, Recording]) -> None:
    path, rec = recording
    cols, events = decode_rosbags(path)
    assert len(cols["seq"]) == len(rec.samples)
    assert mismatches(cols, rec) == 0
    assert same_events(events, rec)


@pytest.fixture(scope="session")
def node_packages() -> Path:
    return require_node_packages()


def test_foxglove_js_decoders(recording: tuple[Path, Recording], node_packages: Path) -> None:
    path, rec = recording
    cols, events, out = decode_foxglove_js(path, node_packages)
    assert out["profile"] == "ros2"
    assert out["schemas"] == {"puncture_rt/msg/Sample": "ros2msg", "puncture_rt/msg/Event": "ros2msg"}
    assert out["counts"] == {SAMPLE_TOPIC: len(rec.samples), EVENT_TOPIC: len(rec.events)}
    assert mismatches(cols, rec) == 0
    assert same_events(events, rec)


def test_mcap_doctor(recording: tuple[Path, Recording]) -> None:
    path, _ = recording
    res = mcap_doctor(path)
    assert res["returncode"] == 0 and res["errors"] == 0 and res["warnings"] == 0, res["findings"]
    assert res["complete"] and res["messages"] > 0

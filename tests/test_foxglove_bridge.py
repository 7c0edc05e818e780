"""The Foxglove bridge sends one CDR message per sample that decodes to the same values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from puncture_rt.core.sample import SAMPLE_DTYPE
from _cdr import decode_cdr

from puncture_rt.recording.schema import SCHEMA_NAME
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


def test_forwarder_runs_never_jump_back_and_are_announced_events_as_recorded(tmp_path: Path) -> None:
    """A bridge left up across two runs: run 2's seq and t_ns restart at 0; its log times go on
    after run 1's, a run_start event announces each run, events are the recorded Event message."""
    from mcap.reader import make_reader

    from puncture_rt.recording.schema import EVENT_SCHEMA_NAME, decode_event_cdr
    from puncture_rt.telemetry.foxglove_bridge import FoxgloveForwarder, backlog_size

    ctx = fg.Context()
    out = tmp_path / "runs.mcap"
    writer = fg.open_mcap(str(out), context=ctx)
    wall = [10_000_000_000]
    fwd = FoxgloveForwarder(context=ctx, clock_ns=lambda: wall[0])
    recs = _records(1000)
    for run in range(2):
        for i in range(0, 1000, 100):
            fwd("samples", "sim", SampleBatch(first_seq=i, records=recs[i:i + 100], phase_names=("a", "b")))
        fwd("event", "sim", {"kind": "transition", "t_ns": int(recs["t_ns"][500]), "seq": 500, "event_seq": 1,
                             "from": "armed", "to": "running", "rig": "sim", "wall_time_s": 1.0})
        fwd("event", "sim", {"kind": "command_received", "cmd": "stop", "event_seq": 2})  # no t_ns: newest sample
        wall[0] -= 1_470_000_000  # the wall clock of run 2's start lies before run 1's last log time
    writer.close()
    assert fwd.runs == 2 and fwd.sample_messages == 2000
    with out.open("rb") as fh:
        got = [(sch, ch, m) for sch, ch, m in make_reader(fh).iter_messages(log_time_order=False)]
    times = [m.log_time for _, ch, m in got if ch.topic == "/puncture/sample"]
    assert len(times) == 2000 and all(b > a for a, b in zip(times, times[1:]))   # never back, never equal
    events = [(sch.name, decode_event_cdr(m.data)) for sch, ch, m in got if ch.topic == "/puncture/event"]
    assert {name for name, _ in events} == {EVENT_SCHEMA_NAME}
    kinds = [e[2] for _, e in events]
    assert kinds == ["run_start", "transition", "command_received"] * 2
    t_ns, seq, kind, detail = events[1][1]
    assert (seq, kind) == (500, "transition") and json.loads(detail)["to"] == "running"
    assert events[2][1][1] == 999                                             # at the newest sample
    assert backlog_size(10_000.0) >= 50_000 > backlog_size(1_000.0) and backlog_size(None) == backlog_size(10_000.0)


def _ws_frame(op: int, payload: bytes, *, mask: bool = False, fin: bool = True) -> bytes:
    head = bytes([(0x80 if fin else 0) | op])
    n = len(payload)
    m = 0x80 if mask else 0
    head += bytes([m | n]) if n < 126 else bytes([m | 126]) + n.to_bytes(2, "big")
    if not mask:
        return head + payload
    key = b"\x01\x02\x03\x04"
    return head + key + bytes(x ^ key[i % 4] for i, x in enumerate(payload))


def test_client_tally_counts_what_the_sdk_dropped_for_a_client() -> None:
    """The relay reads along: advertise, subscribe, then samples with a seq gap of 3 (dropped) and a
    new run (seq back to 0: not a drop); frames split at odd places and fragmented."""
    from puncture_rt.telemetry.foxglove_relay import ClientTally, WsFrames

    tally, down, up = ClientTally(1), WsFrames(), WsFrames()
    adv = json.dumps({"op": "advertise", "channels": [{"id": 7, "topic": "/puncture/sample"},
                                                      {"id": 8, "topic": "/puncture/status"}]}).encode()
    sub = json.dumps({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": 7}]}).encode()

    def sample(seq: int) -> bytes:
        return b"\x01" + (3).to_bytes(4, "little") + (0).to_bytes(8, "little") + b"\x00\x01\x00\x00" + \
            seq.to_bytes(8, "little") + bytes(120)

    stream = _ws_frame(0x1, adv)
    for op, p in down.feed(stream[:5]) + down.feed(stream[5:]):
        tally.from_server(op, p)
    for op, p in up.feed(_ws_frame(0x1, sub, mask=True)):
        tally.from_client(op, p)
    msgs = b"".join(_ws_frame(0x2, sample(s)) for s in (0, 1, 2, 6, 7))
    big = sample(8)
    msgs += _ws_frame(0x2, big[:10], fin=False) + _ws_frame(0x0, big[10:])  # fragmented
    msgs += b"".join(_ws_frame(0x2, sample(s)) for s in (0, 1))              # run 2
    for i in range(0, len(msgs), 37):
        for op, p in down.feed(msgs[i:i + 37]):
            tally.from_server(op, p)
    assert tally.as_dict() == {"client": 1, "connected": True, "delivered": {}, "dropped": 3, "queue_dropped": {},
                               "sdk_dropped": 3}


def test_client_tally_leaves_out_what_the_bridge_never_received() -> None:
    """A seq gap the bridge's own input had (Zenoh lost it) is not the SDK dropping for this client."""
    from puncture_rt.telemetry.foxglove_relay import ClientTally

    tally = ClientTally(1, upstream_gaps=lambda last, seq: 2 if (last, seq) == (2, 6) else 0)
    tally.from_server(0x1, json.dumps({"op": "advertise", "channels": [{"id": 7, "topic": "/puncture/sample"}]}).encode())
    tally.from_client(0x1, json.dumps({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": 7}]}).encode())
    for s in (0, 1, 2, 6, 7, 10):
        tally.from_server(0x2, _sample(s))
    assert tally.sdk_dropped == 1 + 2          # of 3..5, 2 never reached the bridge; 8, 9 dropped


def test_client_queue_drops_oldest_data_never_control_and_counts_it() -> None:
    from puncture_rt.telemetry.foxglove_relay import ClientQueue, ClientTally

    tally = ClientTally(1)
    q = ClientQueue(3, tally)
    adv = json.dumps({"op": "advertise", "channels": [{"id": 7, "topic": "/puncture/sample"}]}).encode()
    q.put(0x1, adv, b"A")
    tally.from_client(0x1, json.dumps({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": 7}]}).encode())
    for s in range(5):
        q.put(0x2, _sample(s), bytes([s]))
    q.put(0x1, b"{}", b"B")                    # control: never dropped, does not count
    assert tally.queue_dropped == {"/puncture/sample": 2} and tally.dropped == 2
    assert q.take(1) == b"A" and q.take(10) == bytes([2, 3, 4]) + b"B" and q.take(10) == b""
    assert tally.delivered == {"/puncture/sample": 3}


def _sample(seq: int) -> bytes:
    """A MessageData frame's payload of subscription 3 holding a sample CDR message with ``seq``."""
    return b"\x01" + (3).to_bytes(4, "little") + (0).to_bytes(8, "little") + b"\x00\x01\x00\x00" + \
        seq.to_bytes(8, "little") + bytes(120)


# ------------------------------------------------------------------ the bridge as a client sees it
import json  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

from typer.testing import CliRunner  # noqa: E402

from _hang import HANG_S, wait_until  # noqa: E402
from _net import free_port  # noqa: E402
from _node import require_node_packages  # noqa: E402
from puncture_rt.core.sample import FIELD_NAMES, HIDDEN_FIELDS  # noqa: E402
from puncture_rt.telemetry.foxglove_relay import LEGACY, SDK, rewrite_request, rewrite_response  # noqa: E402


def test_handshake_rewrite() -> None:
    req = (b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nSec-WebSocket-Protocol: " + LEGACY.encode()
           + b"\r\nSec-WebSocket-Key: abc\r\n\r\n")
    new, legacy = rewrite_request(req)
    assert legacy and SDK.encode() in new and LEGACY.encode() not in new and new.endswith(b"\r\n\r\n")
    assert b"Sec-WebSocket-Key: abc\r\n" in new
    both = req.replace(LEGACY.encode(), f"{SDK}, {LEGACY}".encode())
    assert rewrite_request(both) == (both, False)  # a client offering the new name goes through untouched
    resp = b"HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\nX: y\r\n\r\n"
    assert rewrite_response(resp) == resp.replace(b"sec-websocket-protocol: foxglove.sdk.v1",
                                                  f"Sec-WebSocket-Protocol: {LEGACY}".encode())


def test_busy_port_is_one_line_exit_2() -> None:
    from puncture_rt.cli.main import app

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        res = CliRunner().invoke(app, ["foxglove", "--port", str(port), "--duration", "1"])
    assert res.exit_code == 2, res.output
    err = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and f"ws://127.0.0.1:{port}" in err[0] and "in use" in err[0], res.output
    assert "Traceback" not in res.output


@pytest.mark.parametrize("subprotocol", ["legacy", SDK])
def test_official_js_client_connects_and_decodes(subprotocol: str, tmp_path: Path) -> None:
    """@foxglove/ws-protocol 0.8 (foxglove.websocket.v1) and a foxglove.sdk.v1 client, live."""
    import jsonschema

    from puncture_rt.telemetry.foxglove_bridge import BridgeHooks, BridgeOptions, run_foxglove_bridge
    from puncture_rt.telemetry.publisher import TelemetryPublisher
    from puncture_rt.telemetry.schemas import BRIDGE_STATUS_SCHEMA, STATUS_SCHEMA
    from puncture_rt.telemetry.session import loopback_overrides, open_session
    from puncture_rt.telemetry.status import LiveStatus

    js = require_node_packages()
    zport = free_port()
    rig = open_session(overrides=loopback_overrides(listen=[zport]))
    stop = threading.Event()
    ready: dict[str, Any] = {}
    result: dict[str, Any] = {}
    options = BridgeOptions(rig_name="fx", port=0, zenoh_overrides=loopback_overrides(connect=[zport], timeout_ms=5000))
    bridge = threading.Thread(target=lambda: result.update(run_foxglove_bridge(
        options, BridgeHooks(on_ready=lambda r: ready.update(port=r.port)), stop=stop).as_dict()), daemon=True)
    bridge.start()
    sent: list[np.ndarray] = []
    try:
        deadline = time.monotonic() + 20
        while not ready and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ready, "the bridge did not start"
        out_file = (tmp_path / "client.json").open("w")  # a file, not a pipe nobody reads yet
        client = subprocess.Popen(["node", str(js / "ws_client.mjs"), f"ws://127.0.0.1:{ready['port']}",
                                   subprotocol, "500", "20000"], stdout=out_file, stderr=subprocess.PIPE,
                                  text=True)
        live = LiveStatus(["a", "b"], controller="artdic", rate_hz=10_000.0)
        with TelemetryPublisher(rig, "fx", batch_ms=5.0) as pub:
            first = 0
            while client.poll() is None and time.monotonic() < deadline:
                recs = _records(first + 100)[first:]
                live.add(recs)
                pub.publish_samples(recs, ["a", "b"])
                pub.flush()
                sent.append(recs)
                pub.publish_status(live.build(state=2))
                pub.publish_event({"kind": "phase", "t_ns": int(recs["t_ns"][0]), "seq": first,
                                   "detail": {"from": "a", "to": "b"}})
                first += 100
                time.sleep(0.05)
        _, err_text = client.communicate(timeout=30)
        out_file.close()
        out_text = (tmp_path / "client.json").read_text()
    finally:
        stop.set()
        bridge.join(10)
        rig.close()
    assert out_text.startswith("{"), err_text
    out = json.loads(out_text)
    assert client.returncode == 0, (out.get("error"), err_text)
    want = SDK if subprotocol == SDK else LEGACY
    assert out["subprotocol"] == want and out["negotiated"] == want
    assert out["serverInfo"]["name"] == "puncture-rt"
    schemas = {c["topic"]: (c["schemaName"], c["encoding"], c["schemaEncoding"]) for c in out["channels"]}
    assert schemas == {"/puncture/sample": ("puncture_rt/msg/Sample", "cdr", "ros2msg"),
                       "/puncture/status": ("puncture_rt/Status", "json", "jsonschema"),
                       "/puncture/event": ("puncture_rt/msg/Event", "cdr", "ros2msg"),  # as recorded
                       "/puncture/bridge": ("puncture_rt/BridgeStatus", "json", "jsonschema")}
    allrecs = np.concatenate(sent)
    by_seq = {int(r["seq"]): r for r in allrecs}
    mismatches = 0
    for m in out["samples"]:
        r = by_seq[m["seq"]]
        assert not HIDDEN_FIELDS & set(m), "Foxglove shows the padding byte as a field"
        mismatches += sum(m[n] != r[n].item() for n in FIELD_NAMES if n not in HIDDEN_FIELDS)
        mismatches += m["phase_name"] != ["a", "b"][int(r["phase"])]
    assert len(out["samples"]) >= 500 and mismatches == 0
    for st in out["status"]:
        jsonschema.validate(st, STATUS_SCHEMA)
    for st in out["bridge"]:                 # the bridge's own status, if a second passed while connected
        jsonschema.validate(st, BRIDGE_STATUS_SCHEMA)
    kinds = [ev["kind"] for ev in out["events"]]
    assert kinds[0] == "run_start" or "phase" in kinds
    for ev in out["events"]:
        assert set(ev) == {"t_ns", "seq", "kind", "detail_json"}, ev         # the recorded Event message
        detail = json.loads(ev["detail_json"])
        if ev["kind"] == "phase":
            assert detail["to"] == "b" and detail["rig"] == "fx" and ev["seq"] % 100 == 0
    assert result["connections"] >= 1
    assert result["legacy_connections"] == (1 if subprotocol == "legacy" else 0)
    tally = result["clients"][0]   # read from the relayed bytes: what this client was sent, and dropped
    assert tally["delivered"]["/puncture/sample"] >= len(out["samples"]) and tally["dropped"] == 0, tally


def test_shipped_layout_names_real_fields() -> None:
    """docs/foxglove-layout.json: every panel is placed, every message path exists in our schemas."""
    root = Path(__file__).resolve().parents[1]
    doc = json.loads((root / "docs" / "foxglove-layout.json").read_text(encoding="utf-8"))

    def leaves(node: Any) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    placed = leaves(doc["layout"])
    assert sorted(placed) == sorted(doc["configById"])
    fields = {*FIELD_NAMES, "phase_name"} - HIDDEN_FIELDS
    paths = [p["value"] for cfg in doc["configById"].values() for p in cfg.get("paths", [])]
    assert paths and all(p.startswith("/puncture/sample.") and p.split(".", 1)[1] in fields for p in paths), paths
    for want in ("f_un", "f_ref_un", "x_um", "x_ref_um", "u_v", "s", "k_hat"):
        assert f"/puncture/sample.{want}" in paths
    raw = {cfg["topicPath"] for cfg in doc["configById"].values() if "topicPath" in cfg}
    assert raw == {"/puncture/event", "/puncture/status"}


def test_a_client_that_stops_reading_is_counted_dropping_a_reading_one_loses_nothing(tmp_path: Path) -> None:
    """Two official clients (@foxglove/ws-protocol): one reads everything, one stops reading after 200
    samples. The stalled one is counted as dropping (its tally, /puncture/bridge, one logged episode);
    the reading one gets every sample, 0 dropped."""
    from puncture_rt.telemetry.foxglove_bridge import BridgeHooks, BridgeOptions, run_foxglove_bridge
    from puncture_rt.telemetry.publisher import TelemetryPublisher
    from puncture_rt.telemetry.session import loopback_overrides, open_session

    js = require_node_packages()
    zport = free_port()
    rig = open_session(overrides=loopback_overrides(listen=[zport]))
    stop = threading.Event()
    ready: dict[str, Any] = {}
    episodes: list[Any] = []
    result: dict[str, Any] = {}
    # a per-client queue of 0.1 s (2074 messages at the assumed 10 kHz): the test need not fill 5 s of samples
    options = BridgeOptions(rig_name="fx", port=0, backlog_s=0.1, status_period_s=0.2, episode_quiet_s=0.5,
                            zenoh_overrides=loopback_overrides(connect=[zport], timeout_ms=5000))
    statuses: list[Any] = []
    hooks = BridgeHooks(on_ready=lambda r: ready.update(port=r.port), on_episode=episodes.append,
                        on_status=statuses.append)
    bridge = threading.Thread(target=lambda: result.update(run_foxglove_bridge(options, hooks, stop=stop).as_dict()),
                              daemon=True)
    bridge.start()
    n_total = 0
    try:
        deadline = time.monotonic() + HANG_S
        while not ready and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ready, "the bridge did not start"
        url = f"ws://127.0.0.1:{ready['port']}"
        clients = {}
        for name, extra in (("reader", []), ("staller", ["200"])):
            # the clients' own timeout only ends a hang: the test stops them (at load 13, 60 s were too few)
            clients[name] = subprocess.Popen(["node", str(js / "ws_count.mjs"), url, str(int(10 * HANG_S * 1000)), *extra],
                                             stdout=(tmp_path / f"{name}.json").open("w"), stderr=subprocess.PIPE,
                                             text=True)
            assert clients[name].stderr is not None
            assert clients[name].stderr.readline().strip() == "subscribed"
        progress = [0]

        def follow_reader() -> None:
            for line in clients["reader"].stderr:  # type: ignore[union-attr]
                if line.startswith("progress "):
                    progress.append(int(line.split()[1]))

        threading.Thread(target=follow_reader, daemon=True).start()
        with TelemetryPublisher(rig, "fx", batch_ms=5.0) as pub:
            for first in range(0, 60_000, 500):  # 6 s of a 10 kHz rig, at ≤ 10 kHz
                pub.publish_samples(_records(first + 500)[first:], ["a", "b"])
                pub.flush()
                n_total = first + 500
                time.sleep(0.05)
        # the reader has read it all; the staller is seen dropping (by the status the bridge publishes)
        assert wait_until(lambda: progress[-1] >= n_total and _dropping(statuses, 2), timeout=3 * HANG_S), (
            progress[-1:], statuses[-1:], clients["staller"].poll())
        assert not episodes   # a stalled client keeps dropping (newer messages push out its oldest) ...
        clients["staller"].terminate()                  # ... until it leaves: the episode ends, logged once
        assert wait_until(lambda: bool(episodes), timeout=3 * HANG_S), statuses[-1:]
        clients["reader"].terminate()
        for p in clients.values():
            p.wait(HANG_S)
        out = {name: json.loads((tmp_path / f"{name}.json").read_text()) for name in clients}
    finally:
        stop.set()
        bridge.join(HANG_S)
        rig.close()
    reader, staller = out["reader"], out["staller"]
    assert [(r["first"], r["count"], r["lost"]) for r in reader["runs"]] == [(0, n_total, 0)], reader["runs"]
    assert staller["stalled"] and staller["messages"] < n_total
    by_client = {c["client"]: c for c in result["clients"]}
    assert by_client[1]["dropped"] == 0 and by_client[1]["delivered"]["/puncture/sample"] == n_total
    assert by_client[2]["dropped"] > 0 and by_client[2]["queue_dropped"]["/puncture/sample"] > 0, by_client[2]
    # logged once per episode, not per message: one episode, holding every drop of the staller
    assert [(e.client, e.dropped) for e in episodes] == [(2, by_client[2]["dropped"])], episodes
    assert result["drop_episodes"] == [e.as_dict() for e in episodes] and result["dropped_samples"] == by_client[2]["dropped"]
    seen = {c["client"]: c for c in reader["bridge"]["clients"]}    # /puncture/bridge, as the reader got it
    assert seen[1]["dropped"] == 0 and seen[2]["dropped"] > 0 and seen[2]["episodes"] == 1


def _dropping(statuses: list[Any], client: int) -> bool:
    return bool(statuses) and any(c.client == client and c.dropping for c in statuses[-1].clients)

"""Zenoh telemetry with real sessions on loopback (no mocks).

Every session is a peer with multicast scouting and gossip off and explicit
``tcp/127.0.0.1:<free port>`` endpoints, so tests do not see each other or the LAN.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from _hang import HANG_S, wait_until
from _net import free_port, loopback_pair
from puncture_rt.core.errors import ConfigError
from puncture_rt.core.sample import FIELD_NAMES, FIELDS, SAMPLE_DTYPE
from puncture_rt.telemetry.commands import CommandListener, Outcome, RemoteCommand, parse_command, send_command
from puncture_rt.telemetry.keys import RigKeys, split_key
from puncture_rt.telemetry.payloads import decode_samples, encode_json, encode_samples
from puncture_rt.telemetry.publisher import MAX_BATCH_RECORDS, TelemetryPublisher
from puncture_rt.telemetry.replay_publish import _STEP_S, publish_records, replay_publish
from puncture_rt.telemetry.session import (
    check_command_config,
    load_config,
    loopback_overrides,
    open_config,
    open_session,
)
from puncture_rt.telemetry.subscriber import TelemetrySubscriber, query_info

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
PHASES = ["approach", "puncture"]


# ------------------------------------------------------------------------------ helpers

def _records(n: int, first: int = 0) -> np.ndarray:
    r = np.zeros(n, dtype=SAMPLE_DTYPE)
    seq = np.arange(first, first + n, dtype=np.uint64)
    r["seq"] = seq
    r["t_ns"] = seq.astype(np.int64) * 100_000
    r["t_s"] = r["t_ns"] / 1e9
    r["x_um"] = np.sin(r["t_s"]) * 50
    r["x_ref_um"] = r["x_um"] + 0.1
    r["f_un"] = np.cos(r["t_s"]) * 250
    r["f_ref_un"] = r["f_un"] - 1.0
    r["u_v"] = seq.astype(np.float64) * 1e-3
    r["phase"] = (seq >= first + n // 2).astype(np.uint8)
    r["state"] = 2
    r["flags"] = 3
    return r


def _wait(pred: Callable[[], bool], timeout: float = HANG_S) -> bool:
    return wait_until(pred, timeout)


@pytest.fixture()
def pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """(rig session listening on a free port, remote session connected to it)."""
    with loopback_pair() as sessions:
        yield sessions


def _ready(pub: TelemetryPublisher, sub: TelemetrySubscriber) -> None:
    # wait until the subscriber's declarations reached the publisher side
    assert _wait(pub.has_subscribers), "subscriber never matched"
    time.sleep(0.05)


# ------------------------------------------------------------------------------ payloads
def test_samples_payload_roundtrip_and_layout() -> None:
    recs = _records(7, first=100)
    data = encode_samples(recs, PHASES)
    header, body = data.split(b"\n", 1)
    h = json.loads(header)
    assert h["first_seq"] == 100 and h["count"] == 7
    assert [n for n, _ in h["dtype"]] == list(FIELD_NAMES)
    assert len(body) == 7 * SAMPLE_DTYPE.itemsize == 7 * h["itemsize"]
    batch = decode_samples(data)
    assert batch.records.tobytes() == recs.tobytes() and batch.phase_names == tuple(PHASES)
    assert json.loads(encode_json({"x": float("nan"), "y": np.float64(2.0)})) == {"x": None, "y": 2.0}
    assert split_key("puncture/r1/cmd/stop") == ("r1", "cmd/stop")
    assert RigKeys("r1").cmd("stop") == "puncture/r1/cmd/stop"


def test_session_config_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 'peer', nonsense_key: 1 }")
    with pytest.raises(ConfigError, match="bad.json5"):
        load_config(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.json5")
    with pytest.raises(ConfigError, match="access control"):
        check_command_config(load_config(), source="<defaults>")
    check_command_config(load_config(CONFIGS / "zenoh-acl-example.json5"))


# ------------------------------------------------------------------------------ streaming
def test_every_seq_of_20000_samples_arrives_or_is_counted_lost(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    rig, remote = pair
    recs = _records(20_000)
    with TelemetryPublisher(rig, "bench-1", batch_ms=10.0) as pub, \
            TelemetrySubscriber(remote, "bench-1", collect=True) as sub:
        _ready(pub, sub)
        # 10 kHz producer drained every ~1 ms in blocks of 10, like the I/O process
        t0 = time.monotonic()
        for i in range(0, len(recs), 10):
            pub.publish_samples(recs[i:i + 10], PHASES)
            lag = t0 + (i + 10) * 1e-4 - time.monotonic()
            if lag > 0:
                time.sleep(lag)
        pub.flush()
        # the last batch arrived (or its loss was counted): every seq is accounted for
        ok = sub.wait_for(lambda s: s.snapshot()["next_seq"] == len(recs), HANG_S)
        assert ok, (sub.snapshot(), pub.stats)
        got = sub.records()
        sizes = [b.count for b in sub.batches()]
        snap = sub.snapshot()
    # Every put is CongestionControl.DROP (the I/O process must never block): on a quiet host
    # nothing is lost; a loaded one may drop a batch, and then the subscriber must say so
    # exactly. What arrives is what was sent, bit for bit, in order.
    assert snap["samples"] + snap["lost"] == len(recs) and snap["lost"] == sum(g.lost for g in sub.gaps)
    assert got.tobytes() == recs[np.isin(recs["seq"], got["seq"])].tobytes()
    assert snap["samples"] > 0
    # ~10 ms batches at 10 kHz: about 100 records each. A producer that lags on a loaded host
    # catches up faster than 10 kHz, so a 10 ms batch may hold more, up to the cap: the bound
    # only says "batched by time" (not one put per call, not one giant batch)
    assert 50 <= float(np.median(sizes)) <= MAX_BATCH_RECORDS, sizes[:20]


def test_gap_is_reported(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    rig, remote = pair
    recs = np.concatenate([_records(50), _records(50, first=80)])  # 30 samples lost in the ring
    with TelemetryPublisher(rig, "r", batch_ms=10.0) as pub, TelemetrySubscriber(remote, "r") as sub:
        _ready(pub, sub)
        pub.publish_samples(recs, PHASES)
        pub.flush()
        assert sub.wait_for(lambda s: s.samples_received == 100, HANG_S)
        gaps = sub.gaps
    assert [(g.expected, g.got, g.lost) for g in gaps] == [(50, 80, 30)]


def test_status_events_and_info(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    rig, remote = pair
    with TelemetryPublisher(rig, "r2") as pub, TelemetrySubscriber(remote, None) as sub:
        pub.set_info({"config": {"controller": "aretdic", "gains": {"rho": 0.5}}, "start_wall_s": 1.0})
        _ready(pub, sub)
        pub.publish_status({"state": "running", "phase": "approach", "ring_fill": 0.01,
                            "loop": {"lateness_p99_us": 12.5}, "fault": None})
        pub.publish_event({"kind": "transition", "from": "armed", "to": "running"})
        assert sub.wait_for(lambda s: s.status is not None and len(s.events()) == 1, HANG_S)
        assert sub.rig == "r2"
        status = sub.status
        assert status is not None and status["phase"] == "approach" and status["rig"] == "r2"
        assert sub.events()[0]["to"] == "running" and sub.events()[0]["event_seq"] == 1
        info = query_info(remote, "r2", timeout=3)
    assert info is not None and info["config"]["gains"]["rho"] == 0.5 and info["rig"] == "r2"


# ------------------------------------------------------------------------------ commands
def test_parse_command() -> None:
    assert parse_command("puncture/r/cmd/stop", b"").name == "stop"
    cmd = parse_command("puncture/r/cmd/arm", b'{"cmd": "arm", "id": "42", "from": "ui"}')
    assert (cmd.name, cmd.request_id, cmd.sender) == ("arm", "42", "ui")
    for key, payload in [("puncture/r/cmd/reboot", b""), ("puncture/r/cmd/stop", b"{not json"),
                         ("puncture/r/cmd/stop", b"[1]"), ("puncture/r/cmd/stop", b'{"cmd": "start"}'),
                         ("puncture/r/cmd/stop", b'{"volts": "9"}')]:
        with pytest.raises(ValueError):
            parse_command(key, payload)


def _acl_sessions(tmp_path: Path) -> tuple[int, zenoh.Config]:
    port = free_port()
    rig_cfg = load_config(CONFIGS / "zenoh-acl-example.json5", overrides={
        "listen/endpoints": [f"tcp/127.0.0.1:{port}"],
        "transport/auth/usrpwd/dictionary_file": str(CONFIGS / "zenoh-users-example.txt"),
    })
    return port, rig_cfg


def _client(name: str, port: int, **extra: object) -> zenoh.Session:
    ov: dict[str, object] = {"connect/endpoints": [f"tcp/127.0.0.1:{port}"], "connect/timeout_ms": 1000}
    ov.update(extra)
    return open_session(CONFIGS / f"zenoh-client-{name}-example.json5", overrides=ov)


def test_acl_viewer_cannot_command_operator_can(tmp_path: Path) -> None:
    port, rig_cfg = _acl_sessions(tmp_path)
    check_command_config(rig_cfg)
    rig = open_config(rig_cfg)
    viewer = _client("viewer", port)
    operator = _client("operator", port)
    try:
        received: list[RemoteCommand] = []
        got = threading.Event()

        def on_cmd(cmd: RemoteCommand) -> None:
            received.append(cmd)
            got.set()

        with TelemetryPublisher(rig, "acl") as pub, \
                CommandListener(rig, "acl", enabled=True, publish_event=pub.publish_event, callback=on_cmd), \
                TelemetrySubscriber(viewer, "acl") as vsub, TelemetrySubscriber(operator, "acl") as osub:
            pub.set_info({"x": 1})
            _ready(pub, vsub)
            # telemetry reaches both identities
            pub.publish_status({"state": "running"})
            assert vsub.wait_for(lambda s: s.status is not None, HANG_S)
            assert osub.wait_for(lambda s: s.status is not None, HANG_S)
            assert query_info(viewer, "acl", timeout=3) is not None
            # the viewer's stop is dropped by access control: never delivered
            send_command(viewer, "acl", "stop", request_id="v1")
            assert not got.wait(1.0)
            assert received == []
            # the operator's stop goes through
            send_command(operator, "acl", "stop", request_id="o1", sender="test")
            assert got.wait(5.0)
            assert [(c.name, c.request_id) for c in received] == [("stop", "o1")]
            # malformed from the operator: refused, reported as an event, not delivered
            operator.put(RigKeys("acl").cmd("arm"), b"{broken")
            assert vsub.wait_for(lambda s: any(e["kind"] == "command_refused" for e in s.events()), HANG_S)
            assert len(received) == 1
            kinds = [e["kind"] for e in vsub.events()]
            assert "command_received" in kinds and "command_refused" in kinds
    finally:
        operator.close()
        viewer.close()
        rig.close()


def test_acl_wrong_or_unknown_credentials_cannot_connect(tmp_path: Path) -> None:
    port, rig_cfg = _acl_sessions(tmp_path)
    rig = open_config(rig_cfg)
    try:
        with pytest.raises(ConfigError, match="cannot open Zenoh session"):
            _client("viewer", port, **{"transport/auth/usrpwd/password": "wrong"})
        with pytest.raises(ConfigError, match="cannot open Zenoh session"):
            _client("viewer", port, **{"transport/auth/usrpwd/user": "mallory"})
    finally:
        rig.close()


def test_disabled_commands_refused_with_event(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    rig, remote = pair
    with TelemetryPublisher(rig, "off") as pub, TelemetrySubscriber(remote, "off") as sub, \
            CommandListener(rig, "off", enabled=False, publish_event=pub.publish_event) as lis:
        _ready(pub, sub)
        res = send_command(remote, "off", "start", request_id="d1", outcome_timeout=3.0)
        assert res.matched and res.outcome is Outcome.REFUSED and res.event is not None
        assert "disabled" in str(res.reason) and "refused by off" in res.message()
        assert sub.wait_for(lambda s: len(s.events()) >= 1, HANG_S)
        ev = sub.events()[0]
        assert ev["kind"] == "command_refused" and "disabled" in ev["reason"] and ev["cmd"] == "start"
        assert lis.get(timeout=0) is None


def _operator_run(tmp_path: Path, tolerant_rig: Path, port: int, duration_s: float = 60.0) -> tuple[threading.Thread,
                                                                                           dict[str, object]]:
    """A real ``run`` (loop process + spawned I/O process) with commands enabled behind the example ACL."""
    from puncture_rt.config.loading import resolve
    from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
    from _remote_operator import SERVICE_ZENOH, service_overrides
    from puncture_rt.service.realtime import run

    cfg = resolve(CONFIGS / "paper-cosine.toml", rig_path=tolerant_rig,
                  overrides=["telemetry.enabled=true", "telemetry.commands_enabled=true", "telemetry.rig_name=cmdrig",
                             *SUPERVISOR_OFF_OVERRIDES])
    out: dict[str, object] = {}

    def target() -> None:
        try:
            out["summary"] = run(cfg, duration_s=duration_s, out_path=tmp_path / "cmd.mcap", rt=False,
                                 zenoh_config=str(SERVICE_ZENOH), install_signals=False,
                                 zenoh_overrides=service_overrides(port))
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            out["error"] = exc
        out["ended"] = time.monotonic()

    th = threading.Thread(target=target, daemon=True)
    th.start()
    return th, out


def test_wrong_state_refusal_and_stop_beats_a_flood(tmp_path: Path, tolerant_rig: Path) -> None:
    """Through the real path: the loop's lifecycle refuses recover while running (mailbox answer),
    then a stop sent behind 2000 queued arm commands still stops the run at once."""
    port = free_port()
    th, out = _operator_run(tmp_path, tolerant_rig, port)
    assert _wait(lambda: _listening(port) or not th.is_alive(), 60) and th.is_alive(), out
    operator = _client("operator", port, **{"connect/timeout_ms": 5000})
    try:
        with TelemetrySubscriber(operator, "cmdrig") as sub:
            assert sub.wait_for(lambda s: (s.status or {}).get("state") == "running", 60), sub.snapshot()
            res = send_command(operator, "cmdrig", "recover", request_id="r9", match_timeout=20, outcome_timeout=10)
            ev = res.event
            assert ev is not None and ev["kind"] == "command_refused", res
            assert ev["state"] == "running" and ev["reason"] == "command 'recover' not allowed in state 'running'"
            key = RigKeys("cmdrig").cmd("arm")
            for i in range(2000):
                operator.put(key, encode_json({"cmd": "arm", "id": f"a{i}"}))
            res = send_command(operator, "cmdrig", "stop", request_id="s1", outcome_timeout=30)
            th.join(timeout=60)
            assert not th.is_alive(), "run did not end after the stop"
            assert res.accepted and res.event is not None and res.event["kind"] == "command_accepted", res
            refused_full = [e for e in sub.events() if e.get("kind") == "command_refused"
                            and "queue full" in str(e.get("reason"))]
    finally:
        operator.close()
    assert "error" not in out, out.get("error")
    from puncture_rt.run.summary import RunSummary

    summary = out["summary"]
    assert isinstance(summary, RunSummary) and summary.stop_reason == "remote stop", summary
    # the stop is not starved by the flood: the run ended by the remote stop, not by its 60 s
    # duration (no wall-clock bound: a loaded host would break it). Whether some arms are refused
    # as "queue full" here depends on how fast the loop drains the mailbox (the compiled loop
    # often keeps up); the bound itself is checked deterministically in
    # test_stop_is_served_before_a_full_queue.
    assert all("queue full" in str(e.get("reason")) for e in refused_full)


def _listening(port: int) -> bool:
    import socket

    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_stop_is_served_before_a_full_queue(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    rig, remote = pair
    events: list[dict[str, object]] = []
    with CommandListener(rig, "fl", enabled=True, publish_event=events.append, max_queued=4) as lis:
        for i in range(50):
            lis.handle("puncture/fl/cmd/arm", encode_json({"id": f"a{i}"}))
        lis.handle("puncture/fl/cmd/stop", b'{"id": "s"}')
        assert lis.queued == 5  # 4 arms (the bound) + the stop
        first = lis.get(0)
        assert first is not None and (first.name, first.request_id) == ("stop", "s")
        assert [c.request_id for c in iter(lambda: lis.get(0), None)] == ["a0", "a1", "a2", "a3"]
    full = [e for e in events if e["kind"] == "command_refused" and "queue full" in str(e["reason"])]
    assert len(full) == 46 and lis.stats["queue_full"] == 46


def test_no_answer_says_when_the_rigs_events_were_lost() -> None:
    """If Zenoh reported events lost while the answer was awaited, no_answer says the answer may be among them."""
    from puncture_rt.telemetry.commands import CommandResult

    def result(missed: int) -> CommandResult:
        return CommandResult(rig="r", command="stop", key="puncture/r/cmd/stop", request_id="s",
                             outcome=Outcome.NO_ANSWER, timeout_s=3.0, events_missed=missed)

    assert "access control" in result(0).message()
    lost = result(2)
    assert "2 of its events were lost" in lost.message() and lost.to_dict()["events_missed"] == 2


def test_last_event_survives_a_congested_link() -> None:
    """The stop's outcome is the last event and the rig closes at once, while its transmit queue
    is full: the operator still gets it.

    Under load the rig's Zenoh thread does not run for a while and the queue fills (the flood of
    test_wrong_state_refusal_and_stop_beats_a_flood did it); here the client's reader stalls
    instead, which fills the queue deterministically. An event put with DROP was lost then, and
    the publisher was gone before a heartbeat could let the client recover it from the cache.
    """
    port = free_port()
    small = {"transport/link/tcp/so_sndbuf": 65536, "transport/link/tcp/so_rcvbuf": 65536}
    rig = open_session(overrides={**loopback_overrides(listen=[port]), **small})
    remote = open_session(overrides={**loopback_overrides(connect=[port]), **small})
    gate = threading.Event()
    def stalled(_s: zenoh.Sample) -> None:
        gate.wait(HANG_S)

    # on the network thread (indirect=False): while it waits, the client reads nothing off the link
    stall = remote.declare_subscriber(RigKeys("busy").events, zenoh.handlers.Callback(stalled, indirect=False))
    got: dict[str, Any] = {}
    try:
        pub = TelemetryPublisher(rig, "busy")
        lis = CommandListener(rig, "busy", enabled=True, publish_event=pub.publish_event)
        th = threading.Thread(target=lambda: got.update(res=send_command(
            remote, "busy", "stop", request_id="s1", match_timeout=HANG_S, outcome_timeout=HANG_S)), daemon=True)
        th.start()
        assert _wait(lambda: lis.queued > 0), "the stop never arrived"
        stops = lis.take_stops()
        pad = "x" * 60_000
        for i in range(200):  # 12 MB: far more than the socket buffers and Zenoh's queue hold
            pub.publish_event({"kind": "filler", "i": i, "pad": pad})
        lis.accept(stops[0], state="stopped")
        gate.set()  # after the outcome was handed over: a DROP put has already been refused by then
        lis.close()
        pub.close(linger_s=0)  # the run ended right after the stop: no linger, no later heartbeat
        rig.close()
        th.join(HANG_S)
        assert not th.is_alive()
    finally:
        gate.set()
        stall.undeclare()
        remote.close()
        if not rig.is_closed():
            rig.close()
    res = got["res"]
    assert res.outcome is Outcome.ACCEPTED and res.event is not None and res.event["id"] == "s1", res
    assert pub.stats["events_dropped"] == 0 and pub.stats["events"] >= 202, pub.stats


# ------------------------------------------------------------------------------ security defaults
def test_acl_with_default_allow_is_refused_for_commands(tmp_path: Path) -> None:
    cfg = load_config(CONFIGS / "zenoh-acl-example.json5", overrides={"access_control/default_permission": "allow"})
    with pytest.raises(ConfigError, match="default_permission"):
        check_command_config(cfg)


def test_default_service_is_loopback_only_and_clients_find_it(monkeypatch: pytest.MonkeyPatch,
                                                               tmp_path: Path) -> None:
    """No config on either side: the service listens on the first free fixed loopback port, scouting off;
    a client with no config finds both of two services (the second took the next port) in the registry."""
    import puncture_rt.telemetry.session as S

    monkeypatch.setenv("PUNCTURE_RT_REGISTRY", str(tmp_path / "reg"))
    ports = (free_port(), free_port(), free_port())
    monkeypatch.setattr(S, "LOCAL_PORTS", ports)
    svc1, ep1 = S.open_service()
    svc2, ep2 = S.open_service()
    p1 = TelemetryPublisher(svc1, "one", endpoints=ep1)
    p2 = TelemetryPublisher(svc2, "two", endpoints=ep2)
    client = S.open_session(wait_s=5.0)
    try:
        assert (ep1, ep2) == ([f"tcp/127.0.0.1:{ports[0]}"], [f"tcp/127.0.0.1:{ports[1]}"])
        for cfg in (S.load_config(role="service"), S.load_config()):
            assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
            assert json.loads(cfg.get_json("scouting/gossip/enabled")) is False
        assert json.loads(S.load_config().get_json("connect/endpoints")) == S.local_endpoints()
        seen: set[str] = set()
        raw = client.declare_subscriber("puncture/**", lambda smp: seen.add(str(smp.key_expr).split("/")[1]))
        with p1, p2:
            assert _wait(lambda: p1.has_subscribers() and p2.has_subscribers())
            time.sleep(0.05)
            p1.publish_event({"kind": "hello"})
            p2.publish_event({"kind": "hello"})
            assert _wait(lambda: seen >= {"one", "two"}), seen
        raw.undeclare()
        # that no other address reaches it: test_a_real_run_listens_on_loopback_only_beside_a_second_interface
    finally:
        client.close()
        svc2.close()
        svc1.close()


def test_all_local_ports_taken_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import puncture_rt.telemetry.session as S

    monkeypatch.setattr(S, "LOCAL_PORTS", (free_port(),))
    svc, _ = S.open_service()
    try:
        with pytest.raises(ConfigError, match="every local port .* is taken"):
            S.open_service()
    finally:
        svc.close()


def test_a_file_opens_the_network_only_by_naming_endpoints(tmp_path: Path) -> None:
    import puncture_rt.telemetry.session as S

    plain = tmp_path / "plain.json5"
    plain.write_text("{ mode: 'peer' }")
    assert S.listens_by_default(S.load_config(plain, role="service"))  # still local-only
    assert json.loads(S.load_config(plain, role="service").get_json("scouting/multicast/enabled")) is False
    net = S.load_config(CONFIGS / "zenoh-acl-example.json5", role="service")
    assert not S.listens_by_default(net)
    assert all(e.startswith("tls/") for e in json.loads(net.get_json("listen/endpoints")))
    check_command_config(net, source="zenoh-acl-example.json5")


def _tls_certs(d: Path) -> dict[str, Path]:
    """A throw-away CA and a rig certificate for localhost / 127.0.0.1 (openssl)."""
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("openssl not installed")
    files = {k: d / f"{k}" for k in ("ca.key", "ca.pem", "rig.key", "rig.csr", "rig.pem", "ext.cnf")}
    files["ext.cnf"].write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for cmd in (["req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", files["ca.key"], "-out", files["ca.pem"],
                 "-days", "2", "-subj", "/CN=test-lab-ca"],
                ["req", "-newkey", "rsa:2048", "-nodes", "-keyout", files["rig.key"], "-out", files["rig.csr"],
                 "-subj", "/CN=localhost"],
                ["x509", "-req", "-in", files["rig.csr"], "-CA", files["ca.pem"], "-CAkey", files["ca.key"],
                 "-CAcreateserial", "-out", files["rig.pem"], "-days", "2", "-extfile", files["ext.cnf"]]):
        subprocess.run(["openssl", *map(str, cmd)], check=True, capture_output=True)
    return files


def test_network_example_with_tls_auth_and_acl(tmp_path: Path) -> None:
    """The README's network setup, on loopback: TLS + usrpwd + ACL; a plain TCP client cannot connect."""
    certs = _tls_certs(tmp_path)
    port = free_port()
    rig_cfg = load_config(CONFIGS / "zenoh-acl-example.json5", role="service", overrides={
        "listen/endpoints": [f"tls/127.0.0.1:{port}"],
        "transport/link/tls/listen_private_key": str(certs["rig.key"]),
        "transport/link/tls/listen_certificate": str(certs["rig.pem"]),
        "transport/auth/usrpwd/dictionary_file": str(CONFIGS / "zenoh-users-example.txt"),
    })
    check_command_config(rig_cfg)
    rig = open_config(rig_cfg)
    try:
        viewer = open_session(CONFIGS / "zenoh-client-viewer-example.json5", overrides={
            "connect/endpoints": [f"tls/localhost:{port}"], "transport/link/tls/root_ca_certificate": str(certs["ca.pem"])})
        try:
            with TelemetryPublisher(rig, "tls") as pub, TelemetrySubscriber(viewer, "tls") as sub:
                _ready(pub, sub)
                pub.publish_status({"state": "running"})
                assert sub.wait_for(lambda s: s.status is not None, HANG_S)
        finally:
            viewer.close()
        with pytest.raises(ConfigError, match="cannot open Zenoh session"):
            open_session(overrides={"connect/endpoints": [f"tcp/127.0.0.1:{port}"], "connect/timeout_ms": 1000,
                                    "connect/exit_on_failure": True})
    finally:
        rig.close()


def test_a_real_run_listens_on_loopback_only_beside_a_second_interface(tmp_path: Path, tolerant_rig: Path) -> None:
    """A real ``run`` with default telemetry, in a network namespace that also has a veth interface
    (10.213.0.1): its service is reached on 127.0.0.1 and refused on the other address, which a
    wildcard listener shows is reachable. Needs no network of the host; never skips."""
    import shutil
    import subprocess
    import sys

    unshare = shutil.which("unshare")
    assert unshare is not None, "util-linux's unshare is needed for this test"
    # root: a plain network namespace; otherwise a user namespace maps us to root inside it
    ns = [unshare, "--net"] if os.geteuid() == 0 else [unshare, "--net", "--map-root-user"]
    proc = subprocess.run([*ns, sys.executable, str(Path(__file__).parent / "_netns_probe.py"),
                           str(CONFIGS / "paper-cosine.toml"), str(tolerant_rig), "sim", str(tmp_path / "ns.mcap"),
                           str(HANG_S)], capture_output=True, text=True, timeout=3 * HANG_S,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["control_reachable"], res  # the second interface carries TCP
    assert res["started"] and res["status_seen"] and res["still_running"] and res["loopback_reachable"], res  # its service is up on loopback
    assert not res["other_reachable"], res  # and on no other address
    assert res["rc"] == 0 and res["recorded"], res  # Ctrl-C ended the run cleanly


@pytest.mark.parametrize("content", [None, b"{ nonsense ]]] \x00\xff", b""])
def test_bad_zenoh_config_one_line_exit_2_for_clients(tmp_path: Path, content: bytes | None) -> None:
    from typer.testing import CliRunner

    from puncture_rt.cli.main import app

    cfg = tmp_path / "z.json5"
    if content is not None:
        cfg.write_bytes(content)
    for args in (["monitor", "--duration", "0.1"], ["stop", "--rig", "x"], ["foxglove", "--duration", "0.1", "--port", "0"]):
        res = CliRunner().invoke(app, [*args, "--zenoh-config", str(cfg)])
        errors = [x for x in res.output.splitlines() if x.startswith("error:")]
        assert res.exit_code == 2, (args, res.output)
        assert len(errors) == 1 and "z.json5" in errors[0] and "Traceback" not in res.output, (args, res.output)
        if args[0] != "foxglove":  # foxglove prints its banner first
            assert res.output.strip() == errors[0], res.output


# ------------------------------------------------------------------------------ payload fuzzing
_KEYS = st.sampled_from(["puncture/r/cmd/stop", "puncture/r/cmd/arm", "puncture/r/cmd/start",
                         "puncture/r/cmd/recover", "puncture/r/cmd/reboot", "puncture/r/cmd/", "puncture/r/status"])
_JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
                     lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
                     max_leaves=12)
_FIELDS = st.dictionaries(st.sampled_from(["cmd", "id", "from", "reason", "volts"]),
                          st.text(max_size=600) | st.integers() | st.none() | st.just("stop"), max_size=5)
_PAYLOADS = (st.binary(max_size=5000) | _JSON.map(lambda v: json.dumps(v).encode())
             | _FIELDS.map(lambda v: json.dumps(v).encode()) | st.integers(1, 5000).map(lambda n: b"[" * n)
             | st.just(b'{"id": "\\ud800"}'))


@settings(max_examples=400, deadline=None)
@given(key=_KEYS, payload=_PAYLOADS)
def test_fuzzed_payloads_are_refused_or_accepted_never_raise(key: str, payload: bytes) -> None:
    """Every put gives exactly one outcome: a valid command queued, or one command_refused event."""
    events: list[dict[str, object]] = []
    lis = CommandListener.__new__(CommandListener)  # no session needed for handle()
    CommandListener.__init__(lis, _NullSession(), "r", enabled=True, publish_event=events.append)  # type: ignore[arg-type]
    cmd = lis.handle(key, payload)
    if cmd is None:
        assert [e["kind"] for e in events] == ["command_refused"], events
        json.dumps(events[0])  # the event itself is publishable
        encode_json(events[0])
    else:
        assert [e["kind"] for e in events] == ["command_received"]
        assert cmd.name in ("stop", "arm", "start", "recover") and lis.queued == 1
        encode_json(events[0])


class _NullSession:
    """Just enough of a zenoh.Session for CommandListener.__init__."""

    def declare_subscriber(self, _key: str, _cb: object) -> "_NullSession":
        return self

    def undeclare(self) -> None:
        pass


def test_fuzzed_puts_over_zenoh_leave_the_listener_working(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    rig, remote = pair
    events: list[dict[str, object]] = []
    got = threading.Event()
    rnd = np.random.default_rng(7)
    with CommandListener(rig, "fz", enabled=True, publish_event=events.append) as lis:
        assert _wait(lambda: send_command(remote, "fz", "arm", match_timeout=0.5, outcome_timeout=0).matched)
        for i in range(300):
            n = int(rnd.integers(0, 6000))
            payload = bytes(rnd.integers(0, 256, size=n, dtype=np.uint8)) if i % 3 else b"[" * n
            # BLOCK: under load the default congestion control may drop puts; we want them all to arrive
            remote.put(f"puncture/fz/cmd/{('stop', 'arm', 'x', 'start')[i % 4]}", payload,
                       congestion_control=zenoh.CongestionControl.BLOCK)
        send_command(remote, "fz", "stop", request_id="last")

        def seen() -> bool:
            return any(e.get("id") == "last" for e in events)
        got.set() if _wait(seen) else None
        stops = lis.take_stops()
    assert got.is_set() and stops and stops[-1].request_id == "last"
    assert lis.stats["malformed"] >= 100  # most of the 300 arrived and were refused, none raised


# ------------------------------------------------------------------------------ replay
def test_replay_publish_reproduces_records(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    rig, remote = pair
    recs = _records(5_000, first=1_000)  # 0.5 s of data
    events = [{"t_ns": int(recs["t_ns"][2500]), "seq": 3500, "kind": "phase", "detail": {"to": "puncture"}}]
    with TelemetryPublisher(rig, "rp", batch_ms=10.0) as pub, \
            TelemetrySubscriber(remote, "rp", collect=True) as sub:
        _ready(pub, sub)
        now = [0.0]  # the pacing runs on a fake clock: exact, and independent of the host's load

        def sleep(dt: float) -> None:
            now[0] += dt

        summary = publish_records(pub, recs, PHASES, events, speed=5.0, clock=lambda: now[0], sleep=sleep)
        assert sub.wait_for(lambda s: s.samples_received >= len(recs) and bool(s.events()), HANG_S)
        got = sub.records()
        # the last status (sent after the last batch) names the last phase
        assert sub.wait_for(lambda s: (s.status or {}).get("seq") == int(recs["seq"][-1]), HANG_S)
        assert sub.status is not None and sub.status["phase"] == "puncture"
        assert sub.events()[0]["to"] == "puncture"  # the detail is flattened on the wire
    # paced at 5×: 0.4999 s of data took 0.09998 s of the (fake) clock, plus at most one pacing step
    span_s = (int(recs["t_ns"][-1]) - int(recs["t_ns"][0])) * 1e-9 / 5.0
    assert summary["samples"] == 5_000 and summary["events"] == 1
    assert span_s <= summary["wall_s"] <= span_s + 2 * _STEP_S, summary
    assert sub.gaps == []
    assert got.tobytes() == recs.tobytes()


def test_replay_publish_from_mcap_file(tmp_path: Path, pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    writer_mod = pytest.importorskip("puncture_rt.recording.writer")
    pytest.importorskip("puncture_rt.recording.reader")
    rig, remote = pair
    recs = _records(2_000)
    path = tmp_path / "run.mcap"
    with writer_mod.McapRecorder(path, t0_ns=0) as w:
        w.write_samples(recs, PHASES)
    with TelemetrySubscriber(remote, "fromfile", collect=True) as sub:
        # wait for the route (not a fixed sleep: on a loaded machine declarations take longer)
        with TelemetryPublisher(rig, "fromfile") as probe:
            assert _wait(probe.has_subscribers), "subscriber never matched"
        out = replay_publish(path, speed=10.0, rig_name="fromfile", session=rig)
        assert sub.wait_for(lambda s: s.samples_received >= len(recs), HANG_S)
        got = sub.records()
        info = query_info(remote, "fromfile", timeout=0.5)
    assert out["samples"] == 2_000 and out["rig"] == "fromfile"
    # nobody listens on cmd/* here: the command is reported as not delivered
    res = send_command(remote, "fromfile", "stop", match_timeout=0.2)
    assert res.matched is False and res.outcome is Outcome.NO_RIG and "no rig 'fromfile'" in res.message()
    assert got.tobytes() == recs.tobytes()
    assert info is None  # the queryable is gone once the replay has finished


def test_replay_loop_counts_restart_not_gap(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    rig, remote = pair
    recs = _records(500)
    with TelemetryPublisher(rig, "lp") as pub, TelemetrySubscriber(remote, "lp") as sub:
        _ready(pub, sub)
        out = publish_records(pub, recs, PHASES, speed=10.0, loop=True, max_loops=2)
        assert sub.wait_for(lambda s: s.samples_received >= 1000, HANG_S)
        snap = sub.snapshot()
    assert out["passes"] == 2 and snap["restarts"] == 1 and snap["gaps"] == 0


# ------------------------------------------------------------------------------ non-blocking
def test_slow_subscriber_does_not_block_publisher(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    """A subscriber stuck in its callback does not stop the publisher: all 400 batches go out
    while it is stuck (a publisher that blocked could only finish after ``release``)."""
    rig, remote = pair
    release = threading.Event()

    def stuck(kind: str, _rig: str, payload: object) -> None:
        if kind == "samples":
            release.wait(HANG_S)  # a subscriber that cannot keep up, until the test lets it go

    with TelemetryPublisher(rig, "slow", batch_ms=10.0) as pub, \
            TelemetrySubscriber(remote, "slow", on_message=stuck) as sub:
        _ready(pub, sub)
        recs = _records(400 * 1000)

        def publish() -> None:
            for i in range(0, recs.shape[0], 1000):  # 400 batches of 1000 records (~53 MB)
                pub.publish_samples(recs[i:i + 1000], PHASES)
                pub.flush()

        th = threading.Thread(target=publish, daemon=True)
        th.start()
        th.join(HANG_S)
        done = not th.is_alive()
        snap = sub.snapshot()
        release.set()
        th.join(HANG_S)
    assert done, "publishing blocked behind a stuck subscriber"
    assert pub.stats["batches"] == 400
    assert snap["samples"] < recs.shape[0]  # the stuck subscriber lost batches instead


def test_vanished_subscriber_does_not_block_publisher() -> None:
    with loopback_pair() as (rig, remote):
        with TelemetryPublisher(rig, "gone") as pub:
            sub = TelemetrySubscriber(remote, "gone")
            _ready(pub, sub)
            recs = _records(200 * 100)
            for i in range(0, 10_000, 100):
                pub.publish_samples(recs[i:i + 100], PHASES)
                pub.flush()
            sub.close()
            remote.close()  # the subscriber vanishes mid-stream

            def publish() -> None:
                for i in range(10_000, 20_000, 100):
                    pub.publish_samples(recs[i:i + 100], PHASES)
                    pub.flush()
                    pub.publish_status({"state": "running"})

            # no wall-clock bound (a loaded host would break it): the puts must end, without error
            th = threading.Thread(target=publish, daemon=True)
            th.start()
            th.join(HANG_S)
            assert not th.is_alive(), "publishing hung after the subscriber vanished"
        assert pub.stats["batches"] == 200 and pub.stats["put_errors"] == 0


# ------------------------------------------------------------------------------ monitor & docs
def test_monitor_json_and_view(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    import io

    from rich.console import Console

    from puncture_rt.telemetry.monitor import render, run_monitor

    rig, remote = pair
    with TelemetrySubscriber(remote, None, keep_samples=500) as view:
        console = Console(width=100, record=True, file=io.StringIO())
        console.print(render(view, rig=None))
        assert "no rig seen" in console.export_text()
        out = io.StringIO()
        with TelemetryPublisher(rig, "mon", batch_ms=10.0) as pub:
            recs = np.concatenate([_records(300), _records(200, first=400)])
            done = threading.Event()

            def feed() -> None:
                time.sleep(0.3)
                publish_records(pub, recs, PHASES, [{"t_ns": 0, "seq": 0, "kind": "transition",
                                                     "detail": {"to": "running"}}], speed=1.0)
                done.set()

            def lines_now() -> list[dict[str, Any]]:
                return [json.loads(x) for x in out.getvalue().split("\n")[:-1]]  # whole lines only

            def all_seen() -> bool:
                got = lines_now()
                return (sum(x["count"] for x in got if x["type"] == "samples") >= 500
                        and {"status", "event"} <= {x["type"] for x in got})

            stop = threading.Event()

            def feed_then_stop() -> None:
                feed()
                wait_until(all_seen)  # not a fixed duration: a loaded host delivers late, not never
                stop.set()

            th = threading.Thread(target=feed_then_stop)
            th.start()
            snap = run_monitor("mon", session=remote, json_output=True, duration_s=3 * HANG_S, out=out, stop=stop)
            th.join()
        lines = lines_now()
        console = Console(width=100, record=True, file=io.StringIO())
        console.print(render(view, rig=None))
        text = console.export_text()
    assert done.is_set()
    kinds = {x["type"] for x in lines}
    assert {"samples", "status", "event"} <= kinds
    assert sum(x["count"] for x in lines if x["type"] == "samples") == 500
    assert sum(x["lost_before"] for x in lines if x["type"] == "samples") == 100
    assert snap["gaps"] == 1 and snap["lost"] == 100 and snap["rig"] == "mon"
    assert "rig mon" in text and "gaps 1 (lost 100)" in text and "transition" in text


def test_monitor_json_ends_when_its_reader_goes_away(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    # `monitor --json | head -2`: once head exits, the next line cannot be written; the
    # monitor must stop then (not hang until its duration, not die in Zenoh's thread)
    import os

    from puncture_rt.telemetry.monitor import run_monitor

    rig, remote = pair
    r, w = os.pipe()
    os.close(r)
    out = os.fdopen(w, "w")
    stop = threading.Event()
    with TelemetryPublisher(rig, "mon", batch_ms=10.0) as pub:
        def feed() -> None:
            seq = 0
            while not stop.is_set():
                pub.publish_samples(_records(20, first=seq), PHASES)
                seq += 20
                time.sleep(0.01)

        th = threading.Thread(target=feed, daemon=True)
        th.start()
        try:  # a monitor that ignored the closed pipe would return after its duration, without raising
            with pytest.raises(BrokenPipeError):
                run_monitor("mon", session=remote, json_output=True, duration_s=HANG_S, out=out)
        finally:
            stop.set()
            th.join()
    try:
        out.close()
    except BrokenPipeError:
        pass


def test_docs_layout_table_matches_schema() -> None:
    doc = (REPO / "docs" / "telemetry.md").read_text()
    fields = SAMPLE_DTYPE.fields
    assert fields is not None
    for name, typ, ros, _ in FIELDS:
        off = fields[name][1]
        assert f"| {off} | `{name}` | `{typ}` | {ros} |" in doc, name
    assert f"`itemsize` {SAMPLE_DTYPE.itemsize} bytes" in doc


def test_replay_publish_uses_the_recorded_telemetry_rig_name(tmp_path: Path) -> None:
    """`replay publish` publishes under the name the live run used: telemetry.rig_name, else the rig's."""
    from puncture_rt.config.loading import resolve
    from puncture_rt.recording.reader import read_recording
    from puncture_rt.run.clocks.lockstep import simulate
    from puncture_rt.telemetry.replay_publish import rig_name_from_metadata

    named, plain = tmp_path / "named.mcap", tmp_path / "plain.mcap"
    simulate(resolve(None, overrides=["telemetry.rig_name=bench7"]), duration_s=0.05, out_path=named)
    simulate(resolve(None), duration_s=0.05, out_path=plain)
    assert rig_name_from_metadata(read_recording(named).metadata) == "bench7"
    assert rig_name_from_metadata(read_recording(plain).metadata) == "sim"

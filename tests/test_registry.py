"""The local rig registry: a squatter on a free port of the service's range is never connected to."""

from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path

import pytest

from _net import free_port
from puncture_rt.core.errors import ConfigError
from puncture_rt.telemetry import registry as REG
from puncture_rt.telemetry import session as S
from puncture_rt.telemetry.publisher import TelemetryPublisher
from puncture_rt.telemetry.subscriber import TelemetrySubscriber


@pytest.fixture(autouse=True)
def own_registry(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "registry"
    monkeypatch.setenv("PUNCTURE_RT_REGISTRY", str(d))
    return d


def test_listening_inodes_parses_proc_net_tcp() -> None:
    table = (
        "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode\n"
        "   0: 0100007F:1D17 00000000:0000 0A 00000000:00000000 00:00000000 00000000     0        0 4242 1 0\n"
        "   1: 0100007F:1D17 0100007F:9C40 01 00000000:00000000 00:00000000 00000000     0        0 4343 1 0\n"
        "   2: 00000000:1D18 00000000:0000 0A 00000000:00000000 00:00000000 00000000     0        0 4444 1 0\n"
    )
    assert REG.listening_inodes(7447, table) == {4242}      # 127.0.0.1:7447, LISTEN only
    assert REG.listening_inodes(7448, table) == {4444}      # 0.0.0.0:7448
    assert REG.listening_inodes(7449, table) == set()


def test_an_entry_is_trusted_only_while_its_process_holds_the_port(own_registry: Path) -> None:
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        port = srv.getsockname()[1]
        path = REG.register("reg1", zid="abc", endpoints=[f"tcp/127.0.0.1:{port}"])
        assert [e.rig for e in REG.verified()] == ["reg1"]
        # the same file naming a port this process does not hold: not trusted
        REG.register("reg2", zid="abd", endpoints=[f"tcp/127.0.0.1:{free_port()}"])
        # a dead process: not trusted
        dead = own_registry / "reg3.json"
        dead.write_text(json.dumps({"rig": "reg3", "pid": 2 ** 22 + 7, "zid": "x", "start_wall_s": 1.0,
                                    "endpoints": [f"tcp/127.0.0.1:{port}"]}))
        (own_registry / "junk.json").write_text("{not json")
        assert [e.rig for e in REG.verified()] == ["reg1"]
    assert REG.verified() == []  # the socket is closed: the entry no longer holds
    REG.unregister(path)
    assert not path.exists()


def test_a_registry_others_may_write_is_refused(own_registry: Path) -> None:
    own_registry.mkdir(mode=0o700)
    os.chmod(own_registry, 0o777)
    with pytest.raises(ConfigError, match="registry"):
        REG.registry_dir()
    assert REG.verified() == []


def test_squatter_on_a_free_port_cannot_feed_a_local_client(monkeypatch: pytest.MonkeyPatch) -> None:
    """A process (no credentials) listening on the first port of the range publishes fake status for
    rig X; the real rig X takes the next port. A client with no config follows only the real rig."""
    ports = (free_port(), free_port(), free_port())
    monkeypatch.setattr(S, "LOCAL_PORTS", ports)
    squatter, sq_ep = S.open_service()          # takes ports[0], as a squatter would
    rig, rig_ep = S.open_service()              # the real service gets the next free port
    assert sq_ep != rig_ep
    pub = TelemetryPublisher(rig, "victim", endpoints=rig_ep)
    fake = squatter.declare_publisher("puncture/victim/status")
    client = S.open_session(rig="victim", wait_s=10.0)
    try:
        with TelemetrySubscriber(client, "victim") as sub:
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:  # the squatter floods; the rig publishes its status once
                fake.put(json.dumps({"rig": "victim", "state": "fault", "controller": "SPOOFED"}))
                time.sleep(0.02)
            pub.publish_status({"state": "running", "controller": "aretdic"})
            assert sub.wait_for(lambda s: s.status is not None, 10), sub.snapshot()
            time.sleep(0.3)
            for _ in range(20):
                fake.put(json.dumps({"rig": "victim", "state": "fault", "controller": "SPOOFED"}))
            time.sleep(0.3)
            assert sub.status is not None and sub.status["controller"] == "aretdic", sub.status
            assert sub.snapshot()["status_count"] == 1
    finally:
        pub.close()
        fake.undeclare()
        client.close()
        rig.close()
        squatter.close()


def test_a_peer_that_connects_to_the_rig_is_not_relayed_to_its_viewers(monkeypatch: pytest.MonkeyPatch) -> None:
    """The squatter's other way in: connect to the real rig and publish there. A peer does not route
    between its peers, so the viewer never gets it."""
    ports = (free_port(), free_port())
    monkeypatch.setattr(S, "LOCAL_PORTS", ports)
    rig, rig_ep = S.open_service()
    pub = TelemetryPublisher(rig, "victim2", endpoints=rig_ep)
    intruder = S.open_session(overrides=S.loopback_overrides(connect=[int(rig_ep[0].rsplit(":", 1)[1])]))
    fake = intruder.declare_publisher("puncture/victim2/status")
    client = S.open_session(rig="victim2", wait_s=10.0)
    try:
        with TelemetrySubscriber(client, "victim2") as sub:
            pub.publish_status({"state": "running", "controller": "aretdic"})
            assert sub.wait_for(lambda s: s.status is not None, 10), sub.snapshot()
            for _ in range(50):
                fake.put(json.dumps({"rig": "victim2", "state": "fault", "controller": "SPOOFED"}))
                time.sleep(0.01)
            time.sleep(0.5)
            assert sub.status is not None and sub.status["controller"] == "aretdic", sub.status
    finally:
        pub.close()
        fake.undeclare()
        intruder.close()
        client.close()
        rig.close()

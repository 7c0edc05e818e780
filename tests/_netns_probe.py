"""Run inside a fresh network namespace (``unshare --net``): a real ``run`` and what it listens on.

Used by ``tests/test_telemetry.py``; prints one JSON object. The namespace gets loopback and a
veth pair with private addresses (10.213.0.1 and .2), so the host has a second interface
whatever the machine running the tests has, and nothing outside the namespace is touched: it
goes away with this process, even when the test is killed.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

OTHER = "10.213.0.1"


def _sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True)


def _reachable(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(2.0)
        return s.connect_ex((host, port)) == 0


def main(run_file: str, rig_file: str, rig_name: str, out: str, hang_s: float) -> int:
    _sh("ip", "link", "set", "lo", "up")
    _sh("ip", "link", "add", "prt0", "type", "veth", "peer", "name", "prt1")
    _sh("ip", "addr", "add", f"{OTHER}/24", "dev", "prt0")
    _sh("ip", "addr", "add", "10.213.0.2/24", "dev", "prt1")
    _sh("ip", "link", "set", "prt0", "up")
    _sh("ip", "link", "set", "prt1", "up")
    # control: the second interface does carry TCP (a wildcard listener is reached through it)
    with socket.socket() as ctl:
        ctl.bind(("0.0.0.0", 0))
        ctl.listen()
        control = _reachable(OTHER, ctl.getsockname()[1])
    from puncture_rt.telemetry.session import LOCAL_PORTS

    from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES

    port = LOCAL_PORTS[0]  # a fresh namespace: the first fixed port is free
    # watchdogs off: a loaded host misses deadlines, and this run is about where it listens
    sets = [a for s in ("telemetry.enabled=true", *SUPERVISOR_OFF_OVERRIDES) for a in ("--set", s)]
    proc = subprocess.Popen([sys.executable, "-m", "puncture_rt.cli.main", "run", run_file, "--rig", rig_file,
                             "--duration", str(hang_s), "--out", out, "--no-rt", *sets],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    res: dict[str, object] = {"control_reachable": control, "port": port}
    lines: list[str] = []
    running = threading.Event()

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
            if "running at" in line:
                running.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        res["started"] = running.wait(hang_s)  # the service is open (it is opened before the loop)
        # a client with no config (it connects to the fixed loopback ports) sees the loop running: after
        # that, Ctrl-C is the loop's orderly stop (before it, the CLI has not taken SIGINT over yet)
        from puncture_rt.telemetry.session import open_session
        from puncture_rt.telemetry.subscriber import TelemetrySubscriber

        client = open_session()
        try:
            with TelemetrySubscriber(client, rig_name) as sub:
                res["status_seen"] = sub.wait_for(lambda s: (s.status or {}).get("state") == "running", hang_s)
                res["subscriber"] = sub.snapshot()
        finally:
            client.close()
        res["loopback_reachable"] = _reachable("127.0.0.1", port)
        res["other_reachable"] = _reachable(OTHER, port)
        res["still_running"] = proc.poll() is None
    finally:
        if proc.poll() is None:  # Ctrl-C: to the whole process group (loop and I/O process)
            os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=hang_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        reader.join(hang_s)
        res["rc"] = proc.returncode
        res["stderr_tail"] = "".join(lines)[-2000:]
    res["recorded"] = Path(out).is_file()
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4], float(sys.argv[5])))

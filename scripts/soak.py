#!/usr/bin/env python3
"""Session soak: the real service at 10 kHz with viewers attached, watching loss and memory.

Runs ``puncture_rt.service.realtime.run`` (loop, shared-memory ring, I/O process writing
MCAP, Zenoh telemetry) for --minutes on the simulated rig, on a free loopback port, with:

* ``sub-early``: a Zenoh subscriber process (``TelemetrySubscriber``) started before the rig;
* ``sub-late``: one that joins --late-s after the start (inside the rig's 10 s history);
* ``sub-rejoin``: one that leaves at a third of the soak and rejoins at half of it;
* ``monitor``: ``puncture-rt monitor --json`` (its lines counted here);
* ``foxglove``: ``puncture-rt foxglove`` with the official ``@foxglove/ws-protocol`` client
  (tests/js/ws_count.mjs) decoding every sample, if node and tests/js are installed.

Every viewer's loss is counted by both ends: the recording's end (recorded − received) and
the viewer's own count (seq gaps, Zenoh's miss reports); for the Foxglove client also the
bridge's count of what it could not send to that client (its per-client drops). The
resident memory of every process is sampled every --every s over the armed soak (from the
rig's first samples to its "running" status, as ``monitor`` sees them): per process, the
value at warm-up (a fifth of the soak, at least 2 min, at most half), the maximum after
it, and the growth (max − warm-up), MiB. The viewers are stopped by the soak once the run
is over and ``monitor`` has every recorded sample (Ctrl-C for the commands, SIGTERM else).
Prints JSON; ``--docs docs/reliability.md`` also rewrites that file's soak table from it
(``--from-json FILE --docs ...`` does so from a saved JSON, without a new soak).

    nice -n 19 .venv/bin/python scripts/soak.py --minutes 60 --docs docs/reliability.md > soak.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
RIG = "soak"


def _rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _label(pid: int) -> str:
    """A stable name for a child of the soak process: the run's I/O process, or what it runs."""
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return f"child-{pid}"
    if "resource_tracker" in cmd:
        return "resource-tracker"
    if "multiprocessing" in cmd:
        return "io-process"
    return f"child-{Path(cmd.split(' ')[0]).name}-{pid}"


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _zenoh_file(path: Path, *, listen: int | None = None, connect: int | None = None) -> Path:
    cfg: dict[str, Any] = {"mode": "peer", "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
                           "listen": {"endpoints": [f"tcp/127.0.0.1:{listen}"] if listen else []}}
    if connect:
        cfg["connect"] = {"endpoints": [f"tcp/127.0.0.1:{connect}"]}
    path.write_text(json.dumps(cfg))
    return path


class _Intervals:
    """Distinct seqs seen, as merged [start, end) spans: constant memory for an in-order stream."""

    def __init__(self) -> None:
        self.spans: list[list[int]] = []
        self._lock = threading.Lock()

    def add(self, start: int, end: int) -> None:
        with self._lock:
            if self.spans and self.spans[-1][0] <= start <= self.spans[-1][1]:
                self.spans[-1][1] = max(self.spans[-1][1], end)
                return
            self.spans.append([start, end])
            self.spans.sort()
            merged: list[list[int]] = []
            for a, b in self.spans:
                if merged and a <= merged[-1][1]:
                    merged[-1][1] = max(merged[-1][1], b)
                else:
                    merged.append([a, b])
            self.spans = merged

    def total(self) -> int:
        with self._lock:
            return sum(b - a for a, b in self.spans)


# ------------------------------------------------------------------------------ subscriber role
def subscriber(args: argparse.Namespace) -> int:
    """One viewer process: follow the rig until SIGTERM (or --duration s), absent from --leave-at to --rejoin-at."""
    import signal

    from puncture_rt.telemetry.session import open_session
    from puncture_rt.telemetry.subscriber import TelemetrySubscriber

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    t0 = time.monotonic()
    time.sleep(args.join_after)
    session = open_session(args.zenoh_config)
    seen = _Intervals()
    snaps = []

    def count(kind: str, _rig: str, payload: Any) -> None:
        if kind == "samples":
            seen.add(payload.first_seq, payload.first_seq + payload.count)

    try:
        periods = [(args.leave_at, args.rejoin_at)] if args.leave_at is not None else []
        t_end = t0 + args.duration
        sub = TelemetrySubscriber(session, RIG, on_message=count)
        print("ready", file=sys.stderr, flush=True)
        for leave, rejoin in periods:
            stop.wait(max(0.0, t0 + leave - time.monotonic()))
            snaps.append(sub.snapshot())
            sub.close()
            stop.wait(max(0.0, t0 + rejoin - time.monotonic()))
            sub = TelemetrySubscriber(session, RIG, on_message=count)
        # until the soak says the run is over and its last batches had time to arrive (not at the final
        # status: Zenoh does not order the status key against the samples key)
        stop.wait(max(0.0, t_end - time.monotonic()))
        snaps.append(sub.snapshot())
        sub.close()
    finally:
        session.close()
    print(json.dumps({"samples_distinct": seen.total(), "intervals": seen.spans[:20], "snapshots": snaps},
                     default=str))
    return 0


# ------------------------------------------------------------------------------ the soak
def _default_sigint() -> None:
    # a soak started in the background (`soak.py ... &`, nohup) inherits SIGINT ignored, as every
    # asynchronous command of a shell without job control does, and passes that on: its viewers
    # then ignored the Ctrl-C that ends them (the hour's soak ended `monitor` and `foxglove` by
    # SIGTERM after 60 s, and lost the bridge's report)
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _spawn(cmd: list[str], **kw: Any) -> subprocess.Popen[str]:
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint, **kw)


def _me(*a: str) -> list[str]:
    return [sys.executable, str(Path(__file__).resolve()), "--role", "subscriber", *a]


class _Viewers:
    """The viewer processes, the threads that read their output, and the memory sampler."""

    def __init__(self, args: argparse.Namespace, client_cfg: Path, soak_s: float) -> None:
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.rss: list[dict[str, Any]] = []
        self.monitor = {"samples": 0, "lost_before": 0, "lines": 0}
        self.fox_ready = threading.Event()
        self.done = threading.Event()
        #: monotonic (start, end) of the armed soak, from monitor's lines: the memory samples' window
        self.window: tuple[float, float] | None = None
        self._every = args.every
        total = soak_s + 900.0  # a fallback only: the soak stops every viewer itself (stop())
        common = ["--zenoh-config", str(client_cfg)]
        fox_port = _free_port()
        self.procs["sub-early"] = _spawn(_me(*common, "--duration", str(total)))
        self.procs["sub-late"] = _spawn(_me(*common, "--duration", str(total), "--join-after", str(args.late_s)))
        self.procs["sub-rejoin"] = _spawn(_me(*common, "--duration", str(total), "--leave-at", str(soak_s / 3),
                                              "--rejoin-at", str(soak_s / 2)))
        cli = [sys.executable, "-m", "puncture_rt.cli.main"]
        self.procs["monitor"] = _spawn([*cli, "monitor", "--rig", RIG, *common, "--json", "--duration", str(total)])
        self.procs["foxglove"] = _spawn([*cli, "foxglove", "--rig", RIG, *common, "--port", str(fox_port), "--json",
                                         "--duration", str(total)])
        js = REPO / "tests" / "js"
        if (js / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
            # V8 grows its young generation with the message rate (up to 16 MiB a semi-space): held
            # at 1 MiB, the client's RSS growth is what it keeps, not how big V8 lets its nursery get
            self.procs["foxglove-client"] = _spawn(["node", "--max-semi-space-size=1", str(js / "ws_count.mjs"),
                                                    f"ws://127.0.0.1:{fox_port}", str(int(total * 1000))])
            threading.Thread(target=self._read_client_stderr, daemon=True).start()
        threading.Thread(target=self._read_monitor, daemon=True).start()
        threading.Thread(target=self._watch, daemon=True).start()

    def wait_early(self, timeout_s: float) -> None:
        """Wait until sub-early has declared its subscriber (a line "ready" on its stderr), at most ``timeout_s``."""
        stream = self.procs["sub-early"].stderr
        assert stream is not None
        done = threading.Event()

        def read() -> None:
            for line in stream:
                if line.strip() == "ready":
                    done.set()
            done.set()

        threading.Thread(target=read, daemon=True).start()
        done.wait(timeout_s)

    def _read_monitor(self) -> None:
        stream = self.procs["monitor"].stdout
        assert stream is not None
        for line in stream:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            self.monitor["lines"] += 1
            now = time.monotonic()
            # the armed soak, as the rig's own telemetry dates it: from its first samples to "running"
            if self.window is None and msg.get("type") == "samples":
                self.window = (now, now + 1e9)
            elif self.window is not None and msg.get("type") == "status" and msg.get("state") == "running":
                self.window = (self.window[0], min(self.window[1], now))
            if msg.get("type") == "samples":
                self.monitor["samples"] += int(msg["count"])
                self.monitor["lost_before"] += int(msg["lost_before"])

    def _read_client_stderr(self) -> None:
        stream = self.procs["foxglove-client"].stderr
        assert stream is not None
        for line in stream:
            if line.strip() == "subscribed":
                self.fox_ready.set()

    def _watch(self) -> None:
        t0 = time.monotonic()
        while not self.done.wait(self._every):
            if self.window is None or not self.window[0] <= time.monotonic() <= self.window[1]:
                continue  # memory is judged over the armed soak: not the run's start-up, not its end
            pids = {"service": os.getpid(), **{k: p.pid for k, p in self.procs.items()}}
            row = {k: _rss_kib(pid) for k, pid in pids.items()}
            for child in _children(os.getpid()):
                if child not in pids.values():
                    row[_label(child)] = _rss_kib(child)
            self.rss.append({"t_s": round(time.monotonic() - t0, 1), "rss_kib": row})

    def stop(self, n_rec: int, grace_s: float = 5.0) -> None:
        """The run is over: once ``monitor`` has every recorded sample (at most 60 s) and ``grace_s`` more,
        stop each viewer as a user would (Ctrl-C for the CLI commands, SIGTERM for the others)."""
        import signal

        deadline = time.monotonic() + 60.0
        while self.monitor["samples"] < n_rec and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(grace_s)
        for name, p in self.procs.items():
            p.send_signal(signal.SIGINT if name in ("monitor", "foxglove") else signal.SIGTERM)

    def collect(self) -> dict[str, Any]:
        """Wait for every viewer's end; its last JSON line (``monitor``: the counts read here)."""
        results: dict[str, Any] = {}
        for name, p in self.procs.items():
            if name in ("foxglove-client", "sub-early"):
                p.stderr = None  # read by a thread of this class
            hung: dict[str, Any] = {}
            try:
                stdout, stderr = p.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                # it did not end within 60 s of its signal: say so, with its threads' stacks when
                # py-spy is installed, then end it
                hung = {"hung_s": 60, "stack": _stack(p.pid)}
                p.terminate()
                stdout, stderr = p.communicate(timeout=30)
            if name == "monitor":
                results[name] = {**self.monitor, "exit": p.returncode, **hung}
                continue
            results[name] = {**_last_json(stdout), "exit": p.returncode, **hung}
            if len(results[name]) == 1 + len(hung):
                results[name]["stderr"] = (stderr or "")[-500:]
        return results


def _stack(pid: int) -> str | None:
    """``py-spy dump`` of a process (every thread's Python stack), or None without py-spy."""
    import shutil

    exe = shutil.which("py-spy")
    if exe is None:
        return None
    try:
        done = subprocess.run([exe, "dump", "--pid", str(pid)], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"py-spy failed: {exc}"
    return (done.stdout or done.stderr)[-6000:]


def _last_json(text: str) -> dict[str, Any]:
    """The JSON object a viewer printed: the whole output (``foxglove --json`` is indented), or its last line."""
    for candidate in (text, (text.strip().splitlines() or [""])[-1]):
        try:
            obj = json.loads(candidate)
        except ValueError:
            continue
        if isinstance(obj, dict):
            return obj
    return {}


def _run_service(args: argparse.Namespace, service_cfg: Path, out: Path, soak_s: float) -> dict[str, Any]:
    """The real service, armed for the soak (it reads, records and publishes every tick), then 1 s of the scenario."""
    from puncture_rt.config.controller import ControllerName
    from puncture_rt.config.loading import EMBEDDED, LoadedConfig, check_run_on_rig, load_run
    from puncture_rt.config.rig import RigConfig, with_sensor_headroom
    from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
    from puncture_rt.service.realtime import run

    run_cfg = load_run(REPO / "configs" / "paper-cosine.toml",
                       overrides=[*SUPERVISOR_OFF_OVERRIDES, "telemetry.enabled=true", f"telemetry.rig_name={RIG}"])
    rig = with_sensor_headroom(RigConfig())
    check_run_on_rig(run_cfg, rig, run_source="soak")
    cfg = LoadedConfig(run=run_cfg, rig=rig, run_source="configs/paper-cosine.toml + soak overrides",
                       rig_source=EMBEDDED + " with sensor headroom")
    return run(cfg, controller=ControllerName(args.controller), duration_s=1.0, out_path=out, rt=False,
               zenoh_config=str(service_cfg), install_signals=False, arm_s=soak_s).to_dict()


def soak(args: argparse.Namespace) -> dict[str, Any]:
    """Run the soak; its result (see :func:`_summarize`)."""
    from puncture_rt.recording.reader import read_recording

    soak_s = args.minutes * 60.0
    port = _free_port()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        service = _zenoh_file(tmp / "service.json5", listen=port)
        viewers = _Viewers(args, _zenoh_file(tmp / "client.json5", connect=port), soak_s)
        viewers.wait_early(60.0)  # the early viewers are up before the rig
        if "foxglove-client" in viewers.procs:  # a Foxglove client gets only what comes after it subscribed
            viewers.fox_ready.wait(60)
        out = tmp / "soak.mcap"
        summary = _run_service(args, service, out, soak_s)
        load_after = os.getloadavg()
        viewers.done.set()
        n_rec = len(read_recording(out).samples)
        viewers.stop(n_rec)
        results = viewers.collect()
    return _summarize(args, summary, n_rec, results, viewers.rss, load=[load_before[0], load_after[0]])


def _viewer_losses(n_rec: int, results: dict[str, Any], monitor: dict[str, Any]) -> dict[str, Any]:
    """Per viewer: received, missing as the recording's end counts it, and as the viewer (and the bridge) count it."""
    out: dict[str, Any] = {}
    for name in ("sub-early", "sub-late", "sub-rejoin"):
        r = results.get(name, {})
        snaps = r.get("snapshots") or [{}]
        got = r.get("samples_distinct")
        out[name] = {"received": got, "missing_vs_recording": n_rec - got if isinstance(got, int) else None,
                     "own_lost": [s.get("lost") for s in snaps], "zenoh_missed": [s.get("zenoh_missed") for s in snaps]}
    out["monitor"] = {"received": monitor["samples"], "missing_vs_recording": n_rec - monitor["samples"],
                      "own_lost": [monitor["lost_before"]]}
    fc, bridge = results.get("foxglove-client"), results.get("foxglove") or {}
    if fc and fc.get("runs"):
        got = sum(r["count"] for r in fc["runs"])
        clients = bridge.get("clients") or []
        out["foxglove-client"] = {
            "received": got, "missing_vs_recording": n_rec - got, "own_lost": [r["lost"] for r in fc["runs"]],
            "first_seq": fc["runs"][0]["first"], "connects": fc.get("connects"),
            # the sending end: what the bridge could not send to it, and what the bridge itself never got
            "bridge_dropped": [c.get("dropped") for c in clients], "bridge_upstream_lost": bridge.get("upstream_lost")}
    return out


def _rss_table(rss: list[dict[str, Any]], warmup_s: float) -> dict[str, dict[str, float | None]]:
    """Per process: RSS at warm-up (the first sample at or after ``warmup_s``), the max after it, the growth, MiB."""
    names = sorted({k for row in rss for k in row["rss_kib"]})
    t_first = rss[0]["t_s"] if rss else 0.0  # the first sample of the armed soak
    warm = next((i for i, row in enumerate(rss) if row["t_s"] - t_first >= warmup_s), len(rss))
    table: dict[str, dict[str, float | None]] = {}
    for k in names:
        series = [row["rss_kib"][k] for row in rss[warm:] if row["rss_kib"].get(k) is not None]
        if len(series) < 2:
            table[k] = {"warmup_mib": None, "max_after_mib": None, "growth_mib": None}
            continue
        table[k] = {"warmup_mib": round(series[0] / 1024, 2), "max_after_mib": round(max(series) / 1024, 2),
                    "growth_mib": round((max(series) - series[0]) / 1024, 2)}
    return table


def _summarize(args: argparse.Namespace, summary: dict[str, Any], n_rec: int, results: dict[str, Any],
               rss: list[dict[str, Any]], *, load: list[float]) -> dict[str, Any]:
    """The soak's JSON."""
    viewers = _viewer_losses(n_rec, results, results.get("monitor") or {"samples": 0, "lost_before": 0})
    warmup_s = min(max(120.0, args.minutes * 12.0), args.minutes * 30.0)  # a fifth, ≥ 2 min, ≤ half the soak
    memory = _rss_table(rss, warmup_s)
    bridge = results.get("foxglove") or {}
    stayed = {k: v for k, v in viewers.items() if k != "sub-rejoin"}
    return {
        "minutes": args.minutes, "controller": args.controller, "final_state": summary["final_state"],
        "load_1min": {"start": round(load[0], 2), "end": round(load[1], 2)},
        "samples_recorded": n_rec, "ring_drops": summary["ring"]["sample_drops"],
        "telemetry": summary.get("telemetry"), "viewers": viewers,
        "foxglove_bridge": {k: bridge.get(k) for k in ("sample_messages", "upstream_lost", "dropped_samples",
                                                        "backlog", "clients", "drop_episodes", "runs")},
        "rss_warmup_s": warmup_s, "rss_mib": memory,
        "verdict": {
            "no_loss_or_counted": all(v["missing_vs_recording"] == 0 or (
                v["missing_vs_recording"] is not None and sum(x or 0 for x in v["own_lost"]) >= v["missing_vs_recording"])
                for v in stayed.values()),
            "foxglove_drops_counted_by_bridge": ("foxglove-client" not in viewers
                                                 or sum(x or 0 for x in viewers["foxglove-client"]["bridge_dropped"])
                                                 + (bridge.get("upstream_lost") or 0)
                                                 >= viewers["foxglove-client"]["missing_vs_recording"]),
            "rss_growth_below_5_mib": all(m["growth_mib"] is not None and m["growth_mib"] < 5.0 for m in memory.values()),
        },
        "processes": {k: {"exit": v.get("exit"), **({"hung_s": v["hung_s"], "stack": v.get("stack")}
                                                     if "hung_s" in v else {})} for k, v in results.items()},
        "rss_samples": rss if args.keep_rss else rss[-1:],
    }


# ------------------------------------------------------------------------------ the docs table
_BEGIN = "<!-- soak:begin -->"
_END = "<!-- soak:end -->"


def _n(x: Any) -> str:
    return "–" if x is None else f"{x:,}".replace(",", " ") if isinstance(x, int) else str(x)


def docs_section(result: dict[str, Any], command: str) -> str:
    """The soak table of docs/reliability.md, from the soak's JSON (never typed by hand)."""
    import platform

    n_rec = result["samples_recorded"]
    lines = [_BEGIN, "", f"`{command}`: {result['minutes']} min, `{result['controller']}`, load average (1 min) "
             f"{result['load_1min']['start']} at the start, {result['load_1min']['end']} at the end, {os.cpu_count()} CPUs, "
             f"Python {platform.python_version()}, {time.strftime('%Y-%m-%d')}. {_n(n_rec)} samples recorded "
             f"(10 kHz would be {_n(int(result['minutes'] * 600_000))}); ring drops {result['ring_drops']}; "
             f"final state `{result['final_state']}`.", "",
             f"| viewer | samples received of {_n(n_rec)} | missing (recording's count) | its own loss count "
             "| the bridge's count for it |", "|---|---:|---:|---|---|"]
    for name, v in result["viewers"].items():
        bridge = "–"
        if "bridge_dropped" in v:
            bridge = f"dropped {', '.join(_n(x) for x in v['bridge_dropped'])}; never received {_n(v['bridge_upstream_lost'])}"
        lines.append(f"| {name} | {_n(v['received'])} | {_n(v['missing_vs_recording'])} | "
                     f"{', '.join(_n(x) for x in v['own_lost'])} | {bridge} |")
    fb = result.get("foxglove_bridge") or {}
    lines += ["", f"Foxglove bridge: {_n(fb.get('sample_messages'))} samples forwarded, backlog {_n(fb.get('backlog'))} "
              f"messages per client, {_n(fb.get('dropped_samples'))} samples dropped for its clients in "
              f"{len(fb.get('drop_episodes') or [])} episode(s).", "",
              f"Memory from the armed soak's start; warm-up at {result.get('rss_warmup_s')} s:", "",
              "| process | RSS at warm-up, MiB | max after, MiB | growth, MiB |", "|---|---:|---:|---:|"]
    for name, m in result["rss_mib"].items():
        lines.append(f"| {name} | {_n(m['warmup_mib'])} | {_n(m['max_after_mib'])} | {_n(m['growth_mib'])} |")
    v = result["verdict"]
    lines += ["", f"Verdict: every viewer that stayed lost 0 or counted its loss: {v['no_loss_or_counted']}; "
              f"the bridge counted the Foxglove client's loss: {v['foxglove_drops_counted_by_bridge']}; "
              f"every process grew < 5 MiB after warm-up: {v['rss_growth_below_5_mib']}."]
    procs = result.get("processes") or {}
    hung = [k for k, p in procs.items() if p.get("hung_s") or (p.get("exit") == -15 and k in ("monitor", "foxglove"))]
    lines += ["", "Every viewer ended on its signal (Ctrl-C for `monitor` and `foxglove`, SIGTERM else) within 60 s."
              if procs and not hung else
              f"**Did not end within 60 s of Ctrl-C, so ended with SIGTERM:** {', '.join(hung)}"
              + (" (no report from the bridge, so its counts above are missing)." if "foxglove" in hung else ".")
              if hung else "", "", _END]
    return "\n".join(lines)


def write_docs(path: Path, result: dict[str, Any], command: str) -> None:
    """Replace the soak table between the markers of ``path``."""
    from puncture_rt.core.output import write_text

    text = path.read_text(encoding="utf-8")
    a, b = text.index(_BEGIN), text.index(_END) + len(_END)
    write_text(path, text[:a] + docs_section(result, command) + text[b:], force=True)


def main() -> int:
    """Parse the arguments; the soak, or one of its subscriber processes."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--role", choices=["soak", "subscriber"], default="soak")
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--every", type=float, default=10.0, help="memory sampling period, s")
    ap.add_argument("--late-s", type=float, default=8.0, help="when the late viewer joins, s after the start")
    ap.add_argument("--controller", default="artdic")
    ap.add_argument("--keep-rss", action="store_true", help="print every memory sample")
    ap.add_argument("--docs", type=Path, help="also rewrite the soak table of this file (docs/reliability.md)")
    ap.add_argument("--from-json", type=Path, help="with --docs: take the result from this saved JSON, run nothing")
    ap.add_argument("--zenoh-config", type=Path)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--join-after", type=float, default=0.0)
    ap.add_argument("--leave-at", type=float)
    ap.add_argument("--rejoin-at", type=float)
    args = ap.parse_args()
    if args.role == "subscriber":
        return subscriber(args)
    command = " ".join(["scripts/soak.py", *sys.argv[1:]])
    if args.from_json is not None:
        if args.docs is None:
            ap.error("--from-json needs --docs")
        result = json.loads(args.from_json.read_text(encoding="utf-8"))
        command = str(result.get("command", command))
    else:
        result = {"command": command, **soak(args)}
        print(json.dumps(result, indent=2, default=str))
    if args.docs is not None:
        write_docs(args.docs, result, command)
    return 0


if __name__ == "__main__":
    sys.exit(main())

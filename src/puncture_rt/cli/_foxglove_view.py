"""What ``puncture-rt foxglove`` shows: where to connect, the rig found, a status line, drop episodes."""

from __future__ import annotations

from types import TracebackType

from rich.live import Live
from rich.text import Text

from puncture_rt.cli._common import err_console, out_console
from puncture_rt.cli.remote_cmd import waiting_for_rig
from puncture_rt.telemetry.foxglove_bridge import BridgeHooks, BridgeReady, BridgeStatus, BridgeSummary, RigFound
from puncture_rt.telemetry.foxglove_drops import DropEpisode


class BridgeView:
    """The bridge's console: lines on stdout (none with ``--json``), drop episodes and a live status on stderr.

    Parameters
    ----------
    rig
        The ``--rig`` asked for (for the "waiting" line).
    quiet
        ``--json``: stdout carries only the summary; drop episodes are still logged on stderr.
    """

    def __init__(self, rig: str | None, *, quiet: bool) -> None:
        self._rig = rig
        self._quiet = quiet
        self._url = ""
        # a live line only on a terminal; a pipe or a log gets the episode lines alone
        self._live: Live | None = (Live(Text(""), console=err_console, transient=True, auto_refresh=False)
                                   if err_console.is_terminal and not quiet else None)

    def __enter__(self) -> BridgeView:
        if self._live is not None:
            self._live.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._live is not None:
            self._live.stop()

    def hooks(self) -> BridgeHooks:
        """The callbacks to hand to :func:`~puncture_rt.telemetry.foxglove_bridge.run_foxglove_bridge`."""
        return BridgeHooks(on_ready=self.ready, on_rig=self.found, on_wait=lambda: waiting_for_rig(self._rig),
                           on_status=self.status, on_episode=self.episode)

    def ready(self, where: BridgeReady) -> None:
        """Clients can connect: the URL, what is published, the backlog."""
        self._url = f"ws://{where.host}:{where.port}"
        if self._quiet:
            return
        rate = f"{where.rate_hz:.0f} Hz" if where.rate_hz else "10000 Hz assumed: the rig has not said its rate"
        out_console.print(f"Foxglove: open a Foxglove WebSocket connection to {self._url} "
                          "(layout: docs/foxglove-layout.json); Ctrl-C stops", soft_wrap=True)
        out_console.print("publishing /puncture/sample (puncture_rt/msg/Sample, cdr, one per sample), "
                          "/puncture/status (puncture_rt/Status, json), /puncture/event (puncture_rt/msg/Event, cdr), "
                          "/puncture/bridge (puncture_rt/BridgeStatus, json, 1 Hz: each client's drops); "
                          f"backlog {where.backlog} messages per client ({rate})", soft_wrap=True)

    def found(self, rig: RigFound) -> None:
        """The first message of the rig arrived."""
        if not self._quiet:
            at = f" at {rig.rate_hz:.0f} Hz" if rig.rate_hz else ""
            out_console.print(f"found rig {rig.rig}{at}: forwarding", soft_wrap=True)

    def status(self, st: BridgeStatus) -> None:
        """The status line (a terminal only)."""
        if self._live is None:
            return
        clients = ", ".join(f"#{c.client} {c.dropped} dropped{' (dropping)' if c.dropping else ''}"
                            for c in st.clients if c.connected) or "none"
        line = (f"{self._url} · rig {st.rig or '(none yet)'} · up {st.uptime_s:.0f} s · "
                f"{st.sample_messages} samples forwarded · clients: {clients}")
        self._live.update(Text(line, overflow="ellipsis", no_wrap=True), refresh=True)

    def episode(self, ep: DropEpisode) -> None:
        """One drop episode, logged once when it ends."""
        err_console.print(f"[yellow]Foxglove client {ep.client}: {ep.dropped} samples dropped "
                          f"from {ep.start_s:.1f} s to {ep.end_s:.1f} s after start "
                          "(it read slower than the rig publishes)[/]", soft_wrap=True)

    def print_summary(self, summary: BridgeSummary) -> None:
        """The end: forwarded counts, then each client's delivered and dropped samples."""
        out_console.print(f"forwarded {summary.sample_messages} samples, {summary.other_messages} status/events "
                          f"over {summary.runs} run(s); {summary.upstream_lost} samples never received from the rig")
        for c in summary.clients:
            got = c["delivered"].get("/puncture/sample", 0)
            out_console.print(f"client {c['client']}: {got} samples delivered, {c['dropped']} dropped")

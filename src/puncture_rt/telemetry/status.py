"""The status payload (``puncture/<rig>/status``): what a remote operator needs at a glance.

:class:`LiveStatus` is fed every sample block and event that passes through the I/O
process of ``run`` (or ``replay publish``) and builds the status dict that
:meth:`~puncture_rt.telemetry.publisher.TelemetryPublisher.publish_status` sends. Its
JSON Schema is :data:`puncture_rt.telemetry.schemas.STATUS_SCHEMA` (docs/schemas/).

Missed deadlines are counted from the samples themselves: a tick's deadline is
``t_ns - lateness_ns`` (a whole number of periods since start), so two consecutive ticks
whose deadlines are ``m + 1`` periods apart mean ``m`` deadlines were skipped (and a
first tick ``k`` periods after the start means ``k - seq`` skipped before it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

import numpy as np

from puncture_rt.core.lifecycle import STATE_NAMES as STATE_NAMES  # re-exported for telemetry.schemas
from puncture_rt.core.lifecycle import state_name as state_name
from puncture_rt.core.sample import SAMPLE_DTYPE

#: Lifecycle state names, indexed by the samples' ``state`` value (puncture_rt.core.lifecycle.State).
_RUNNING: Final = 2
#: queued records that force a fold even when no status is built
_FOLD_AT: Final = 8192


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


class LiveStatus:
    """Accumulates what the status reports, in constant memory.

    Parameters
    ----------
    phase_names
        Names indexed by the samples' ``phase``.
    controller
        Controller name (``"aretdic"``, ...), or None when unknown.
    rate_hz
        Loop rate, Hz (None: missed deadlines are not counted).
    source
        ``"run"`` or ``"replay"``.
    """

    def __init__(self, phase_names: Sequence[str], *, controller: str | None, rate_hz: float | None,
                 source: str = "run") -> None:
        self.phase_names = list(phase_names)
        self.controller = controller
        self.rate_hz = rate_hz
        self.source = source
        self._period_ns = int(round(1e9 / rate_hz)) if rate_hz else 0
        self.samples = 0
        self.missed = 0
        self._last: np.void | None = None
        self._pending: list[np.ndarray] = []
        self._pending_n = 0
        self._last_deadline: int | None = None
        self._last_seq: int | None = None
        self._late_max_ns = 0
        self._ef2 = 0.0
        self._ex2 = 0.0
        self._n_running = 0
        self.fault: dict[str, Any] | None = None
        self._transition: tuple[int, str] | None = None  # (seq, state it went to)

    def add(self, block: np.ndarray) -> None:
        """Take a block of SAMPLE_DTYPE records (in seq order; not modified afterwards).

        Blocks are only queued here (the I/O process calls this ~500 times a second) and
        folded into the counts once per status, in one pass of vector operations.
        """
        n = int(block.shape[0])
        if n == 0:
            return
        self.samples += n
        self._pending.append(block)
        self._pending_n += n
        if self._pending_n >= _FOLD_AT:
            self._fold()

    def _fold(self) -> None:
        if not self._pending:
            return
        # joined as bytes: np.concatenate promotes structured dtypes field by field, 100× slower
        block = (self._pending[0] if len(self._pending) == 1 else
                 np.frombuffer(b"".join(b.tobytes() for b in self._pending), dtype=SAMPLE_DTYPE))
        self._pending, self._pending_n = [], 0
        last = block[-1]
        self._last = last
        late = block["lateness_ns"]
        self._late_max_ns = max(self._late_max_ns, int(late.max()))
        if self._period_ns:
            # the loop's deadlines are whole periods, so the missed count telescopes:
            # deadlines spanned minus ticks executed, from the previous fold's last tick
            d_last, s_last = int(last["t_ns"]) - int(late[-1]), int(last["seq"])
            if self._last_deadline is None or self._last_seq is None:
                # a virtual tick -1 at deadline -1 period: deadlines skipped before tick 0 count too
                d_prev, s_prev = -self._period_ns, -1
            else:
                d_prev, s_prev = self._last_deadline, self._last_seq
            self.missed += max(0, round((d_last - d_prev) / self._period_ns) - (s_last - s_prev))
            self._last_deadline, self._last_seq = d_last, s_last
        run = block[block["state"] == _RUNNING]
        if run.shape[0]:
            ef = run["f_un"] - run["f_ref_un"]
            ex = run["x_um"] - run["x_ref_um"]
            ok = np.isfinite(ef) & np.isfinite(ex)
            self._ef2 += float(np.sum(ef[ok] ** 2))
            self._ex2 += float(np.sum(ex[ok] ** 2))
            self._n_running += int(np.count_nonzero(ok))

    def reset(self) -> None:
        """Forget the counts (a replay starting its next pass)."""
        self.__init__(self.phase_names, controller=self.controller, rate_hz=self.rate_hz,  # type: ignore[misc]
                      source=self.source)

    def event(self, ev: dict[str, Any]) -> bool:
        """Take an event (``kind``, ``t_ns``, ``seq``, ``detail``); True when a status should go out now.

        A fault is kept for every later status, and a fault or a lifecycle transition asks
        for an immediate status so that a remote operator sees it at once.
        """
        kind = ev.get("kind")
        raw = ev.get("detail")
        detail: dict[str, Any] = raw if isinstance(raw, dict) else {}
        if kind == "fault":
            self.fault = {"check": str(detail.get("check", detail.get("fault", "unknown"))),
                          "value": detail.get("value"), "limit": detail.get("limit"),
                          "seq": ev.get("seq"), "t_ns": ev.get("t_ns")}
            return True
        if kind == "transition":
            to = detail.get("to")
            if isinstance(to, str):
                self._transition = (int(ev.get("seq") or 0), to)
            return True
        return False

    def build(self, *, state: int | str | None = None, drops_ring: int = 0, telemetry_put_errors: int = 0,
              final: bool = False) -> dict[str, Any]:
        """The status dict (see docs/telemetry.md and docs/schemas/status.schema.json).

        Parameters
        ----------
        state
            Lifecycle state (value or name) from the loop; default: the last sample's, or
            the last transition seen.
        drops_ring
            Records the loop could not put in the full ring.
        telemetry_put_errors
            Zenoh puts that failed.
        final
            True for the terminal status, sent once when the run has ended.
        """
        self._fold()
        last = self._last
        if isinstance(state, int):
            st = state_name(state)
        elif isinstance(state, str):
            st = state
        elif self._transition is not None and (last is None or self._transition[0] >= int(last["seq"])):
            st = self._transition[1]  # newer than the last sample
        else:
            st = state_name(int(last["state"])) if last is not None else "configured"
        out: dict[str, Any] = {
            "source": self.source, "state": st, "controller": self.controller,
            "phase": None, "phase_index": None, "seq": None, "t_s": None, "samples": self.samples,
            "force": None, "position": None, "u_v": None,
        }
        if last is not None:
            ph = int(last["phase"])
            f, fr, x, xr = (float(last[k]) for k in ("f_un", "f_ref_un", "x_um", "x_ref_um"))
            out.update({
                "phase": self.phase_names[ph] if ph < len(self.phase_names) else f"phase{ph}",
                "phase_index": ph, "seq": int(last["seq"]), "t_s": _num(float(last["t_s"])),
                "force": {"f_un": _num(f), "f_ref_un": _num(fr), "error_un": _num(f - fr)},
                "position": {"x_um": _num(x), "x_ref_um": _num(xr), "error_um": _num(x - xr)},
                "u_v": _num(float(last["u_v"])),
            })
        n = self._n_running
        out["rmse"] = {"force_un": math.sqrt(self._ef2 / n) if n else None,
                       "position_um": math.sqrt(self._ex2 / n) if n else None, "samples": n}
        out["loop"] = {"rate_hz": self.rate_hz, "missed_deadlines": self.missed if self._period_ns else None,
                       "lateness_max_us": self._late_max_ns / 1e3}
        out["drops"] = {"ring": int(drops_ring), "telemetry_put_errors": int(telemetry_put_errors)}
        out["fault"] = self.fault
        out["final"] = bool(final)
        return out

"""A fault: why the supervisor stopped the run; its codes, check names and the line a person reads."""

from __future__ import annotations

import math
from dataclasses import dataclass


# --- fault codes ---------------------------------------------------------------------------
FAULT_NONE = 0
FAULT_MISSED_DEADLINES = 1
FAULT_SUCCESS_RATE = 2
FAULT_COMMAND_NONFINITE = 3
FAULT_HAL_READ_ERROR = 4
FAULT_FORCE_NAN = 5
FAULT_POSITION_NAN = 6
FAULT_POSITION_INVALID = 7
FAULT_FORCE_OUT_OF_RANGE = 8
FAULT_FORCE_LIMIT = 9
FAULT_POSITION_ENVELOPE = 10
FAULT_FORCE_STUCK = 11
FAULT_POSITION_STUCK = 12
#: not raised by these kernels: the loop body trips it on a failed HAL write
FAULT_HAL_WRITE_ERROR = 13
#: session checks (supervisor_observe), reported by the next supervisor_check_inputs
FAULT_SATURATION = 14
FAULT_CHATTER = 15
FAULT_FORCE_ERROR_ENVELOPE = 16
FAULT_K_HAT_BOUND = 17
#: The check name (:attr:`Fault.check`) by fault code.
FAULT_CHECKS: tuple[str, ...] = (
    "", "watchdog_missed_deadlines", "watchdog_success_rate", "command_nonfinite", "hal_read_error",
    "force_nan", "position_nan", "position_invalid", "force_out_of_range", "force_limit",
    "position_envelope", "force_stuck", "position_stuck", "hal_write_error",
    "saturation", "chatter", "force_error_envelope", "k_hat_bound",
)


@dataclass(frozen=True, slots=True)
class Fault:
    """Why the supervisor stopped the run."""

    check: str
    value: float
    limit: float
    t_ns: int
    seq: int

    def line(self) -> str:
        """One line a person reads: ``FAULT force_limit: 1734.7 µN > 1500 µN at t = 6.0005 s (seq 60005)``."""
        return fault_line(self.check, self.value, self.limit, self.t_ns, self.seq)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form (NaN becomes the string "nan")."""
        return {
            "check": self.check,
            "value": self.value if math.isfinite(self.value) else str(self.value),
            "limit": self.limit,
            "t_ns": self.t_ns,
            "seq": self.seq,
        }


#: per check: (unit of value and limit, how the value compares with the limit when it trips);
#: a unit of "" prints the bare number, a comparison of "" prints the value alone
_CHECK_UNITS: dict[str, tuple[str, str]] = {
    "watchdog_missed_deadlines": ("ticks", "≥"), "watchdog_success_rate": ("", "<"),
    "command_nonfinite": ("V", ""), "hal_read_error": ("", ""), "force_nan": ("µN", ""), "position_nan": ("µm", ""),
    "position_invalid": ("µm", ""), "force_out_of_range": ("µN", ""), "force_limit": ("µN", ">"),
    "position_envelope": ("µm", "outside"), "force_stuck": ("samples", "≥"), "position_stuck": ("samples", "≥"),
    "hal_write_error": ("", ""), "saturation": ("", ">"), "chatter": ("V", ">"), "force_error_envelope": ("µN", ">"),
    "k_hat_bound": ("µm/s²", ">"),
}


def fault_line(check: str, value: float | str, limit: float, t_ns: int, seq: int) -> str:
    """``FAULT <check>: <value> <unit> > <limit> <unit> at t = <s> s (seq <n>)``, the unit per check.

    ``value`` may be the string "nan" (a fault report's JSON form). Values print with 5
    significant digits; the time in s with 0.1 ms resolution (one tick at 10 kHz).
    """
    unit, cmp = _CHECK_UNITS.get(check, ("", ">"))
    u = f" {unit}" if unit else ""

    def num(v: float | str) -> str:
        return str(v) if isinstance(v, str) else f"{v:.5g}"

    if check == "position_envelope":
        what = f"{num(value)}{u} outside the envelope at {num(limit)}{u}"
    elif cmp:
        what = f"{num(value)}{u} {cmp} {num(limit)}{u}"
    else:
        what = f"{num(value)}{u}"
    return f"FAULT {check}: {what} at t = {t_ns * 1e-9:.4f} s (seq {seq})"


def blackbox_range(seq: int, samples: int) -> dict[str, int]:
    """The seq range of the last ``samples`` samples up to the fault at ``seq`` (the black box)."""
    return {"first_seq": max(0, seq - samples), "last_seq": seq, "samples": min(seq, samples) + 1}

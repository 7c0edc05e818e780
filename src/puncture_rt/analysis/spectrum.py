"""Spectral measures of a recorded signal: the chattering of the command."""

from __future__ import annotations

import numpy as np

#: Above this frequency the command's content is counted as chattering, Hz. The references
#: are below 10 Hz and the stage's first resonance near 100–160 Hz, so 500 Hz holds only
#: noise and switching (docs/tuning.md).
CHATTER_HZ: float = 500.0


def band_rms(x: np.ndarray, dt_s: float, *, above_hz: float = CHATTER_HZ) -> float:
    """rms of the part of ``x`` above ``above_hz``, in the unit of ``x``.

    Parseval on the one-sided spectrum of ``x − mean(x)``: no window, so a record of a
    few seconds resolves 1/T Hz and the leakage of the low-frequency content is small.
    """
    n = len(x)
    if n < 4:
        return 0.0
    dx = np.asarray(x, dtype=float) - float(np.mean(x))
    spec = np.fft.rfft(dx) / n
    freq = np.fft.rfftfreq(n, dt_s)
    hi = freq > above_hz
    return float(np.sqrt(2.0 * np.sum(np.abs(spec[hi]) ** 2))) if hi.any() else 0.0

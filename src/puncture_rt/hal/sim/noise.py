"""The simulated DAQ's sensor noise: blocks of numpy normals drawn ahead, in the loop's slack.

The noise stays numpy's: :attr:`NoiseScheduler.noise_f` and :attr:`NoiseScheduler.noise_x`
hold the current block of ``NOISE_BLOCK`` pre-drawn normals × the sensors' rms. A second
pair holds the next block, drawn ahead from the same Generator in the same order (force
block, then position block, block after block), in pieces of ``NOISE_PIECE`` normals, by
:meth:`NoiseScheduler.idle`, which the fixed-rate loop calls in its slack. When a read
would run past the block, :meth:`NoiseScheduler.refill` draws whatever of the next block
is still missing (all of it in lockstep, where there is no slack) and swaps the pairs: so
the stream, and every sample, is the same however the drawing was split.
"""

from __future__ import annotations

import time

import numpy as np

from puncture_rt.core.compile import jit
from puncture_rt.core.compile.jit import FloatBuf

__all__ = ["NOISE_BLOCK", "NOISE_I", "NOISE_PIECE", "NoiseScheduler"]

#: Standard normals drawn per block and channel.
NOISE_BLOCK: int = 4096
#: Normals drawn per piece of the next block in :meth:`NoiseScheduler.idle` (a few µs; divides NOISE_BLOCK).
NOISE_PIECE: int = 128
#: where the DAQ's state (hal.sim.daq ``D_*``) holds the next unused entry of the current block
NOISE_I = 5
# normals of one block, both channels (force first): how far the next block is drawn runs 0.._BLOCK2
_BLOCK2 = 2 * NOISE_BLOCK
# first guess of a piece's cost, ns, until one is measured (NoiseScheduler.idle)
_PIECE_NS0 = 20_000


def _normals(rng: np.random.Generator, buf: FloatBuf, a: int, b: int, scale: float) -> None:
    """``buf[a:b]`` ← the Generator's next ``b − a`` standard normals × ``scale``, in place (an array:
    no temporary; the interpreted path's list: via one array of the piece)."""
    if isinstance(buf, list):
        buf[a:b] = (rng.standard_normal(b - a) * scale).tolist()
    else:
        v = buf[a:b]
        rng.standard_normal(out=v)
        v *= scale


class NoiseScheduler:
    """The two pairs of noise blocks of one simulated DAQ, and when each is drawn.

    Parameters
    ----------
    seed
        Seed of the Generator.
    force_rms, position_rms
        The sensors' noise, µN and µm rms.
    state
        The DAQ's state container: the read's index into the current block is at ``NOISE_I``.

    Attributes
    ----------
    noise_f, noise_x
        The current block, µN and µm (``NOISE_BLOCK`` each); they change places with the
        spare pair (:attr:`pairs`) at every :meth:`refill`.
    refills, refills_waited
        Blocks switched to since :meth:`reset`, and how many of them :meth:`refill` still
        had to draw some of (the rest came from :meth:`idle`).
    """

    def __init__(self, seed: int, force_rms: float, position_rms: float, state: FloatBuf) -> None:
        self.seed = int(seed)
        self._nf = float(force_rms)
        self._nx = float(position_rms)
        self._state = state
        self.noise_f: FloatBuf = jit.zeros(NOISE_BLOCK)
        self.noise_x: FloatBuf = jit.zeros(NOISE_BLOCK)
        self._next_f: FloatBuf = jit.zeros(NOISE_BLOCK)   # the next block, drawn ahead (idle)
        self._next_x: FloatBuf = jit.zeros(NOISE_BLOCK)
        self._drawn = 0                 # normals of the next block drawn so far, 0.._BLOCK2 (force first)
        self._piece_ns = _PIECE_NS0     # a piece's cost, ns (decaying maximum of the measured ones)
        self.refills = 0
        self.refills_waited = 0
        self._rng = np.random.default_rng(self.seed)

    def reset(self) -> None:
        """The stream restarted from the seed: block 0 current, the next not drawn yet."""
        self._rng = np.random.default_rng(self.seed)
        self._drawn = 0
        self._draw(self.noise_f, self.noise_x, _BLOCK2)  # block 0, in place: the current pair stays current
        self._drawn = 0
        self._state[NOISE_I] = 0.0
        self.refills = 0
        self.refills_waited = 0

    def _draw(self, f: FloatBuf, x: FloatBuf, n: int) -> None:
        """Draw the next ``n`` normals of a block into the pair (``f``, ``x``), from where it stands.

        A block is the Generator's next ``NOISE_BLOCK`` normals × the force rms into ``f``,
        then its next ``NOISE_BLOCK`` × the position rms into ``x`` (the order of every run
        so far); ``self._drawn`` says how far the block is drawn. numpy's Generator gives
        the same values drawn in pieces as in one call, so any split gives the same stream.
        """
        i = self._drawn
        end = min(i + n, _BLOCK2)
        while i < end:
            if i < NOISE_BLOCK:
                j = min(end, NOISE_BLOCK)
                _normals(self._rng, f, i, j, self._nf)
            else:
                j = end
                _normals(self._rng, x, i - NOISE_BLOCK, j - NOISE_BLOCK, self._nx)
            i = j
        self._drawn = end

    def idle(self, until_ns: int) -> None:
        """Draw the next block ahead, a piece (``NOISE_PIECE`` normals) at a time, while one fits.

        A piece is started only when ``time.monotonic_ns()`` plus twice the cost of a piece
        (the largest measured lately; twice, for the tail: there are 4096 ticks to draw the
        block in, so a piece can wait for ample slack; the estimate decays by 1/16 at every
        call, so one piece slowed by a host stall does not stop the drawing for good) is
        still before ``until_ns``. Draws into the spare pair only; no I/O, no buffer allocated.

        Parameters
        ----------
        until_ns
            Return by this ``time.monotonic_ns()`` time, ns (the loop's next deadline).
        """
        if self._drawn >= _BLOCK2:
            return
        mono = time.monotonic_ns
        est = self._piece_ns
        est -= est >> 4
        t = mono()
        while t + 2 * est <= until_ns and self._drawn < _BLOCK2:
            self._draw(self._next_f, self._next_x, NOISE_PIECE)
            t2 = mono()
            if t2 - t > est:
                est = t2 - t
            t = t2
        self._piece_ns = est

    def refill(self) -> None:
        """Make the next block current: draw what :meth:`idle` has not drawn of it, then swap the pairs.

        The swap moves :attr:`noise_f` and :attr:`noise_x` to the other pair (O(1)); a
        caller that holds their offsets (the tick's table) points them anew.
        """
        if self._drawn < _BLOCK2:  # no slack, or not enough of it (lockstep: always): draw the rest now
            self.refills_waited += 1
            self._draw(self._next_f, self._next_x, _BLOCK2)
        self.noise_f, self._next_f = self._next_f, self.noise_f
        self.noise_x, self._next_x = self._next_x, self.noise_x
        self._drawn = 0
        self.refills += 1
        self._state[NOISE_I] = 0.0

    @property
    def used_up(self) -> bool:
        """The read has used the whole current block."""
        return bool(self._state[NOISE_I] >= NOISE_BLOCK)

    @property
    def next_block_ready(self) -> bool:
        """The current block is used up and the next one is drawn: :meth:`refill` is only the swap."""
        return self._drawn >= _BLOCK2 and self._state[NOISE_I] >= NOISE_BLOCK

    @property
    def current(self) -> tuple[FloatBuf, FloatBuf]:
        """The block in use: (force, position)."""
        return self.noise_f, self.noise_x

    @property
    def pairs(self) -> tuple[FloatBuf, FloatBuf, FloatBuf, FloatBuf]:
        """Both pairs of noise containers: the current (force, position), then the spare pair."""
        return self.noise_f, self.noise_x, self._next_f, self._next_x

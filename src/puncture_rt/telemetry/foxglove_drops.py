"""Per-client drop episodes of the Foxglove bridge: what each client was not sent, and when.

An *episode* is a stretch of drops for one client: it opens at the first drop seen after a
quiet time and closes once no drop has been seen for ``quiet_s`` (or the client leaves, or
the bridge stops). The bridge logs each episode once, when it closes, with its count and
span; while it is open the status (``/puncture/bridge`` and the status line) says the
client is dropping.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol


class _Tally(Protocol):
    client_id: int
    connected: bool

    @property
    def dropped(self) -> int: ...

    @property
    def delivered(self) -> dict[str, int]: ...


@dataclass(frozen=True)
class DropEpisode:
    """One closed episode of drops for one client.

    Attributes
    ----------
    client
        Client number (1, 2, ... in connection order).
    dropped
        Samples not sent to it during the episode.
    start_s, end_s
        Bridge time (s since the bridge started) of the first and the last drop seen.
    """

    client: int
    dropped: int
    start_s: float
    end_s: float

    def as_dict(self) -> dict[str, int | float]:
        """The episode as JSON-ready values (times in s)."""
        return {"client": self.client, "dropped": self.dropped, "start_s": round(self.start_s, 3),
                "end_s": round(self.end_s, 3)}


@dataclass(frozen=True)
class ClientDrops:
    """One client's counts now.

    Attributes
    ----------
    client
        Client number.
    connected
        Whether its connection is open.
    delivered_samples
        ``/puncture/sample`` messages handed to its socket.
    dropped
        Samples not sent to it, in all.
    episodes
        Drop episodes so far (the open one included).
    dropping
        An episode is open.
    """

    client: int
    connected: bool
    delivered_samples: int
    dropped: int
    episodes: int
    dropping: bool

    def as_dict(self) -> dict[str, int | bool]:
        """The counts as JSON-ready values."""
        return {"client": self.client, "connected": self.connected, "delivered_samples": self.delivered_samples,
                "dropped": self.dropped, "episodes": self.episodes, "dropping": self.dropping}


@dataclass
class _Open:
    base: int       # the client's drop count before the episode
    start_s: float
    last_s: float
    last_count: int


class DropEpisodes:
    """Follows each client's drop count and cuts it into episodes.

    Parameters
    ----------
    quiet_s
        An episode closes after this long without a new drop, s.
    """

    def __init__(self, quiet_s: float = 2.0) -> None:
        self.quiet_s = float(quiet_s)
        self._open: dict[int, _Open] = {}
        self._seen: dict[int, int] = {}
        self._episodes: dict[int, int] = {}
        self._now: dict[int, ClientDrops] = {}
        #: every closed episode, in closing order
        self.closed: list[DropEpisode] = []

    def update(self, t_s: float, tallies: Iterable[_Tally]) -> list[DropEpisode]:
        """Read every client's counts at bridge time ``t_s``, s; return the episodes that closed."""
        ended: list[DropEpisode] = []
        for tally in tallies:
            cid, dropped = tally.client_id, tally.dropped
            ep = self._open.get(cid)
            if dropped > self._seen.get(cid, 0):
                if ep is None:
                    self._open[cid] = _Open(self._seen.get(cid, 0), t_s, t_s, dropped)
                    self._episodes[cid] = self._episodes.get(cid, 0) + 1
                else:
                    ep.last_s, ep.last_count = t_s, dropped
            elif ep is not None and (not tally.connected or t_s - ep.last_s >= self.quiet_s):
                ended.append(self._close(cid))
            self._seen[cid] = dropped
            self._now[cid] = ClientDrops(cid, tally.connected, tally.delivered.get("/puncture/sample", 0), dropped,
                                         self._episodes.get(cid, 0), cid in self._open)
        return ended

    def close_all(self) -> list[DropEpisode]:
        """Close every open episode (the bridge stops); return them."""
        return [self._close(cid) for cid in list(self._open)]

    def _close(self, cid: int) -> DropEpisode:
        ep = self._open.pop(cid)
        done = DropEpisode(cid, ep.last_count - ep.base, ep.start_s, ep.last_s)
        self.closed.append(done)
        if cid in self._now:
            n = self._now[cid]
            self._now[cid] = ClientDrops(n.client, n.connected, n.delivered_samples, n.dropped, n.episodes, False)
        return done

    def clients(self) -> tuple[ClientDrops, ...]:
        """Every client's counts as of the last :meth:`update`, in connection order."""
        return tuple(self._now[c] for c in sorted(self._now))

"""Merging the input streams into one time order, as the offline replay sees it.

Each stream (every IMU, the wheels) arrives in its own order; the fusion must
see them all in the order of their keys (IMU stamp; wheel stamp minus the
wheel latency), and at equal keys in the order the streams were named (the
IMUs, first IMU first, then the wheels). The head with the smallest key is
safe to release once every other stream has either a head of its own, has
shown a key ``>=`` it (no earlier item can still come), or has ended.

Live, a stream may stall (a frozen encoder, a broken link), so a head that
has waited ``max_wait_s`` is released anyway; an item arriving after others
it precedes is then applied late (a re-run puts it in its place). The fusion
waits longer than the wheels' latency and publishes ahead of the merger (see
:mod:`.lookahead`), so that in normal running nothing is released early.
With ``max_wait_s=None`` the merger waits until the other streams have
advanced or ended: the exact, deterministic order of the offline replay, for
replays as fast as possible.

``optional`` streams (absolute pose fixes, which may never come) take their
place in the order when they have something, but nobody waits for them.

Time is passed in (``now``, seconds on any monotonic clock): no clock here.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Generic, TypeVar

__all__ = ["TimeMerger"]

T = TypeVar("T")


class TimeMerger(Generic[T]):
    """Named in-order streams released in ``(key, stream order)`` order."""

    def __init__(
        self,
        max_wait_s: float | None,
        streams: Sequence[str] = ("imu", "wheels"),
        optional: Sequence[str] = (),
    ) -> None:
        names = [*streams, *optional]
        if len(set(names)) != len(names):
            raise ValueError(f"stream names must differ: {names}")
        self.max_wait_s = max_wait_s
        self._q: dict[str, deque[tuple[float, float, T]]] = {s: deque() for s in names}
        self.last_key = {s: float("-inf") for s in names}
        self._required = list(streams)
        self._done: set[str] = set()
        self.released_late = 0
        self.reordered = 0

    def push(self, stream: str, key: float, item: T, now: float) -> None:
        """Add ``item`` with ``key`` to ``stream`` (KeyError for an unknown stream).

        An item that overtook others of its stream on the way (UDP-like reordering,
        a busy sender) takes its place among those still waiting here: within the
        wait the stream is put back in order; later than that, the fusion sees it
        out of order and refuses it as stale."""
        q = self._q[stream]
        if q and key < q[-1][0]:
            self.reordered += 1
            k = len(q)
            while k > 0 and q[k - 1][0] > key:
                k -= 1
            q.insert(k, (key, now, item))
        else:
            q.append((key, now, item))
        if key > self.last_key[stream]:
            self.last_key[stream] = key

    def end(self, stream: str) -> None:
        """``stream`` has ended: nobody waits for it any more."""
        if stream in self._q:
            self._done.add(stream)

    def ended(self, stream: str) -> bool:
        return stream in self._done

    def waiting(self, stream: str) -> list[T]:
        """The items of ``stream`` not released yet, in order."""
        return [e[2] for e in self._q[stream]]

    def __len__(self) -> int:
        return sum(len(q) for q in self._q.values())

    def pop(self, now: float) -> list[tuple[str, T]]:
        """Everything that may be released now, in order, as ``(stream, item)``."""
        out: list[tuple[str, T]] = []
        queues, last, done, required = self._q, self.last_key, self._done, self._required
        while True:
            # The smallest head key; at equal keys the stream named first (the queues are
            # in that order). Loops, not lists and generators: this runs per message.
            s: str | None = None
            key = 0.0
            for name, q in queues.items():
                if q and (s is None or q[0][0] < key):
                    s, key = name, q[0][0]
            if s is None:
                break
            blocked = False
            for o in required:
                if o != s and not queues[o] and o not in done and last[o] < key:
                    blocked = True
                    break
            if blocked:
                arrived = queues[s][0][1]
                if self.max_wait_s is None or now - arrived < self.max_wait_s:
                    break
                self.released_late += 1
            out.append((s, queues[s].popleft()[2]))
        return out

    def next_deadline(self) -> float | None:
        """When a waiting head will be released by the timeout (None: no timeout pending)."""
        if self.max_wait_s is None:
            return None
        heads = [q[0][1] for q in self._q.values() if q]
        return min(heads) + self.max_wait_s if heads else None

"""Exact-time and approximate-time synchronizers (the two message_filters policies; ROS-free).

Messages are pushed with ``add(index, msg)``; the stamp comes from ``stamp_of`` (by default the
``header.stamp`` of a ROS message, in integer nanoseconds), and matched tuples go to ``callback``.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Any, Callable, Sequence

import numpy as np


def header_stamp_ns(msg: Any) -> int:
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


class ExactTimeSynchronizer:
    """Emits a tuple when every input has a message with the same stamp; keeps at most ``queue_size`` stamps."""

    def __init__(self, n_inputs: int, queue_size: int, callback: Callable[..., None],
                 stamp_of: Callable[[Any], int] = header_stamp_ns):
        if n_inputs < 2 or queue_size < 1:
            raise ValueError('need at least 2 inputs and queue_size >= 1')
        self.n, self.queue_size, self.callback, self.stamp_of = n_inputs, queue_size, callback, stamp_of
        self._pending: OrderedDict[int, list] = OrderedDict()
        self.dropped = 0

    def add(self, index: int, msg: Any) -> None:
        stamp = self.stamp_of(msg)
        slots = self._pending.setdefault(stamp, [None] * self.n)
        slots[index] = msg
        if all(m is not None for m in slots):
            del self._pending[stamp]
            # Older incomplete stamps can never complete once a newer one did (in-order inputs).
            for old in [s for s in self._pending if s < stamp]:
                del self._pending[old]
                self.dropped += 1
            self.callback(*slots)
            return
        while len(self._pending) > self.queue_size:
            self._pending.popitem(last=False)
            self.dropped += 1


class ApproximateTimeSynchronizer:
    """Matches messages whose stamps lie within ``slop`` seconds of each other.

    Like message_filters' Python policy: when a message arrives, it is paired with the closest-stamped
    message of every other queue; if all lie within ``slop`` of it, the tuple is emitted and those messages
    and everything older are removed. Queues keep at most ``queue_size`` messages each; ``unmatched[i]``
    counts the messages of input i removed without being emitted (so a live input can account for them).
    """

    def __init__(self, n_inputs: int, queue_size: int, slop: float, callback: Callable[..., None],
                 stamp_of: Callable[[Any], int] = header_stamp_ns):
        if n_inputs < 2 or queue_size < 1 or slop < 0:
            raise ValueError('need at least 2 inputs, queue_size >= 1 and slop >= 0')
        self.n, self.queue_size, self.callback, self.stamp_of = n_inputs, queue_size, callback, stamp_of
        self.slop_ns = int(round(slop * 1e9))
        self._queues: list[list[tuple[int, Any]]] = [[] for _ in range(n_inputs)]
        self.unmatched = [0] * n_inputs

    def add(self, index: int, msg: Any) -> None:
        stamp = self.stamp_of(msg)
        q = self._queues[index]
        q.append((stamp, msg))
        q.sort(key=lambda sm: sm[0])
        if len(q) > self.queue_size:
            del q[0]
            self.unmatched[index] += 1
        picks: list[tuple[int, Any] | None] = []
        for j, other in enumerate(self._queues):
            if j == index:
                picks.append((stamp, msg))
                continue
            best = min(other, key=lambda sm: abs(sm[0] - stamp), default=None)
            if best is None or abs(best[0] - stamp) > self.slop_ns:
                return
            picks.append(best)
        stamps = [p[0] for p in picks]
        if max(stamps) - min(stamps) > self.slop_ns:
            return
        for j, (s, pick) in enumerate(picks):
            self.unmatched[j] += sum(sm[0] <= s and sm[1] is not pick for sm in self._queues[j])
            self._queues[j] = [sm for sm in self._queues[j] if sm[0] > s]
        self.callback(*(p[1] for p in picks))


def match_sorted(stamps_a: Sequence[float], stamps_b: Sequence[float], max_dt: float) -> list[tuple[int, int]]:
    """Pairs (i, j) of stamps closer than ``max_dt``, greedily by smallest gap, each index used once
    (the rule of the TUM benchmark's associate.py)."""
    a, b = np.asarray(stamps_a, float), np.asarray(stamps_b, float)
    order_b = np.argsort(b, kind='stable')
    bs = b[order_b]
    lo, hi = np.searchsorted(bs, a - max_dt, 'left'), np.searchsorted(bs, a + max_dt, 'right')
    cand = [(abs(a[i] - bs[k]), i, int(order_b[k])) for i in range(len(a)) for k in range(lo[i], hi[i])
            if abs(a[i] - bs[k]) < max_dt]
    cand.sort()
    used_a, used_b, out = set(), set(), []
    for _, i, j in cand:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            out.append((i, j))
    return sorted(out)

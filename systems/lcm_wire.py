"""One LCM channel as it comes off the wire: every message, in order, stamped when received.

Drake's LcmSubscriberSystem keeps only the latest message and decodes it inside LCM's
callback, so one datagram that does not decode raises out of HandleSubscriptions (and out
of the Simulator), and whatever arrives between two ticks but the last is never seen. The
hardware systems (state watchdog, command guard, decoders, the simulated driver's receiver)
instead own an LcmWire each and, at every tick, take what arrived since their last tick:
each message decoded or None (undecodable: counted, never raised), with its receipt time on
`clock` (a monotonic clock read when the message is handled, docs/hardware.md §Clocks).

The raw bytes wait here, on the object, as Drake's own subscriber keeps its received message
on the object until an update event copies it into the Context: a callback cannot write into
a Context. What a Context has read is its own state (a cursor: the serial number of the next
message), so two Contexts of one system read the same messages independently. Not a
LeafSystem: a helper of the systems that subscribe.
"""
from __future__ import annotations

import collections
import itertools
import logging
import time
import typing

log = logging.getLogger(__name__)

UNDECODABLE_LOG_PERIOD = 1.0  # s: an undecodable message is logged at most this often per channel


class Taken(typing.NamedTuple):
    """What arrived since a cursor: (receipt s, decoded message or None, size in bytes) in the
    order received; the cursor past them; how many were lost (the buffer overflowed)."""

    messages: list
    cursor: int
    dropped: int


class LcmWire:
    """Subscribes to `channel` on `lcm` and buffers its raw messages (at most `capacity`, the
    oldest lost first and counted as dropped by whoever had not read them)."""

    def __init__(self, lcm, channel: str, lcm_type, *, clock: typing.Callable[[], float] = time.monotonic,
                 capacity: int = 4096):
        self.lcm, self.channel, self.lcm_type, self.clock = lcm, channel, lcm_type, clock
        self._buffer: collections.deque = collections.deque(maxlen=int(capacity))  # (serial, receipt, bytes)
        self._next = 0  # the serial number of the next message to arrive
        lcm.Subscribe(channel, self._on_message)

    def _on_message(self, data: bytes) -> None:
        self._buffer.append((self._next, self.clock(), bytes(data)))
        self._next += 1

    def poll(self) -> None:
        """Hands LCM's pending messages (every channel's) to their subscribers."""
        self.lcm.HandleSubscriptions(0)

    def take(self, cursor: int) -> Taken:
        """Everything that arrived at serial `cursor` or later, decoded, in order."""
        self.poll()
        cursor = int(cursor)
        if self._next <= cursor:
            return Taken([], cursor, 0)
        first = self._buffer[0][0]
        dropped = max(first - cursor, 0)
        out = []
        for _, receipt, data in itertools.islice(self._buffer, max(cursor - first, 0), None):
            out.append((receipt, self.decode(data), len(data)))
        return Taken(out, self._next, dropped)

    def decode(self, data: bytes):
        """The message, or None when the bytes are not one (a wrong type, truncated, garbage)."""
        try:
            return self.lcm_type.decode(data)
        except Exception:  # LCM raises ValueError (fingerprint) or struct.error (truncated)
            return None

    def skip(self) -> int:
        """A cursor past everything received so far (a consumer starting now ignores it)."""
        self.poll()
        return self._next

    def log_undecodable(self, where: str, count: float, last_log: float, now: float) -> float:
        """Logs that `count` messages of this channel did not decode, unless a line was logged
        less than UNDECODABLE_LOG_PERIOD before `now`; returns the time of the last line."""
        if now - last_log < UNDECODABLE_LOG_PERIOD:
            return last_log
        log.warning("%s: %s: a message that does not decode as %s was ignored (%d so far)",
                    where, self.channel, self.lcm_type.__name__, int(count))
        return now

"""The last hop to a board, through the air: what the broker sends waits at the access point
while the board's radio sleeps (modem sleep: host_emulator.network, docs/WIFI.md) and
reaches the board at its next wake, everything held so far at once, in order. Both socket
back ends (bus_stream.py, tcp.py) pass the bytes they receive for a board through its Air.
"""

from collections import deque


class Air:
    """`radio`: the board's station (its `downlink_wake_us(t)`)."""

    __slots__ = ("radio", "chunks")

    def __init__(self, radio):
        self.radio = radio
        self.chunks = deque()  # [due_us, bytearray], due in order (TCP keeps order)

    def send(self, data, now_us):
        """`data` reaches the AP at now_us; returns what reaches the board at once (the
        rest is held)."""
        due = self.radio.downlink_wake_us(now_us)
        chunks = self.chunks
        if chunks:
            last = chunks[-1]
            if due <= last[0]:
                last[1] += data  # behind what is held: no earlier than it
                return b""
        elif due <= now_us:
            return data
        chunks.append([due, bytearray(data)])
        return b""

    def arrived(self, now_us):
        """What has reached the board by now_us (empty if nothing)."""
        chunks = self.chunks
        out = bytearray()
        while chunks and chunks[0][0] <= now_us:
            out += chunks.popleft()[1]
        return out

    def next_us(self):
        """When the next held bytes reach the board, or None."""
        return self.chunks[0][0] if self.chunks else None

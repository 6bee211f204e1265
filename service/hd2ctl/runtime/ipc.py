"""The datagrams between the control process and the API process (docs/architecture.md).

One AF_UNIX datagram socket pair; every datagram is one message of the message set
(hd2ctl/messages/control.py), JSON through its codec (messages/wire.py), tagged by ``type``:

control -> API
    ``ready``     once, when the loop runs, with the name of the telemetry ring: every
                  tick's frame goes through that shared memory (messages/ring.py), not here
    ``snapshot``  10 Hz: status, link, loop, gains, reference and the last 100 events
    ``applied``   the answer to an applied request: the part it changed, the count of
                  applied requests, the events after the request's ``events_after``
    ``rejected``  the answer to a request not applied: ``refused`` (409), ``invalid`` (422)
                  or ``failed`` (500), with the error's text
API -> control
    ``request``   one request (tagged by ``kind``) with the newest event seq the API has
    ``teleop``    a driver's command for the dead-man (runtime/teleop.py), no reply
    ``shutdown``  stop: zero volts, close the link, finish the recording

The control side sends without blocking: when the API process falls behind and the socket's
buffer is full, the datagram is dropped and counted, and the loop goes on.
"""

from __future__ import annotations

import socket

from hd2ctl.messages import encode

MAX_DATAGRAM = 1 << 20
# an AF_UNIX datagram may be as large as its sender's buffer (net.core.wmem_default, 208 KiB
# on Debian: an answer carrying a 10 000-point reference is larger); the kernel caps it at
# net.core.wmem_max
SEND_BUFFER = 2 * MAX_DATAGRAM


def widen_send_buffer(sock: socket.socket) -> None:
    """Let ``sock`` send datagrams up to MAX_DATAGRAM (as far as the kernel allows)."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)


class DatagramSender:
    """Non-blocking sends on one end of the socket pair; drops (and counts) when full."""

    def __init__(self, sock: socket.socket) -> None:
        sock.setblocking(False)
        widen_send_buffer(sock)
        self.sock = sock
        self.sent = 0
        self.dropped = 0

    def send(self, message: object) -> bool:
        """Encode one message and send it as one datagram."""
        return self.send_bytes(encode(message))

    def send_bytes(self, data: bytes) -> bool:
        """Send one datagram already encoded (a message with a "type")."""
        try:
            self.sock.send(data)
        except (BlockingIOError, InterruptedError):
            self.dropped += 1
            return False
        except OSError:  # the peer went away: the service is stopping
            self.dropped += 1
            return False
        self.sent += 1
        return True

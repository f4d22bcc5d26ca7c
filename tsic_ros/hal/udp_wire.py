"""python-can's `udp_multicast` wire, read and written on the bus's own socket, lean.

python-can's `udp_multicast` bus sends each frame as one datagram holding a msgpack map of
the `can.Message` fields (`can.interfaces.udp_multicast.utils.pack_message`), and the
kernel loops every datagram back to every socket of the group on the host, the sender's
own included (IPV6_MULTICAST_LOOP cannot be turned off: the other processes of a rig are on
this host too). Through python-can a frame costs a `select` and a `recvmsg`, a
`msgpack.unpackb`, a checked `can.Message` and the bus's filter pass, and each process
decodes its own frames as well: on this project's 2-core VM the plant's bus thread spent
a third of its time in sending and another third in receiving, half of it its own frames.

:class:`UdpWire` moves the same datagrams (byte for byte what python-can sends, so that
python-can buses on the group still understand them) on the socket python-can opened and
joined: a receive is a `poll` that does not wait and one `recv` when a frame is waiting
(a `select` only when none is), a map unpacked, no `can.Message`; and the datagrams it
sent itself are dropped before unpacking, as SocketCAN and python-can's `virtual` do not
echo a socket's own frames either.
"""

import os
import select
import socket
import time

import msgpack

__all__ = ['DATAGRAM_ERRORS', 'OWN_PENDING_MAX', 'Received', 'UdpWire', 'pack']

MAX_DATAGRAM = 4096
# What unpacking a datagram that is no python-can frame raises (msgpack's format errors
# are ValueError or UnpackException subclasses; a map without a field: KeyError).
DATAGRAM_ERRORS = (KeyError, ValueError, TypeError, msgpack.UnpackException)
# Own datagrams sent and not yet looped back. One that never comes back (a full receive
# buffer) would stay for ever: past this many the record starts again (an own frame then
# received is only counted as another node's, as before).
OWN_PENDING_MAX = 64


class Received:
    """One datagram unpacked: the fields of `can.Message` the transport reads."""

    __slots__ = ('arbitration_id', 'data', 'timestamp', 'is_extended_id', 'is_remote_frame',
                 'is_error_frame')

    def __init__(self, fields, timestamp):
        arbitration_id = fields['arbitration_id']
        if type(arbitration_id) is not int:
            raise ValueError(f'arbitration_id {arbitration_id!r} is not an integer')
        self.arbitration_id = arbitration_id
        self.data = bytes(fields['data'])
        self.timestamp = timestamp
        self.is_extended_id = fields['is_extended_id']
        self.is_remote_frame = fields['is_remote_frame']
        self.is_error_frame = fields['is_error_frame']


def pack(arbitration_id, data):
    """The datagram of one classical 11-bit data frame: python-can's `pack_message` of
    `can.Message(arbitration_id, data, is_extended_id=False)`, field for field and in its
    order."""
    return msgpack.packb({
        'timestamp': 0.0, 'arbitration_id': arbitration_id, 'is_extended_id': False,
        'is_remote_frame': False, 'is_error_frame': False, 'channel': None,
        'dlc': len(data), 'data': data, 'is_fd': False, 'bitrate_switch': False,
        'error_state_indicator': False}, use_bin_type=True)


class UdpWire:
    """Frames as python-can's `udp_multicast` sends them, on that bus's socket.

    :param fileno: the socket of an open python-can `udp_multicast` bus (`bus.fileno()`);
        this object works on a duplicate of it and leaves the original to the bus
    :param group: the bus's multicast group (its channel); its port is the one python-can
        bound the socket to
    :raises OSError: if the socket cannot be duplicated
    """

    def __init__(self, fileno, group):
        self._sock = socket.socket(fileno=os.dup(fileno))
        self._poll = select.poll()
        self._poll.register(self._sock, select.POLLIN)
        self._destination = (group, self._sock.getsockname()[1])
        self._own = {}
        self.own_dropped = 0
        """Own datagrams received back and dropped undecoded."""

    def send(self, arbitration_id, data):
        """Send one classical 11-bit data frame; never waits for room (a full socket
        buffer raises, as python-can's send with timeout 0 does).

        :raises OSError: from the socket (BlockingIOError when its buffer is full)
        """
        blob = pack(arbitration_id, data)
        self._sock.sendto(blob, socket.MSG_DONTWAIT, self._destination)
        own = self._own
        if len(own) >= OWN_PENDING_MAX:
            own.clear()
        own[blob] = own.get(blob, 0) + 1

    @property
    def own_pending(self):
        """Own datagrams sent and not yet received back (the record starts again past
        OWN_PENDING_MAX different ones)."""
        return sum(self._own.values())

    def recv(self, timeout_s):
        """The next datagram not sent by this wire, waiting at most `timeout_s` s.

        :param timeout_s: s; 0 polls, None waits for ever
        :returns: :class:`Received`, or None when the time is up
        :raises OSError: from the socket
        :raises DATAGRAM_ERRORS: for a datagram that is no python-can frame
        """
        sock, own, ready = self._sock, self._own, self._poll.poll
        deadline = None
        while True:
            # poll(0) to look (0.6 us; a recv that finds nothing raises, 1.9 us), select to
            # wait (poll and epoll round their timeout up to whole milliseconds).
            if not ready(0):
                if timeout_s is None:
                    left = None
                else:
                    if deadline is None:
                        deadline = time.monotonic() + timeout_s
                    left = deadline - time.monotonic()
                    if left <= 0.0:
                        return None
                if not select.select((sock,), (), (), left)[0]:
                    return None
            try:
                # Not recvmsg with the kernel's SO_TIMESTAMPNS stamp, as python-can reads
                # it: that took 4.4 us a datagram against 1.6 (the stamp is read nowhere).
                blob = sock.recv(MAX_DATAGRAM, socket.MSG_DONTWAIT)
            except BlockingIOError:
                continue  # readable, and taken by no one else: only a spurious wake-up
            pending = own.get(blob)
            if pending:
                if pending == 1:
                    del own[blob]
                else:
                    own[blob] = pending - 1
                self.own_dropped += 1
                continue
            fields = msgpack.unpackb(blob, raw=False)
            return Received(fields, time.time())

    def close(self):
        """Close the duplicate socket (the bus closes its own)."""
        self._sock.close()


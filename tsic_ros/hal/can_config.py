"""Which CAN bus a node opens, and its node id: the `can.*` parameters of both nodes.

No python-can here, so the offline tools can read and check a node's file without it.
"""

import dataclasses

from tsic_ros.hal.codec import NODE_ID_MAX, NODE_ID_MIN
from tsic_ros.validation import check_ranges, ranged

__all__ = ['CanConfig']


@dataclasses.dataclass(frozen=True)
class CanConfig:
    """A python-can bus and this joint's node id on it."""

    interface: str = 'virtual'
    channel: str = 'tsic0'
    node_id: int = ranged(1, NODE_ID_MIN, NODE_ID_MAX, 'node id: offsets every frame id')
    bitrate: int = ranged(0, 0, 8_000_000, "0 leaves the interface's bitrate alone")
    # udp_multicast binds every bus to one UDP port, and Linux hands a datagram to every
    # socket on that port whatever group it joined: the group alone does not keep two
    # rigs on one host apart, a port of their own does.
    port: int = ranged(0, 0, 65535, 'udp_multicast UDP port (0: its default, 43113)')

    def __post_init__(self):
        check_ranges(self)

    def open(self, transport_cls=None):
        """Open the bus: a :class:`~tsic_ros.hal.transport.CanTransport`.

        :raises TransportError: if it cannot be opened (naming interface and channel).
        """
        if transport_cls is None:
            from tsic_ros.hal.transport import CanTransport as transport_cls
        kwargs = {'bitrate': self.bitrate} if self.bitrate else {}
        if self.port:
            kwargs['port'] = self.port
        return transport_cls(self.interface, self.channel, **kwargs)

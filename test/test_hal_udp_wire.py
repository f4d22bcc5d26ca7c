"""CanTransport on udp_multicast: python-can's wire without python-can (hal.udp_wire)."""

import os
import socket

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from tsic_ros.exceptions import TransportError
from tsic_ros.hal import udp_wire
from tsic_ros.hal.transport import CanTransport


@pytest.fixture
def group_port(request):
    # An interface-local group and a port of this test's own (SPEC §9: stays on the host).
    key = abs(hash(request.node.name)) % 4000
    return f'ff11::7473:{os.getpid() & 0xFFFF:x}:{key:x}', 46000 + key


@pytest.fixture
def pair(group_port):
    group, port = group_port
    a = CanTransport('udp_multicast', group, port=port)
    b = CanTransport('udp_multicast', group, port=port)
    yield a, b
    a.close()
    b.close()


@pytest.fixture
def raw(group_port):
    group, port = group_port
    bus = can.Bus(interface='udp_multicast', channel=group, port=port, ignore_config=True)
    yield bus
    bus.shutdown()


def test_the_datagram_is_the_one_python_can_sends():
    for arbitration_id, data in ((0x80, b'\x07'), (0x181, bytes(range(8))), (0x7FF, b''),
                                 (0x5, b'\xff' * 3)):
        message = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        assert udp_wire.pack(arbitration_id, data) == pack_message(message)


def test_frames_go_both_ways_and_own_frames_are_not_echoed(pair):
    a, b = pair
    assert a.wire is not None and b.wire is not None
    a.send(0x181, b'\x01\x02\x03\x04\x05\x06\x07\x08')
    a.send(0x080, b'\x07')
    first, second = b.recv(1.0), b.recv(1.0)
    assert (first.arbitration_id, first.data) == (0x181, b'\x01\x02\x03\x04\x05\x06\x07\x08')
    assert (second.arbitration_id, second.data) == (0x080, b'\x07')
    assert isinstance(first.data, bytes) and first.timestamp > 0
    assert a.recv(0.05) is None  # its own two came back to its socket and were dropped
    assert a.wire.own_dropped == 2 and a.wire.own_pending == 0
    assert (a.counters.tx, a.counters.rx, b.counters.tx, b.counters.rx) == (2, 0, 0, 2)
    b.send(0x080, b'\x07')  # the same bytes from another process's socket: not own
    assert a.recv(1.0).data == b'\x07'


def test_python_can_buses_on_the_group_understand_it_both_ways(pair, raw):
    a, _ = pair
    a.send(0x201, b'\x01\x02')
    message = raw.recv(1.0)
    assert (message.arbitration_id, bytes(message.data)) == (0x201, b'\x01\x02')
    assert not message.is_extended_id
    raw.send(can.Message(arbitration_id=0x181, data=b'\x09' * 8, is_extended_id=False))
    raw.send(can.Message(arbitration_id=0x12345, data=b'\x01', is_extended_id=True))
    frame = a.recv(1.0)
    assert (frame.arbitration_id, frame.data) == (0x181, b'\x09' * 8)
    assert a.recv(0.2) is None  # the extended one is counted, not handed up
    assert a.counters.unknown_id == 1


def test_error_frames_count_and_set_the_bus_state(pair, raw):
    from tsic_ros.hal.transport import CAN_ERR_BUSOFF, BusState, error_frame

    a, _ = pair
    raw.send(error_frame(CAN_ERR_BUSOFF))
    assert a.recv(0.3) is None
    assert a.counters.error_frames == 1 and a.bus_state == BusState.BUS_OFF


def test_a_datagram_that_is_no_frame_is_a_counted_receive_error(pair, group_port):
    a, _ = pair
    group, port = group_port
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as sock:
        for junk in (b'\xc1', msgpack.packb([1, 2]), msgpack.packb({'arbitration_id': 1}),
                     msgpack.packb({'arbitration_id': 'x', 'data': b'', 'is_extended_id': 0,
                                    'is_remote_frame': 0, 'is_error_frame': 0})):
            sock.sendto(junk, (group, port))
            with pytest.raises(TransportError, match='receive failed'):
                a.recv(1.0)
    assert a.counters.rx_errors == 4
    assert a.recv(0.0) is None


def test_what_the_wire_cannot_send_python_can_refuses(pair):
    a, _ = pair
    for arbitration_id, data in ((0x800, b''), (-1, b''), (0x10, bytes(9)), ('x', b'')):
        with pytest.raises(TransportError, match='sending id'):
            a.send(arbitration_id, data)
    assert a.counters.tx_errors == 4 and a.counters.tx == 0


def test_own_frames_that_never_come_back_are_forgotten(pair):
    a, _ = pair
    for k in range(udp_wire.OWN_PENDING_MAX + 10):  # none received back: never read
        a.send(0x080, bytes([k & 0xFF]))
    assert 0 < a.wire.own_pending <= udp_wire.OWN_PENDING_MAX


def test_a_transport_with_filters_or_hooks_goes_through_python_can(group_port):
    group, port = group_port

    class Hooked(CanTransport):
        def _recv_backend(self, timeout_s):
            return super()._recv_backend(timeout_s)

    with Hooked('udp_multicast', group, port=port) as hooked:
        assert hooked.wire is None
    with CanTransport('udp_multicast', group, port=port,
                      can_filters=[{'can_id': 0x80, 'can_mask': 0x7FF}]) as filtered:
        assert filtered.wire is None


def test_close_is_idempotent(group_port):
    group, port = group_port
    a = CanTransport('udp_multicast', group, port=port)
    a.close()
    a.close()
    with pytest.raises(TransportError, match='closed'):
        a.recv(0.0)

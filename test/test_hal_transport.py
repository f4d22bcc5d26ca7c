"""CanTransport over python-can's in-process ``virtual`` interface."""

import socket
import time
import uuid

import can
import pytest

from tsic_ros.exceptions import CanError, TransportError
from tsic_ros.hal.transport import (CAN_ERR_BUSERROR, CAN_ERR_BUSOFF, CAN_ERR_CRTL,
                                    CAN_ERR_CRTL_ACTIVE, CAN_ERR_CRTL_RX_OVERFLOW,
                                    CAN_ERR_CRTL_RX_PASSIVE, CAN_ERR_CRTL_RX_WARNING,
                                    CAN_ERR_CRTL_TX_PASSIVE, CAN_ERR_CRTL_TX_WARNING,
                                    CAN_ERR_PROT, CAN_ERR_RESTARTED, BusState, CanTransport,
                                    Frame, bus_state_of, error_frame)


@pytest.fixture
def channel(request):
    # A channel of its own per test: virtual buses with the same name share frames.
    return f'tsic-{request.node.name}-{uuid.uuid4().hex[:8]}'


@pytest.fixture
def pair(channel):
    a = CanTransport('virtual', channel)
    b = CanTransport('virtual', channel)
    yield a, b
    a.close()
    b.close()


@pytest.fixture
def raw(channel):
    bus = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    yield bus
    bus.shutdown()


def test_frames_go_from_one_transport_to_the_other_and_are_counted(pair):
    a, b = pair
    a.send(0x181, b'\x01\x02\x03\x04\x05\x06\x07\x08')
    a.send(0x080, b'\x07')
    first, second = b.recv(1.0), b.recv(1.0)
    assert isinstance(first, Frame)
    assert (first.arbitration_id, first.data) == (0x181, b'\x01\x02\x03\x04\x05\x06\x07\x08')
    assert (second.arbitration_id, second.data) == (0x080, b'\x07')
    assert isinstance(first.data, bytes) and first.timestamp > 0
    assert (a.counters.tx, a.counters.rx, b.counters.tx, b.counters.rx) == (2, 0, 0, 2)
    assert b.recv(0.0) is None
    assert a.recv(0.0) is None  # own frames are not echoed


def test_recv_times_out_with_none(pair):
    _, b = pair
    start = time.monotonic()
    assert b.recv(0.02) is None
    assert time.monotonic() - start >= 0.015
    assert b.recv(0.0) is None
    assert b.recv(-1.0) is None  # a late caller's negative remainder polls


def test_channels_are_isolated(pair):
    a, _ = pair
    with CanTransport('virtual', f'{a.channel}-other') as other:
        a.send(0x100, b'')
        assert other.recv(0.0) is None


def test_drain_returns_every_queued_frame_in_order_and_honours_the_limit(pair):
    a, b = pair
    for i in range(10):
        a.send(0x200 + i, bytes([i]))
    frames = b.drain(max_frames=4)
    assert [f.arbitration_id for f in frames] == [0x200, 0x201, 0x202, 0x203]
    assert [f.data for f in b.drain()] == [bytes([i]) for i in range(4, 10)]
    assert b.drain() == []


def test_error_extended_and_remote_frames_are_counted_and_skipped(pair, raw):
    _, b = pair
    raw.send(can.Message(is_error_frame=True, arbitration_id=0x4, data=bytes(8)))
    raw.send(can.Message(arbitration_id=0x181, is_extended_id=True, data=bytes(8)))
    raw.send(can.Message(arbitration_id=0x181, is_extended_id=False, is_remote_frame=True))
    raw.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b'\x05'))
    frame = b.recv(1.0)
    assert (frame.arbitration_id, frame.data) == (0x181, b'\x05')
    assert (b.counters.error_frames, b.counters.unknown_id, b.counters.rx) == (1, 2, 1)


def test_skipped_frames_do_not_extend_the_wait(pair, raw):
    _, b = pair
    for _ in range(3):
        raw.send(can.Message(is_error_frame=True, arbitration_id=0x4, data=bytes(8)))
    start = time.monotonic()
    assert b.recv(0.05) is None
    assert time.monotonic() - start < 1.0
    assert b.counters.error_frames == 3


def test_bus_kwargs_reach_python_can(channel):
    with CanTransport('virtual', channel, receive_own_messages=True) as t:
        t.send(0x123, b'\x01')
        assert t.recv(1.0).arbitration_id == 0x123


def test_unknown_interface_raises_transport_error_naming_it(channel):
    with pytest.raises(TransportError, match=rf'no_such_interface:{channel}') as info:
        CanTransport('no_such_interface', channel)
    assert isinstance(info.value, CanError)
    assert info.value.__cause__ is not None


def test_missing_socketcan_interface_raises_transport_error():
    # Fails on a host without CAN support and on one with it (no such interface) alike.
    with pytest.raises(TransportError, match='socketcan:tsicnone0'):
        CanTransport('socketcan', 'tsicnone0')


def test_invalid_frames_raise_transport_error_and_count(pair):
    a, b = pair
    with pytest.raises(TransportError, match='0x800'):
        a.send(0x800, b'')
    with pytest.raises(TransportError, match='0x181'):
        a.send(0x181, bytes(9))
    assert (a.counters.tx_errors, a.counters.tx) == (2, 0)
    assert b.recv(0.0) is None


class FailingSend(CanTransport):
    def _send_backend(self, message):
        raise can.CanOperationError('Transmit buffer full', 105)


class FailingRecv(CanTransport):
    def _recv_backend(self, timeout_s):
        raise can.CanOperationError('Network is down', 100)


def test_send_failure_is_wrapped_and_counted(channel):
    with FailingSend('virtual', channel) as t:
        with pytest.raises(TransportError, match=rf'virtual:{channel}.*Transmit buffer full'):
            t.send(0x080, b'\x00')
        assert (t.counters.tx_errors, t.counters.tx) == (1, 0)


def test_recv_failure_is_wrapped_and_counted(channel):
    with FailingRecv('virtual', channel) as t:
        with pytest.raises(TransportError, match=rf'virtual:{channel}.*Network is down'):
            t.recv(0.0)
        assert t.counters.rx_errors == 1


def test_close_is_idempotent_and_use_after_close_raises(channel):
    t = CanTransport('virtual', channel)
    assert not t.closed
    t.close()
    t.close()
    assert t.closed
    with pytest.raises(TransportError, match='closed'):
        t.send(0x080, b'\x00')
    with pytest.raises(TransportError, match='closed'):
        t.recv(0.0)
    assert 'closed' in repr(t)


def test_context_manager_closes_even_on_error(channel):
    with pytest.raises(RuntimeError):
        with CanTransport('virtual', channel) as t:
            assert not t.closed
            raise RuntimeError('boom')
    assert t.closed


def test_counters_snapshot_lists_every_counter(pair):
    a, _ = pair
    a.send(0x080, b'\x00')
    snapshot = a.counters.as_dict()
    assert snapshot == {'tx': 1, 'rx': 0, 'tx_errors': 0, 'rx_errors': 0, 'error_frames': 0,
                        'unknown_id': 0, 'bad_dlc': 0, 'error_warning': 0,
                        'error_passive': 0, 'bus_off': 0, 'bus_state': 'ERROR_ACTIVE',
                        'tx_error_counter': 0, 'rx_error_counter': 0}


# -- the bus state, from error frames a peer sends as SocketCAN would report them ---------

def _states(transport, raw, *messages):
    """Send each error frame from the peer, then a data frame; the state after each."""
    seen = []
    for message in messages:
        raw.send(message)
        raw.send(can.Message(arbitration_id=0x555, is_extended_id=False, data=b'\x01'))
        assert transport.recv(1.0).arbitration_id == 0x555  # the error frame is not handed up
        seen.append(transport.bus_state)
    return seen


def test_the_bus_state_follows_warning_passive_bus_off_and_the_restart(pair, raw):
    _, b = pair
    assert b.bus_state == BusState.ERROR_ACTIVE
    seen = _states(b, raw,
                   error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_WARNING, tx_errors=96),
                   error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE, tx_errors=128),
                   error_frame(CAN_ERR_BUSOFF),
                   error_frame(CAN_ERR_RESTARTED),
                   error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE, rx_errors=130),
                   error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_WARNING, rx_errors=100),
                   error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE, rx_errors=20))
    assert seen == [BusState.ERROR_WARNING, BusState.ERROR_PASSIVE, BusState.BUS_OFF,
                    BusState.ERROR_ACTIVE, BusState.ERROR_PASSIVE, BusState.ERROR_WARNING,
                    BusState.ERROR_ACTIVE]
    c = b.counters
    # Entries into a worse state are counted (passive → warning is no entry into warning).
    assert (c.error_frames, c.error_warning, c.error_passive, c.bus_off) == (7, 1, 2, 1)
    assert (c.tx_error_counter, c.rx_error_counter) == (0, 20)  # the last CAN_ERR_CNT
    assert c.as_dict()['bus_state'] == 'ERROR_ACTIVE' and c.rx == 7


def test_error_frames_that_report_no_state_leave_it(pair, raw):
    _, b = pair
    seen = _states(b, raw,
                   error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE),
                   error_frame(CAN_ERR_PROT | CAN_ERR_BUSERROR),  # a bit error: no state
                   error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_OVERFLOW),  # overflow only
                   # An error frame as python-can builds one by default: an extended id.
                   can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSERROR,
                               data=bytes(8)))
    assert seen == [BusState.ERROR_PASSIVE] * 4
    assert b.counters.error_frames == 4 and b.counters.unknown_id == 0


def test_the_state_an_error_frame_reports():
    """linux/can/error.h: bus-off in the id; the CRTL state flags in data[1], the worse of
    the two directions; a restart is error-active; bits above the class are ignored."""
    crtl = bytes([0, CAN_ERR_CRTL_TX_PASSIVE | CAN_ERR_CRTL_RX_WARNING]) + bytes(6)
    assert bus_state_of(CAN_ERR_CRTL, crtl) == BusState.ERROR_PASSIVE
    assert bus_state_of(CAN_ERR_CRTL | 0x20000000, crtl) == BusState.ERROR_PASSIVE
    assert bus_state_of(CAN_ERR_BUSOFF | CAN_ERR_RESTARTED, bytes(8)) == BusState.BUS_OFF
    assert bus_state_of(CAN_ERR_CRTL, b'') is None  # too short to say
    assert bus_state_of(CAN_ERR_RESTARTED, b'') == BusState.ERROR_ACTIVE
    assert bus_state_of(CAN_ERR_CRTL, bytes([0, CAN_ERR_CRTL_ACTIVE])) == \
        BusState.ERROR_ACTIVE


def test_error_frame_builds_what_socketcan_hands_up():
    message = error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE, tx_errors=128, rx_errors=3)
    assert message.is_error_frame and not message.is_extended_id
    assert message.arbitration_id == CAN_ERR_CRTL | 0x200  # CAN_ERR_CNT: counters valid
    assert list(message.data) == [0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 128, 3]


def test_a_bus_that_cannot_open_names_its_port_and_what_the_socket_said():
    # python-can says only "could not create or configure socket" for a port in use.
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as held:  # bound without reuse
        held.bind(('::', 0))
        port = held.getsockname()[1]
        with pytest.raises(TransportError) as err:
            CanTransport('udp_multicast', 'ff11::7473:0:1', port=port)
    message = str(err.value)
    assert message.startswith(f'cannot open CAN bus udp_multicast:ff11::7473:0:1 (port {port}):')
    assert 'Address already in use' in message

"""DeviceEndpoint (drive / sensor side) on python-can's ``virtual`` bus."""

import time
import uuid

import can
import pytest

from tsic_ros.exceptions import ConfigError, FrameError, TransportError
from tsic_ros.hal import codec, e2e
from tsic_ros.hal.device import DeviceEndpoint
from tsic_ros.hal.faults import DriveState, EmcyCode, ErrorRegister, FaultCode
from tsic_ros.hal.transport import CanTransport

NODE = 9


@pytest.fixture
def channel(request):
    return f'tsic-{request.node.name}-{uuid.uuid4().hex[:8]}'


@pytest.fixture
def buses(channel):
    device = CanTransport('virtual', channel)
    peer = CanTransport('virtual', channel)  # plays the controller, frame by frame
    raw = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    yield device, peer, raw
    device.close()
    peer.close()
    raw.shutdown()


@pytest.fixture
def dev(buses):
    return DeviceEndpoint(buses[0], NODE)


def sync(peer, counter):
    peer.send(codec.SYNC_ID, e2e.protect(codec.SYNC_ID, codec.encode_sync(counter)))


def command(peer, counter, torque=0.0, enable=True, node=NODE):
    fid = codec.torque_cmd_id(node)
    peer.send(fid, e2e.protect(fid, codec.encode_torque_cmd(counter, torque, enable)))


def test_sync_and_command_events(dev, buses):
    peer = buses[1]
    sync(peer, 41)
    command(peer, 41, torque=-0.75)
    first, second = dev.recv(1.0), dev.recv(1.0)
    assert first == codec.Sync(41) and dev.last_sync_counter == 41
    assert type(second) is codec.TorqueCmd
    assert (second.counter, second.enable) == (41, True)
    assert second.torque == pytest.approx(-0.75, abs=1e-12)
    assert (dev.counters.syncs, dev.counters.commands) == (1, 1)


def test_recv_times_out_with_none(dev):
    start = time.monotonic()
    assert dev.recv(0.02) is None
    assert time.monotonic() - start >= 0.015


def test_stale_enabling_commands_are_dropped_disabling_ones_pass(dev, buses):
    peer = buses[1]
    sync(peer, 10)
    command(peer, 9, torque=1.0)                 # late: belongs to the previous SYNC
    command(peer, 9, torque=0.0, enable=False)   # a late stop still gets through
    command(peer, 10, torque=2.0)
    events = dev.poll()
    assert [type(e).__name__ for e in events] == ['Sync', 'TorqueCmd', 'TorqueCmd']
    assert (events[1].enable, events[2].torque) == (False, pytest.approx(2.0))
    assert (dev.counters.stale_commands, dev.counters.commands) == (1, 2)


def test_commands_before_any_sync_are_accepted(dev, buses):
    command(buses[1], 200, torque=0.5)
    event = dev.recv(1.0)
    assert event.counter == 200 and dev.counters.stale_commands == 0


def test_noise_is_counted_not_raised(dev, buses):
    _, peer, raw = buses
    raw.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
    raw.send(can.Message(arbitration_id=codec.torque_cmd_id(NODE), data=bytes(3),
                         is_extended_id=False))
    raw.send(can.Message(arbitration_id=codec.SYNC_ID, data=bytes(0), is_extended_id=False))
    command(peer, 0, node=NODE + 1)                         # another joint's command
    peer.send(codec.feedback_id(NODE),  # another device
              e2e.protect(codec.feedback_id(NODE), codec.encode_feedback(0, 0, 0)))
    sync(peer, 3)
    assert dev.recv(1.0) == codec.Sync(3)
    counters = dev.transport.counters
    assert (counters.unknown_id, counters.bad_dlc, dev.counters.foreign) == (1, 2, 2)
    assert dev.recv(0.0) is None


def test_frames_failing_their_crc_are_counted_and_not_obeyed(dev, buses):
    """The drive's side of the E2E check: a SYNC or an enabling command whose CRC does not
    match (forged, corrupted or another node's) is no event; the genuine ones after it are."""
    _, peer, raw = buses
    fid = codec.torque_cmd_id(NODE)
    for frame_id, payload in ((codec.SYNC_ID, codec.encode_sync(5)),
                              (fid, codec.encode_torque_cmd(5, 0.6, True))):
        forged = bytearray(e2e.protect(frame_id, payload))
        forged[0] ^= 0x01  # one bit of the payload: the CRC over it no longer holds
        raw.send(can.Message(arbitration_id=frame_id, data=bytes(forged), is_extended_id=False))
    sync(peer, 6)
    command(peer, 6, torque=0.1)
    events = dev.poll()
    assert [(type(e).__name__, e.counter) for e in events] == [('Sync', 6), ('TorqueCmd', 6)]
    assert events[1].torque == pytest.approx(0.1, abs=1e-6)
    assert dev.counters.crc_errors == 2
    assert (dev.counters.syncs, dev.counters.commands) == (1, 1)


def test_replies_reach_the_controller_side(dev, buses):
    peer = buses[1]
    assert dev.send_feedback(7, -2**23, 2**23 - 1)
    assert dev.send_torque_sensor(7, 12.5, status=0)
    frames = peer.drain()
    assert [f.arbitration_id for f in frames] == [0x189, 0x289]
    assert codec.decode_feedback(frames[0].data) == (7, -2**23, 2**23 - 1)
    assert codec.decode_torque_sensor(frames[1].data)[:2] == (7, 0)
    assert (dev.counters.feedback_sent, dev.counters.sensor_sent) == (1, 1)


def test_heartbeat_rolls_with_every_status(dev, buses):
    peer = buses[1]
    for _ in range(257):
        dev.send_status(DriveState.ENABLED)
    beats = [codec.decode_drive_status(f.data).heartbeat for f in peer.drain(300)]
    assert beats[:3] == [0, 1, 2] and beats[-2:] == [255, 0]
    assert dev.counters.status_sent == 257


def test_fault_emcy_follows_the_table(dev, buses):
    peer = buses[1]
    dev.send_fault_emcy(FaultCode.COMMAND_TIMEOUT)
    dev.send_fault_emcy(FaultCode.NONE)
    dev.send_fault_emcy(77)  # not in the table: generic hardware error
    frames = peer.drain()
    assert {f.arbitration_id for f in frames} == {codec.emcy_id(NODE)}
    decoded = [codec.decode_emcy(f.data) for f in frames]
    assert decoded[0] == (EmcyCode.HEARTBEAT_OR_COMMAND_TIMEOUT,
                          ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION, 1)
    assert decoded[1] == (0, 0, 0)
    assert decoded[2] == (EmcyCode.DEVICE_HARDWARE, ErrorRegister.GENERIC, 77)
    assert dev.counters.emcy_sent == 3


def test_out_of_range_values_raise_frame_error(dev):
    with pytest.raises(FrameError, match=r'FEEDBACK\.load_pos'):
        dev.send_feedback(0, 0, 2**23)
    with pytest.raises(FrameError, match=r'DRIVE_STATUS\.state'):
        dev.send_status(5)
    assert dev.transport.counters.tx == 0


class FailingSend(CanTransport):
    def _send_backend(self, message):
        raise can.CanOperationError('Transmit buffer full', 105)


class FailingRecv(CanTransport):
    def _recv_backend(self, timeout_s):
        raise can.CanOperationError('Network is down', 100)


def test_send_failures_are_counted_not_raised(channel):
    with FailingSend('virtual', channel) as transport:
        dev = DeviceEndpoint(transport, NODE)
        assert dev.send_feedback(0, 0, 0) is False
        assert dev.send_status(DriveState.DISABLED) is False
        assert dev.counters.send_failures == 2 and dev.counters.feedback_sent == 0


def test_receive_failures_are_counted_not_raised(channel):
    with FailingRecv('virtual', channel) as transport:
        dev = DeviceEndpoint(transport, NODE)
        assert dev.recv(1.0) is None
        assert dev.counters.recv_errors == 1


def test_a_closed_transport_raises(dev):
    dev.transport.close()
    with pytest.raises(TransportError, match='closed'):
        dev.recv(0.0)
    with pytest.raises(TransportError, match='closed'):
        dev.send_feedback(0, 0, 0)


def test_invalid_node_id_raises_config_error(buses):
    with pytest.raises(ConfigError, match='node_id'):
        DeviceEndpoint(buses[0], 0)


def test_diagnostics(dev, buses):
    sync(buses[1], 1)
    dev.recv(1.0)
    values = dev.diagnostics()
    assert (values['syncs'], values['rx'], values['last_sync_counter']) == (1, 1, 1)

"""DriveLink (controller side) against a DeviceEndpoint on python-can's ``virtual`` bus.

The virtual bus delivers a frame into every other bus's queue before ``send`` returns, so a
single thread can play both sides deterministically; the threaded test waits on replies
with timeouts, never on sleeps.
"""

import math
import threading
import time
import uuid

import can
import pytest

from tsic_ros.exceptions import ConfigError, FrameError, TransportError
from tsic_ros.hal import codec, e2e
from tsic_ros.hal.device import DeviceEndpoint
from tsic_ros.hal.drive import CycleResult, DriveLink
from tsic_ros.hal.faults import DriveState, EmcyCode, FaultCode
from tsic_ros.hal.transport import CanTransport

NODE = 5


@pytest.fixture
def channel(request):
    return f'tsic-{request.node.name}-{uuid.uuid4().hex[:8]}'


@pytest.fixture
def buses(channel):
    controller = CanTransport('virtual', channel)
    device = CanTransport('virtual', channel)
    raw = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    yield controller, device, raw
    controller.close()
    device.close()
    raw.shutdown()


@pytest.fixture
def link(buses):
    return DriveLink(buses[0], NODE, max_missed_cycles=3)


@pytest.fixture
def dev(buses):
    return DeviceEndpoint(buses[1], NODE)


def answer(dev, counter, motor=10, load=-20, torque=0.5, status=0):
    dev.send_feedback(counter, motor, load)
    dev.send_torque_sensor(counter, torque, status)


def raw_send(raw, arbitration_id, data, seal=True):
    """Send one frame from a bare python-can bus; a contract frame of the right length is
    sealed with its CRC as a real device does (``seal=False``: sent as it is)."""
    found = codec.identify(arbitration_id)
    if seal and found is not None and len(data) == codec.DLC[found[0]]:
        data = e2e.protect(arbitration_id, data)
    raw.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))


def test_one_full_cycle(link, dev):
    assert link.send_sync()
    sync = dev.recv(1.0)
    assert sync == codec.Sync(0)
    answer(dev, sync.counter, motor=123456, load=-4321, torque=-1.25)
    result = link.collect(1.0)
    assert isinstance(result, CycleResult)
    assert (result.counter, result.motor_counts, result.load_counts) == (0, 123456, -4321)
    assert result.sensor_torque_nm == pytest.approx(-1.25, abs=1e-12)
    assert (result.sensor_status, result.missed_cycles, result.timed_out) == (0, 0, False)
    assert result.feedback_ok and result.sensor_ok
    assert link.send_torque(0.125, enable=True)
    command = dev.recv(1.0)
    assert isinstance(command, codec.TorqueCmd)
    assert (command.counter, command.enable, command.fault_reset) == (0, True, False)
    assert command.torque == pytest.approx(0.125, abs=1e-12)
    assert link.counters.stale == link.counters.duplicate == 0
    assert (link.transport.counters.tx, link.transport.counters.rx) == (2, 2)


def test_many_cycles_against_a_device_thread(buses):
    controller, device, _ = buses
    link = DriveLink(controller, NODE)
    dev = DeviceEndpoint(device, NODE)
    stop = threading.Event()
    commands = []

    def plant():
        motor = 0
        while len(commands) < 300 and not stop.is_set():
            event = dev.recv(0.05)
            if type(event) is codec.Sync:
                answer(dev, event.counter, motor=motor, load=motor // 2, torque=motor * 1e-3)
                motor += 1
            elif type(event) is codec.TorqueCmd:
                commands.append(event)

    thread = threading.Thread(target=plant, daemon=True)
    thread.start()
    results = []
    try:
        for cycle in range(300):
            link.send_sync()
            results.append(link.collect(2.0))
            link.send_torque(cycle * 1e-3)
        thread.join(5.0)  # the plant ends by itself after the 300th command
    finally:
        stop.set()
        thread.join(5.0)
    assert [r.counter for r in results] == [i & 0xFF for i in range(300)]
    assert [r.motor_counts for r in results] == list(range(300))
    assert all(r.feedback_ok and r.sensor_ok for r in results)
    assert [c.counter for c in commands] == [i & 0xFF for i in range(300)]
    assert commands[299].torque == pytest.approx(0.299)
    assert link.counters.stale == link.counters.feedback_missed == 0
    assert dev.counters.stale_commands == 0


def test_counter_rolls_over_after_255(link, dev):
    seen = []
    for _ in range(258):
        link.send_sync()
        seen.append(dev.recv(1.0).counter)
    assert seen[:2] == [0, 1] and seen[254:] == [254, 255, 0, 1]
    assert link.counter == 1


def test_stale_replies_are_counted_and_dropped(link, dev):
    link.send_sync()
    link.collect(0.0)  # cycle 0 missed: its replies come late
    link.send_sync()
    answer(dev, 0, motor=999)  # late answers to SYNC 0
    answer(dev, 1, motor=111)
    result = link.collect(1.0)
    assert (result.counter, result.motor_counts) == (1, 111)
    assert link.counters.stale == 2


def test_only_stale_replies_mean_a_missed_cycle(link, dev):
    link.send_sync()
    link.send_sync()
    answer(dev, 0)
    result = link.collect(0.01)
    assert not result.feedback_ok and result.sensor_torque_nm is None
    assert (result.missed_cycles, link.counters.stale, link.counters.feedback_missed) == (1, 2, 1)
    assert result.stale_cycles == 1


def test_a_drive_repeating_an_old_counter_shows_as_stale_cycles(link, dev):
    streak = []
    for _ in range(3):
        link.send_sync()
        answer(dev, 200)  # stuck on one SYNC
        streak.append(link.collect(0.01).stale_cycles)
    link.send_sync()
    streak.append(link.collect(0.0).stale_cycles)  # nothing at all: silent, not stale
    link.send_sync()
    answer(dev, link.counter)
    streak.append(link.collect(1.0).stale_cycles)
    assert streak == [1, 2, 3, 0, 0]


def test_duplicate_replies_are_counted_the_first_wins(buses, dev):
    link = DriveLink(buses[0], NODE, expect_sensor=False)
    link.send_sync()
    dev.send_feedback(0, 1, 1)
    dev.send_feedback(0, 2, 2)
    assert link.collect(1.0).motor_counts == 1
    link.poll()  # the duplicate arrives after the cycle completed: it is late, i.e. stale
    assert link.counters.stale == 1
    link.send_sync()
    dev.send_torque_sensor(1, 1.0)
    dev.send_torque_sensor(1, 2.0)
    dev.send_feedback(1, 3, 3)
    result = link.collect(1.0)
    assert result.sensor_torque_nm == pytest.approx(1.0)
    assert link.counters.duplicate == 1


def test_unknown_ids_and_bad_dlc_are_counted_not_raised(link, dev, buses):
    raw = buses[2]
    link.send_sync()
    raw_send(raw, 0x123, bytes(8))                       # not in the contract
    raw_send(raw, codec.feedback_id(NODE), bytes(4))     # FEEDBACK, DLC 4
    raw_send(raw, codec.emcy_id(NODE), bytes(2))         # EMCY, DLC 2
    raw_send(raw, codec.drive_status_id(NODE), bytes(1))         # DLC 1
    raw_send(raw, codec.feedback_id(NODE + 1), codec.encode_feedback(0, 7, 7))  # other node
    raw_send(raw, codec.SYNC_ID, codec.encode_sync(0))   # another SYNC master
    answer(dev, 0, motor=42)
    result = link.collect(1.0)
    assert result.motor_counts == 42
    counters = link.transport.counters
    assert (counters.unknown_id, counters.bad_dlc) == (1, 3)
    assert link.counters.foreign == 2
    assert link.state is None and link.last_emcy is None


def test_frames_failing_their_crc_are_counted_and_not_believed(link, dev, buses):
    raw = buses[2]
    link.send_sync()
    # Well-formed frames of this node's ids, unsealed (crc 0) or sealed for another id.
    raw_send(raw, codec.feedback_id(NODE), codec.encode_feedback(0, 99, 99), seal=False)
    raw_send(raw, codec.emcy_id(NODE), e2e.protect(
        codec.emcy_id(NODE + 1), codec.encode_emcy(0x2310, 0x03, FaultCode.OVERCURRENT)),
        seal=False)
    raw_send(raw, codec.drive_status_id(NODE), codec.encode_drive_status(2, 2, 0), seal=False)
    sealed_feedback = bytearray(e2e.protect(codec.feedback_id(NODE),
                                            codec.encode_feedback(0, 98, 98)))
    sealed_feedback[3] ^= 0x10  # one bit flipped after sealing
    raw_send(raw, codec.feedback_id(NODE), bytes(sealed_feedback), seal=False)
    answer(dev, 0, motor=42)
    result = link.collect(1.0)
    assert result.motor_counts == 42
    assert link.counters.crc_errors == 4
    assert link.state is None and link.fault_code == 0 and link.last_emcy is None
    assert link.counters.stale == link.counters.duplicate == 0


def cycle(link, dev, motor, load=0):
    link.send_sync()
    answer(dev, link.counter, motor=motor, load=load)
    return link.collect(1.0)


def test_the_24_bit_motor_register_is_unwrapped_into_turns(link, dev):
    top = codec.MOTOR_POS_MAX
    # Up across the register's end and back down across it again.
    readings = [top - 1000, top, codec.MOTOR_POS_MIN + 500, codec.MOTOR_POS_MIN + 100, top - 200]
    counts = [cycle(link, dev, raw).motor_counts for raw in readings]
    assert counts == [top - 1000, top, top + 501, top + 101, top - 200]
    assert link.counters.implausible == 0


def test_an_implausible_encoder_step_is_not_believed_but_the_next_is(buses, dev):
    link = DriveLink(buses[0], NODE, max_missed_cycles=3, max_step_counts=(1000, 100))
    assert cycle(link, dev, 0).motor_counts == 0
    assert cycle(link, dev, 1000, 100).motor_counts == 1000  # at the limit: believed
    glitch = cycle(link, dev, 50_000, 100)                    # the motor jumps
    assert not glitch.feedback_ok and glitch.missed_cycles == 1
    assert link.counters.implausible == 1
    # Measured from the glitch: a real jump (a slipped encoder) is believed one cycle on,
    # and left to the loop's encoder agreement check.
    assert cycle(link, dev, 50_500, 150).motor_counts == 50_500
    assert not cycle(link, dev, 50_500, 400).feedback_ok      # the load jumps
    assert link.counters.implausible == 2
    # After missed cycles each step may be as many cycles' worth.
    link.send_sync()
    link.collect(0.0)
    link.send_sync()
    link.collect(0.0)
    assert cycle(link, dev, 53_400, 400).motor_counts == 53_400  # 2900 ≤ 3·1000
    assert link.counters.implausible == 2


def test_timeout_after_max_missed_cycles_and_recovery(link, dev):
    flags = []
    for _ in range(4):
        link.send_sync()
        result = link.collect(0.0)
        flags.append((result.missed_cycles, result.timed_out))
    assert flags == [(1, False), (2, False), (3, True), (4, True)]
    assert link.timed_out and link.counters.timeouts == 1
    assert link.counters.feedback_missed == 4
    link.send_sync()
    answer(dev, link.counter)
    result = link.collect(1.0)
    assert (result.missed_cycles, result.timed_out, link.timed_out) == (0, False, False)


def test_collect_waits_for_the_timeout_when_a_reply_is_missing(link, dev):
    link.send_sync()
    dev.send_feedback(0, 1, 2)  # the sensor does not answer
    start = time.monotonic()
    result = link.collect(0.05)
    assert time.monotonic() - start >= 0.04
    assert result.feedback_ok and result.sensor_torque_nm is None
    assert result.sensor_status is None and result.missed_cycles == 0
    assert link.counters.sensor_missed == 1


def test_collect_returns_as_soon_as_replies_are_in(buses, dev):
    link = DriveLink(buses[0], NODE, expect_sensor=False)
    link.send_sync()
    dev.send_feedback(0, 1, 2)
    start = time.monotonic()
    result = link.collect(10.0)
    assert time.monotonic() - start < 5.0
    assert result.feedback_ok and link.counters.sensor_missed == 0


def test_sensor_fault_status_gives_no_torque(link, dev):
    link.send_sync()
    answer(dev, 0, torque=3.0, status=1)
    result = link.collect(1.0)
    assert (result.sensor_torque_nm, result.sensor_status, result.sensor_ok) == (None, 1, False)
    assert result.feedback_ok


def test_drive_status_and_heartbeat_are_tracked(link, dev, buses):
    dev.send_status(DriveState.DISABLED)
    dev.send_status(DriveState.ENABLED)
    link.send_sync()
    answer(dev, 0)
    result = link.collect(1.0)
    assert result.drive_state is DriveState.ENABLED and result.fault_code == 0
    assert (link.heartbeat, link.counters.status_frames, link.counters.heartbeat_gaps) == (
        1, 2, 0)
    raw_send(buses[2], codec.drive_status_id(NODE), codec.encode_drive_status(1, 0, 5))
    link.poll()
    assert link.counters.heartbeat_gaps == 1 and link.heartbeat == 5


def test_emcy_puts_the_drive_in_fault(link, dev):
    dev.send_fault_emcy(FaultCode.OVERCURRENT)
    link.send_sync()
    answer(dev, 0)
    result = link.collect(1.0)
    assert result.drive_state is DriveState.FAULT
    assert result.fault_code == FaultCode.OVERCURRENT
    assert link.last_emcy == (EmcyCode.OVERCURRENT, 0x03, FaultCode.OVERCURRENT)
    assert link.counters.emcy_frames == 1
    # The error-reset EMCY (code 0) does not clear the state: DRIVE_STATUS does.
    dev.send_fault_emcy(FaultCode.NONE)
    link.poll()
    assert link.state is DriveState.FAULT and link.last_emcy.error_code == 0
    dev.send_status(DriveState.DISABLED, 0)
    link.poll()
    assert (link.state, link.fault_code) == (DriveState.DISABLED, 0)


def test_status_supervision_in_cycles(buses, dev):
    link = DriveLink(buses[0], NODE, expect_sensor=False, max_status_age_cycles=2)
    stale = []
    for cycle in range(6):
        if cycle == 1:
            dev.send_status(DriveState.ENABLED)
        link.send_sync()
        dev.send_feedback(link.counter, 0, 0)
        stale.append(link.collect(1.0).status_stale)
    assert stale == [True, False, False, True, True, True]


def test_status_is_not_supervised_by_default(link, dev):
    link.send_sync()
    answer(dev, 0)
    assert link.collect(1.0).status_stale is False


def test_poll_keeps_state_current_between_cycles(link, dev):
    dev.send_status(DriveState.ENABLED)
    assert link.state is None
    link.poll()
    assert link.state is DriveState.ENABLED


@pytest.mark.parametrize('data', [
    bytes([7, 0, 0, 0, 0, 0, 0, 0]),    # a state not in the contract
    bytes([2, 20, 0, 0, 0, 0, 0, 0]),   # FAULT with an unknown code: 'unknown(20)'
    bytes([2, 0, 0, 0, 0, 0, 0, 0]),    # FAULT without a code
    bytes([1, 3, 0, 0, 0, 0, 0, 0]),    # ENABLED with a fault code
])
def test_a_drive_status_outside_the_contract_is_counted_not_acted_on(link, buses, data):
    """Issue 11 item 7: a garbage DRIVE_STATUS latched `drive fault: unknown(20)`."""
    raw_send(buses[2], codec.drive_status_id(NODE), data)
    link.poll()
    assert link.state is None and link.fault_code == 0
    assert link.counters.invalid == 1 and link.counters.status_frames == 1


def test_an_emcy_whose_codes_do_not_go_together_is_counted_not_acted_on(link, buses):
    bad = codec.encode_emcy(0x2310, 0x01, 1)  # overcurrent's code with command timeout's
    raw_send(buses[2], codec.emcy_id(NODE), bad)
    link.poll()
    assert link.state is None and link.counters.invalid == 1
    good = codec.encode_emcy(0x8130, 0x11, 1)  # command timeout, as EMCY_FOR_FAULT has it
    raw_send(buses[2], codec.emcy_id(NODE), good)
    link.poll()
    assert link.state == DriveState.FAULT and link.fault_code == 1


class FailingSend(CanTransport):
    def _send_backend(self, message):
        raise can.CanOperationError('Transmit buffer full', 105)


class FailingRecv(CanTransport):
    def _recv_backend(self, timeout_s):
        raise can.CanOperationError('Network is down', 100)


def test_send_failures_are_counted_not_raised(channel):
    with FailingSend('virtual', channel) as transport:
        link = DriveLink(transport, NODE)
        assert link.send_sync() is False
        assert link.send_torque(1.0) is False
        assert link.collect(0.0).missed_cycles == 1
        assert link.counters.send_failures == 2
        assert transport.counters.tx_errors == 2


def test_receive_failures_are_counted_not_raised(channel):
    with FailingRecv('virtual', channel) as transport:
        link = DriveLink(transport, NODE)
        link.send_sync()
        start = time.monotonic()
        result = link.collect(5.0)
        assert time.monotonic() - start < 2.0  # gives up on the error, does not spin
        assert result.missed_cycles == 1 and link.counters.recv_errors == 1
        link.poll()
        assert link.counters.recv_errors == 2


def test_a_closed_transport_raises(link):
    link.transport.close()
    with pytest.raises(TransportError, match='closed'):
        link.send_sync()
    with pytest.raises(TransportError, match='closed'):
        link.collect(0.0)
    with pytest.raises(TransportError, match='closed'):
        link.send_torque(0.0)
    with pytest.raises(TransportError, match='closed'):
        link.poll()


@pytest.mark.parametrize('torque', [math.nan, 1e4, -math.inf])
def test_unencodable_torque_raises_frame_error(link, torque):
    link.send_sync()
    with pytest.raises(FrameError, match=r'TORQUE_CMD\.torque'):
        link.send_torque(torque)
    assert link.transport.counters.tx == 1


def test_disable_and_reset_fault_send_the_control_bits(link, dev):
    link.send_sync()
    dev.recv(1.0)
    link.disable()
    link.reset_fault()
    off, reset = dev.recv(1.0), dev.recv(1.0)
    assert (off.control, off.torque) == (0, 0.0)
    assert (reset.enable, reset.fault_reset, reset.torque) == (False, True, 0.0)


def test_follow_sync_uses_someone_elses_counter(link, dev):
    link.follow_sync(77)
    answer(dev, 77, motor=5)
    assert link.collect(1.0).motor_counts == 5
    assert link.transport.counters.tx == 0
    with pytest.raises(FrameError):
        link.follow_sync(256)


def test_two_joints_share_one_bus(channel):
    with CanTransport('virtual', channel) as c1, CanTransport('virtual', channel) as c2, \
            CanTransport('virtual', channel) as d:
        link1 = DriveLink(c1, 1, expect_sensor=False)
        link2 = DriveLink(c2, 2, expect_sensor=False)
        dev1, dev2 = DeviceEndpoint(d, 1), DeviceEndpoint(d, 2)
        link1.send_sync()
        link2.follow_sync(link1.counter)
        dev2.send_feedback(0, 200, 20)
        dev1.send_feedback(0, 100, 10)
        assert link1.collect(1.0).motor_counts == 100
        assert link2.collect(1.0).motor_counts == 200
        assert link1.counters.foreign == 1  # joint 2's feedback
        assert link2.counters.foreign == 1  # joint 1's SYNC; it stopped at its own feedback
        assert link1.counters.stale == link2.counters.stale == 0


@pytest.mark.parametrize('kwargs', [
    {'node_id': 0}, {'node_id': 32}, {'node_id': 1, 'max_missed_cycles': 0},
    {'node_id': 1, 'max_missed_cycles': 2.5}, {'node_id': 1, 'max_status_age_cycles': 0},
    {'node_id': 1, 'max_step_counts': (0, 5)}, {'node_id': 1, 'max_step_counts': (5, 1.5)},
    {'node_id': 1, 'max_step_counts': (1 << 23, 5)},
])
def test_invalid_configuration_raises_config_error(buses, kwargs):
    with pytest.raises(ConfigError):
        DriveLink(buses[0], **kwargs)


def test_diagnostics_are_flat_and_complete(link, dev):
    dev.send_status(DriveState.ENABLED)
    link.send_sync()
    answer(dev, 0)
    link.collect(1.0)
    values = link.diagnostics()
    assert values['state'] == 'ENABLED' and values['node_id'] == NODE
    assert values['cycles'] == 1 and values['rx'] == 3 and values['tx'] == 1
    assert set(link.counters.as_dict()) <= set(values)

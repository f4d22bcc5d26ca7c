"""Smoke tests on a real SocketCAN ``vcan0`` bus (run them with test/vcan_vm/run.py).

They need the kernel's CAN stack, so ``test/conftest.py`` only collects this folder when
``TSIC_VCAN_GUEST=1`` (set by the runner).  In the QEMU guest Python is ~17x slower than
on the host: every wait is a condition polled against a generous deadline, never a bare
sleep, and the tests stay small.
"""

import socket
import time
import uuid

import can
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String

CHANNEL = 'vcan0'
ARPHRD_CAN = 280
RECV_TIMEOUT_S = 10.0
QUIET_S = 0.2
ROS_DEADLINE_S = 120.0


def open_bus(**kwargs):
    """Open ``vcan0`` through python-can's socketcan interface, ignoring config files."""
    return can.Bus(interface='socketcan', channel=CHANNEL, ignore_config=True, **kwargs)


@pytest.fixture
def buses():
    """Two independent bus objects on ``vcan0``: (sender, receiver)."""
    sender, receiver = open_bus(), open_bus()
    yield sender, receiver
    sender.shutdown()
    receiver.shutdown()


def drain(bus):
    """Discard frames already queued on ``bus`` (left by an earlier test)."""
    while bus.recv(timeout=0) is not None:
        pass


def test_kernel_has_can_and_vcan0():
    """A raw CAN socket binds to vcan0, a CAN link (the kernel stack, not a simulation)."""
    with socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
        sock.bind((CHANNEL,))
    with open(f'/sys/class/net/{CHANNEL}/type', encoding='ascii') as handle:
        assert int(handle.read()) == ARPHRD_CAN


def test_round_trip_100_frames_in_order(buses):
    """100 classical frames sent on one bus arrive on the other complete and in order."""
    sender, receiver = buses
    drain(receiver)
    sent = [can.Message(arbitration_id=0x100 + i, is_extended_id=False,
                        data=bytes((i + k) & 0xFF for k in range(i % 9)))
            for i in range(100)]
    for message in sent:
        sender.send(message, timeout=1.0)
    received = [receiver.recv(timeout=RECV_TIMEOUT_S) for _ in sent]
    assert None not in received, 'frames lost on vcan0'
    assert [m.arbitration_id for m in received] == [m.arbitration_id for m in sent]
    assert [bytes(m.data) for m in received] == [bytes(m.data) for m in sent]
    assert [m.dlc for m in received] == [len(m.data) for m in sent]
    assert all(m.channel == CHANNEL and not m.is_extended_id for m in received)
    assert receiver.recv(timeout=QUIET_S) is None, 'more frames than were sent'


def test_extended_remote_and_fd_frames():
    """Extended ids, remote frames and 64-byte CAN FD frames keep their flags and data."""
    sender, receiver = open_bus(fd=True), open_bus(fd=True)
    try:
        drain(receiver)
        frames = [
            can.Message(arbitration_id=0x1ABCDE01, is_extended_id=True, data=b'\x01\x02'),
            can.Message(arbitration_id=0x7FF, is_extended_id=False, is_remote_frame=True,
                        dlc=4),
            can.Message(arbitration_id=0x321, is_extended_id=False, is_fd=True,
                        bitrate_switch=True, data=bytes(range(64))),
        ]
        for frame in frames:
            sender.send(frame, timeout=1.0)
        got = [receiver.recv(timeout=RECV_TIMEOUT_S) for _ in frames]
    finally:
        sender.shutdown()
        receiver.shutdown()
    assert None not in got
    assert got[0].is_extended_id and got[0].arbitration_id == 0x1ABCDE01
    assert bytes(got[0].data) == b'\x01\x02'
    assert got[1].is_remote_frame and got[1].dlc == 4
    assert got[2].is_fd and got[2].bitrate_switch and bytes(got[2].data) == bytes(range(64))


def test_kernel_filters_pass_only_matching_ids():
    """A kernel-side filter on the receiver passes 0x120-0x12F and drops everything else."""
    sender = open_bus()
    receiver = open_bus(can_filters=[{'can_id': 0x120, 'can_mask': 0x7F0,
                                      'extended': False}])
    try:
        for can_id in (0x100, 0x121, 0x200, 0x12F, 0x130):
            sender.send(can.Message(arbitration_id=can_id, is_extended_id=False,
                                    data=b'\xAA'), timeout=1.0)
        first = receiver.recv(timeout=RECV_TIMEOUT_S)
        second = receiver.recv(timeout=RECV_TIMEOUT_S)
        extra = receiver.recv(timeout=QUIET_S)
    finally:
        sender.shutdown()
        receiver.shutdown()
    assert (first.arbitration_id, second.arbitration_id) == (0x121, 0x12F)
    assert extra is None


def test_own_messages_only_when_asked():
    """A bus sees its own frames only with ``receive_own_messages=True``."""
    own = open_bus(receive_own_messages=True)
    plain = open_bus()
    try:
        drain(own)
        drain(plain)
        plain.send(can.Message(arbitration_id=0x42, is_extended_id=False, data=b'p'))
        own.send(can.Message(arbitration_id=0x43, is_extended_id=False, data=b'o'))
        seen_by_own = [own.recv(timeout=RECV_TIMEOUT_S) for _ in range(2)]
        seen_by_plain = plain.recv(timeout=RECV_TIMEOUT_S)
        plain_extra = plain.recv(timeout=QUIET_S)
    finally:
        own.shutdown()
        plain.shutdown()
    assert sorted(m.arbitration_id for m in seen_by_own) == [0x42, 0x43]
    assert seen_by_plain.arbitration_id == 0x43
    assert plain_extra is None


def test_error_frames_reach_receivers_unless_ignored():
    """An error frame is delivered as one, and dropped by ``ignore_rx_error_frames``."""
    sender = open_bus()
    receiver = open_bus()
    deaf = open_bus(ignore_rx_error_frames=True)
    try:
        error = can.Message(arbitration_id=0x004, is_error_frame=True, dlc=8,
                            data=bytes(8), is_extended_id=False)
        sender.send(error, timeout=1.0)
        sender.send(can.Message(arbitration_id=0x55, is_extended_id=False, data=b'd'))
        got = [receiver.recv(timeout=RECV_TIMEOUT_S) for _ in range(2)]
        deaf_got = deaf.recv(timeout=RECV_TIMEOUT_S)
    finally:
        for bus in (sender, receiver, deaf):
            bus.shutdown()
    assert got[0].is_error_frame and got[0].arbitration_id == 0x004
    assert not got[1].is_error_frame and got[1].arbitration_id == 0x55
    assert deaf_got.arbitration_id == 0x55 and not deaf_got.is_error_frame


def spin_until(executor, condition, deadline_s, what):
    """Spin ``executor`` until ``condition()`` holds; fail naming ``what`` at the deadline."""
    deadline = time.monotonic() + deadline_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {deadline_s} s waiting for {what}')
        executor.spin_once(timeout_sec=0.05)


def test_rclpy_pub_sub_between_two_participants():
    """A String published by one DDS participant reaches a subscription in another."""
    topic = f'vcan_smoke_{uuid.uuid4().hex[:8]}'
    contexts = [rclpy.context.Context() for _ in range(2)]
    for context in contexts:
        rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=contexts[1])
    try:
        talker = rclpy.create_node('vcan_smoke_talker', context=contexts[0])
        listener = rclpy.create_node('vcan_smoke_listener', context=contexts[1])
        received = []
        listener.create_subscription(String, topic, lambda msg: received.append(msg.data), 10)
        publisher = talker.create_publisher(String, topic, 10)
        executor.add_node(listener)
        spin_until(executor, lambda: publisher.get_subscription_count() > 0, ROS_DEADLINE_S,
                   'discovery of the subscription')
        sent = 0

        def publish_and_check():
            nonlocal sent
            publisher.publish(String(data=f'hello {sent}'))
            sent += 1
            return bool(received)

        spin_until(executor, publish_and_check, ROS_DEADLINE_S, 'a message to arrive')
        assert received[0].startswith('hello ')
        assert int(received[0].split()[1]) < sent
        talker.destroy_node()
        listener.destroy_node()
    finally:
        executor.shutdown()
        for context in contexts:
            context.try_shutdown()

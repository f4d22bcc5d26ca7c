"""tsic-flood (issue 11 item 8): frame lengths, rate, the mix, pacing, bad input, real runs.

The pacing is checked against a fake clock and a fake bus (that one layer alone); the
real runs go over python-can's `virtual` bus in this process and `udp_multicast` (an
interface-local group: nothing leaves the host) from the installed command, with a
receiver counting what arrived.
"""

import collections
import json
import os
import subprocess
import sys
import threading
import time

import can
import pytest

from tsic_ros.exceptions import TransportError
from tsic_ros.hal import codec, e2e
from tsic_ros.hal.codec import Kind
from tsic_ros.tools import flood as flood_tool
from tsic_ros.tools import rig as rig_tool
from tsic_ros.tools.flood import (FloodConfig, FrameSource, SyncClock, flood, frame_bits,
                                  mean_frame_bits, nominal_rate_hz)

FLOOD = os.path.join(os.path.dirname(sys.executable), 'tsic-flood')


# -- frame length, rate ------------------------------------------------------------------

def test_frame_bits_is_the_worst_case_stuffed_length_of_a_standard_frame():
    # Davis et al. 2007, eq. (1) with g = 34: 8s + 47 + floor((33 + 8s) / 4), which for
    # s = 0..8 comes out as 55 + 10 s; 135 bits for 8 bytes is the textbook figure.
    assert [frame_bits(s) for s in range(9)] == [55 + 10 * s for s in range(9)]
    for bad in (-1, 9, 1.0, True):
        with pytest.raises(ValueError):
            frame_bits(bad)


def test_the_rate_is_the_load_over_the_mixes_mean_frame_length():
    own = [55 + 10 * codec.DLC[kind] for kind in Kind]
    own_mean = sum(own) / len(own)
    other_mean = 95.0  # (55 + 135) / 2: lengths 0..8 equally likely
    assert mean_frame_bits(0.0) == pytest.approx(other_mean)
    assert mean_frame_bits(1.0) == pytest.approx(own_mean)
    assert mean_frame_bits(0.5) == pytest.approx((own_mean + other_mean) / 2)
    # 10 % of 1 Mbit/s with only random frames: 1e5 / 95 frames/s.
    assert nominal_rate_hz(0.1, 1_000_000, 0.0) == pytest.approx(1e5 / 95)
    assert nominal_rate_hz(1.0, 500_000, 1.0) == pytest.approx(5e5 / own_mean)
    assert FloodConfig(load=0.1, own_ids=0.5).nominal_rate_hz == pytest.approx(
        1e5 / ((own_mean + other_mean) / 2))


# -- the frames --------------------------------------------------------------------------

N = 18_000


def _frames(**kwargs):
    source = FrameSource(**kwargs)
    return [source.next_frame() for _ in range(N)]


def test_the_own_share_is_on_the_nodes_contract_ids_with_their_lengths():
    node = 7
    frames = _frames(node_id=node, own_ids=0.3, seed=3)
    own = [f for f in frames if f.own]
    # Binomial(N, 0.3): sigma ~ 61 frames; 5 sigma.
    assert abs(len(own) - 0.3 * N) < 5 * (N * 0.3 * 0.7) ** 0.5
    table = codec.node_table(node)
    kinds = collections.Counter(table[f.arbitration_id] for f in own)
    assert set(kinds) == set(Kind)
    assert all(abs(count - len(own) / 6) < 5 * (len(own) / 6) ** 0.5
               for count in kinds.values()), kinds
    assert all(len(f.data) == codec.DLC[table[f.arbitration_id]] for f in own)
    # Random payloads: each byte value turns up (a fixed one would be caught here).
    assert len({b for f in own for b in f.data}) == 256


def test_the_rest_are_random_11_bit_ids_with_random_lengths():
    frames = [f for f in _frames(own_ids=0.3, seed=4) if not f.own]
    ids = [f.arbitration_id for f in frames]
    assert 0 <= min(ids) < 0x20 and 0x7E0 < max(ids) <= 0x7FF
    assert len(set(ids)) > 1900  # of 2048, from ~12 600 draws
    lengths = collections.Counter(len(f.data) for f in frames)
    assert sorted(lengths) == list(range(9))
    assert all(abs(count - len(frames) / 9) < 5 * (len(frames) / 9) ** 0.5
               for count in lengths.values()), lengths
    assert flood_tool.FloodFrame(0x123, bytes(3), False).bits == 85


def test_the_extreme_shares_give_only_one_kind():
    assert all(f.own for f in _frames(own_ids=1.0)[:2000])
    assert not any(f.own for f in _frames(own_ids=0.0)[:2000])


def test_the_seed_fixes_the_sequence():
    assert _frames(seed=11, own_ids=0.5) == _frames(seed=11, own_ids=0.5)
    assert _frames(seed=11, own_ids=0.5)[:100] != _frames(seed=12, own_ids=0.5)[:100]


# -- pacing (a fake clock and bus) -------------------------------------------------------

class FakeTime:
    """A clock that only `sleep` advances, plus the time each send costs, s."""

    def __init__(self, send_cost_s=0.0, stall_at_s=None, stall_s=0.0):
        self.now = 100.0
        self.sleeps = []
        self.send_cost_s = send_cost_s
        self._stall = (100.0 + stall_at_s, stall_s) if stall_at_s is not None else None

    def clock(self):
        return self.now

    def sleep(self, seconds):
        self.sleeps.append((self.now, seconds))
        self.now += seconds
        if self._stall and self.now >= self._stall[0]:
            self.now += self._stall[1]  # the host stalled in this sleep
            self._stall = None


class FakeBus:
    def __init__(self, fake_time, fail_every=0):
        self.sent = []
        self.time = fake_time
        self.fail_every = fail_every
        self.calls = 0

    def send(self, msg, timeout=None):
        self.calls += 1
        self.time.now += self.time.send_cost_s
        if self.fail_every and self.calls % self.fail_every == 0:
            raise can.CanOperationError('Transmit buffer full')
        self.sent.append((self.time.now, msg))


def test_frames_go_out_when_their_bits_are_due_on_1_ms_ticks():
    fake = FakeTime()
    bus = FakeBus(fake)
    config = FloodConfig(load=0.5, duration_s=0.2, own_ids=0.5, seed=5)
    result = flood(bus, config, fake.clock, fake.sleep)
    # Each frame left at the first 1 ms tick at or after its due time, never before it.
    source = FrameSource(config.node_id, config.own_ids, config.seed)
    due_bits = 0
    for t, msg in bus.sent:
        frame = source.next_frame()
        assert (msg.arbitration_id, bytes(msg.data)) == (frame.arbitration_id, frame.data)
        due = 100.0 + due_bits / config.bits_per_s
        assert due - 1e-9 <= t < due + flood_tool.TICK_S + 1e-9
        due_bits += frame.bits
    # The schedule's load: the bits of the frames sent fill 0.2 s at 0.5 Mbit/s, less what
    # fell due in the last tick (its tick is the end) and within one frame.
    assert result.frames_sent == len(bus.sent)
    tick_bits = 0.5e6 * flood_tool.TICK_S
    assert -tick_bits - 135 <= result.bits_sent - 0.5e6 * 0.2 <= 135
    assert result.load == pytest.approx(0.5, abs=(tick_bits + 135) / 0.2 / 1e6)
    assert result.elapsed_s == pytest.approx(0.2)
    assert result.rate_hz == pytest.approx(config.nominal_rate_hz, rel=0.05)
    # It slept to whole ticks from the start (no spinning), about one sleep a tick.
    wakes = [start + s - 100.0 for start, s in fake.sleeps]
    assert all(abs(w * 1000 - round(w * 1000)) < 1e-6 or abs(w - 0.2) < 1e-9 for w in wakes)
    assert 150 <= len(fake.sleeps) <= 201
    assert result.send_failures == 0 and result.skipped_s == 0.0


def test_after_a_stall_it_catches_up_only_the_backlog_and_counts_the_rest():
    stall_s = 0.25
    fake = FakeTime(stall_at_s=0.05, stall_s=stall_s)
    bus = FakeBus(fake)
    result = flood(bus, FloodConfig(load=0.1, duration_s=0.5), fake.clock, fake.sleep)
    # Of the stall, MAX_BACKLOG_S is sent late, back to back; the rest is skipped.
    assert result.skipped_s == pytest.approx(stall_s - flood_tool.MAX_BACKLOG_S, abs=1.5e-3)
    assert result.load == pytest.approx(0.1 * (0.5 - result.skipped_s) / 0.5, rel=0.01)
    times = [t for t, _ in bus.sent]
    burst = [t for t in times if abs(t - times[0] - 0.05 - stall_s) < 1.5e-3]
    assert len(burst) >= 0.9 * flood_tool.MAX_BACKLOG_S * FloodConfig().nominal_rate_hz


def test_a_sender_too_slow_for_the_load_sends_back_to_back_and_says_so():
    fake = FakeTime(send_cost_s=500e-6)  # 2 000 frames/s at most
    bus = FakeBus(fake, fail_every=10)
    result = flood(bus, FloodConfig(load=1.0, duration_s=0.5), fake.clock, fake.sleep)
    assert not fake.sleeps
    assert result.frames_sent + result.send_failures == pytest.approx(1000, abs=2)
    assert result.send_failures == pytest.approx(100, abs=1)
    assert result.rate_hz == pytest.approx(1800, rel=0.01)
    # The schedule it could not keep: all but the frames it tried (a failed one had its
    # slot too) and the backlog it still had at the end.
    source = FrameSource()
    tried_bits = sum(source.next_frame().bits
                     for _ in range(result.frames_sent + result.send_failures))
    assert result.skipped_s == pytest.approx(
        0.5 - tried_bits / 1e6 - flood_tool.MAX_BACKLOG_S, abs=5e-4)  # ~4 frames


# -- the cyclic flood ---------------------------------------------------------------------

def test_a_cyclic_plan_repeats_the_sequence_at_the_load():
    config = FloodConfig(load=0.5, own_ids=0.5, seed=4)
    plan = flood_tool.cyclic_plan(config, sequence=64)
    source = FrameSource(own_ids=0.5, seed=4)
    sequence = [source.next_frame() for _ in range(64)]
    # Every frame of the sequence in one task of its id, in its order there.
    for task in plan:
        assert list(task.frames) == [f for f in sequence
                                     if f.arbitration_id == task.arbitration_id]
    assert sum(len(t.frames) for t in plan) == 64
    # Together they send the sequence's bits every cycle: the load, in bit/s.
    bits_per_s = sum(sum(f.bits for f in t.frames) / (len(t.frames) * t.period_s)
                     for t in plan)
    assert bits_per_s == pytest.approx(0.5e6)
    cycle_s = sum(f.bits for f in sequence) / 0.5e6
    assert all(t.period_s * len(t.frames) == pytest.approx(cycle_s) for t in plan)


def test_a_cyclic_task_holds_no_more_frames_than_the_kernel_takes():
    plan = flood_tool.cyclic_plan(FloodConfig(own_ids=1.0), sequence=3000)
    assert max(len(t.frames) for t in plan) == flood_tool.BCM_MAX_FRAMES
    assert sum(len(t.frames) for t in plan) == 3000
    assert len({t.arbitration_id for t in plan}) == len(Kind)


def test_a_cyclic_flood_on_the_virtual_bus_sends_the_sequence():
    """On the virtual bus python-can's threads run the tasks (the kernel does on
    socketcan, in the vcan guest's test_flood_vcan)."""
    channel = f'tsic-cyclic-{os.getpid()}'
    receiver = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    bus = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    config = FloodConfig(load=0.05, duration_s=0.3, seed=5)
    try:
        result = flood_tool.flood_cyclic(bus, config, sequence=16)
        got = []
        while (msg := receiver.recv(timeout=0.05)) is not None:
            got.append((msg.arbitration_id, bytes(msg.data)))
    finally:
        bus.shutdown()
        receiver.shutdown()
    source = FrameSource(seed=5)
    sequence = {(f.arbitration_id, f.data) for f in (source.next_frame() for _ in range(16))}
    assert got and set(got) <= sequence
    assert result.sender == 'cyclic' and not result.interrupted
    assert result.elapsed_s == pytest.approx(0.3)
    # The schedule: 0.3 s of the load's frames (~140); the threads on a shared host may
    # fall behind it, never ahead.
    assert result.frames_sent == pytest.approx(0.3 * config.nominal_rate_hz, rel=0.15)
    assert 0.5 * result.frames_sent <= len(got) <= result.frames_sent + len(sequence)


# -- loop time (SYNCs on a virtual bus) ---------------------------------------------------

def _sync(counter):
    return can.Message(arbitration_id=codec.SYNC_ID, is_extended_id=False,
                       data=e2e.protect(codec.SYNC_ID, codec.encode_sync(counter)))


@pytest.fixture
def loop_bus():
    """(the flooder's bus, the loop's) on a virtual channel of their own."""
    channel = f'tsic-sync-{os.getpid()}-{time.monotonic_ns()}'
    flooder = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    loop = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    yield flooder, loop
    flooder.shutdown()
    loop.shutdown()


def test_loop_time_counts_the_syncs_read_and_no_forged_one(loop_bus):
    flooder, loop = loop_bus
    loop.send(_sync(0))  # before the clock: not counted
    clock = SyncClock(flooder, 1e-3, idle_s=0.01)
    forged = bytearray(_sync(1).data)
    forged[-1] ^= 0x01
    for msg in (_sync(1), _sync(2),
                can.Message(arbitration_id=codec.SYNC_ID, data=forged, is_extended_id=False),
                can.Message(arbitration_id=codec.SYNC_ID, data=bytes(8), is_extended_id=False),
                can.Message(arbitration_id=codec.feedback_id(1), data=bytes(8),
                            is_extended_id=False),
                _sync(3)):
        loop.send(msg)
    assert clock() == pytest.approx(3e-3)
    assert clock.syncs == 3


def test_a_loop_time_sleep_waits_for_its_syncs_or_an_idle_bus(loop_bus):
    flooder, loop = loop_bus
    clock = SyncClock(flooder, 1e-3, idle_s=0.01)
    for k in range(5):
        loop.send(_sync(k))
    clock.sleep(2e-3)
    assert clock.syncs == 2  # no further than its two periods
    clock.sleep(0.0)
    assert clock.syncs == 3  # at least one
    assert clock() == pytest.approx(5e-3)
    clock.sleep(1e-3)  # nothing comes: back after idle_s
    assert clock.syncs == 5


def test_a_bus_that_cannot_be_read_for_syncs_says_so():
    class Unreadable:  # a fake of the one layer: python-can's bus
        channel_info = 'socketcan channel "vcan9"'

        def recv(self, timeout=None):
            raise can.CanOperationError('Network is down')

    with pytest.raises(TransportError, match='vcan9.*cannot read the SYNCs.*Network is down'):
        SyncClock(Unreadable(), 1e-3)


def test_a_flood_in_loop_time_carries_the_load_per_period_whatever_the_loops_pace(loop_bus):
    flooder, loop = loop_bus
    clock = SyncClock(flooder, 1e-3, idle_s=0.01)
    counter = iter(range(1 << 30))

    def a_period(seconds):  # the loop: one SYNC whenever the flooder waits, any wall pace
        loop.send(_sync(next(counter) & 0xFF))
        clock.sleep(seconds)

    config = FloodConfig(load=0.1, duration_s=0.5, seed=4)
    result = flood(flooder, config, clock=clock, sleep=a_period)
    assert result.clock == 'sync'
    assert result.elapsed_s == pytest.approx(0.5)
    # 10 % of 1 Mbit/s: ~0.92 frames a 1 ms period, on loop time
    assert result.frames_sent == pytest.approx(config.nominal_rate_hz * 0.5, rel=0.1)
    assert 'in loop time' in flood_tool.format_summary(result)


# -- the command line --------------------------------------------------------------------

@pytest.mark.parametrize('argv, option', [
    (['--load', '0'], '--load'),
    (['--load', '1.5'], '--load'),
    (['--load', 'nan'], '--load'),
    (['--load', 'x'], '--load'),
    (['--bitrate', '0'], '--bitrate'),
    (['--duration-s', '-1'], '--duration-s'),
    (['--own-ids', '1.1'], '--own-ids'),
    (['--node-id', '32'], '--node-id'),
    (['--seed', '-3'], '--seed'),
    (['--interface', 'kvaser'], '--interface'),
    (['--interface', 'udp_multicast'], '--channel'),
    (['--interface', 'udp_multicast', '--channel', 'ff02::1'], '--channel'),
    (['--interface', 'udp_multicast', '--channel', '239.0.0.1'], '--channel'),
    (['--port', '5000'], '--port'),
    (['--sync-period-s', '0'], '--sync-period-s'),
    (['--sync-period-s', '0.001', '--cyclic'], '--sync-period-s'),
    (['--unknown'], '--unknown'),
])
def test_bad_input_is_one_line_naming_the_option_and_exit_2(capsys, argv, option):
    assert flood_tool.main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ''
    assert err.count('\n') == 1 and err.startswith('tsic-flood: error: ')
    assert option in err


def test_a_bus_that_cannot_be_opened_is_one_line_and_exit_2():
    proc = subprocess.run([FLOOD, '--interface', 'socketcan', '--channel', 'nosuchcan7',
                           '--duration-s', '0.1'], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert proc.stdout == ''
    assert proc.stderr.count('\n') == 1
    assert proc.stderr.startswith('tsic-flood: error: cannot open CAN bus socketcan:nosuchcan7')


# -- real runs ---------------------------------------------------------------------------

def test_a_flood_on_the_virtual_bus_arrives_frame_for_frame(capsys):
    channel = f'tsic-flood-{os.getpid()}'
    receiver = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    try:
        assert flood_tool.main(['--interface', 'virtual', '--channel', channel,
                                '--load', '0.2', '--duration-s', '0.3', '--seed', '9',
                                '--own-ids', '0.4', '--node-id', '3', '--json']) == 0
        got = []
        while (msg := receiver.recv(timeout=0)) is not None:
            got.append(msg)
    finally:
        receiver.shutdown()
    summary = json.loads(capsys.readouterr().out)
    assert summary['frames_sent'] == len(got) > 0
    assert summary['send_failures'] == 0
    source = FrameSource(node_id=3, own_ids=0.4, seed=9)
    expected = [source.next_frame() for _ in got]
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == \
        [(f.arbitration_id, f.data) for f in expected]
    assert not any(m.is_extended_id or m.is_remote_frame for m in got)
    assert summary['own_frames'] == sum(f.own for f in expected)
    # 0.2 · 1e6 / ~110 bits ≈ 1 800 frames/s for 0.3 s: a shared host may stall, so only
    # that it paced (no more than the schedule allows) and got most of it out.
    assert 0.7 * summary['target_rate_hz'] * 0.3 < len(got) <= \
        summary['target_rate_hz'] * 0.3 * 1.1
    assert summary['load'] <= 0.2 * 1.01


def test_the_command_over_udp_multicast_is_received_by_another_bus():
    group, port = rig_tool.multicast_group(), rig_tool.free_port()
    receiver = can.Bus(interface='udp_multicast', channel=group, port=port,
                       ignore_config=True)
    got = []
    done = threading.Event()

    def receive():
        while not done.is_set():
            msg = receiver.recv(timeout=0.05)
            if msg is not None:
                got.append((msg.arbitration_id, bytes(msg.data)))

    thread = threading.Thread(target=receive)
    thread.start()
    try:
        proc = subprocess.run([FLOOD, '--interface', 'udp_multicast', '--channel', group,
                               '--port', str(port), '--load', '0.1', '--duration-s', '1.0',
                               '--seed', '21', '--json'], capture_output=True, text=True,
                              timeout=60)
        # Datagrams on the loopback take microseconds; allow the receiver a moment.
        sent = json.loads(proc.stdout)['frames_sent'] if proc.returncode == 0 else 0
        deadline = time.monotonic() + 5.0
        while len(got) < sent and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        done.set()
        thread.join()
        receiver.shutdown()
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary['interface'] == 'udp_multicast' and summary['channel'] == group
    assert summary['frames_sent'] == len(got)
    source = FrameSource(seed=21)
    assert got == [(f.arbitration_id, f.data) for f in
                   (source.next_frame() for _ in got)]
    assert summary['load'] == pytest.approx(0.1, rel=0.1)
    assert summary['rate_hz'] == pytest.approx(summary['target_rate_hz'], rel=0.1)

"""A flood of random frames on the controller's vcan0 bus, from a third process (issue 11,
item 8): plant and controller as processes, `tsic-flood` as another.

The controller runs in lockstep (`free_run`), as in test_loop_vcan: the guest's loop
runs some tens of cycles per wall second, so a flood paced on the wall clock would be many
frames per loop cycle here. The 10 % flood is paced in loop time instead (`tsic-flood
--sync-period-s 0.001`: a SYNC read is 1 ms of schedule), so that it is what a real 1 kHz
loop sees, ~0.9 frames a cycle, however fast the guest's loop runs; the test prints the
ratio. A move of the joint (out and back) runs three times at 10 %: without the flood,
during it, after it. Then the bus at 100 %: vcan has no bitrate, so a token
bucket (`tc`'s tbf, :class:`ShapedBus`) gives vcan0 the capacity of a 1 Mbit/s bus in
loop time, and the flooder offers more than that; the joint must fault and recover.

Every wait is a condition with a timeout (the guest is ~17x slower than the host).
"""

import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest
import yaml
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from tsic_ros.tools.flood import frame_bits

from nodes_over_vcan import BIN, CHANNEL, ROOT, NodesOverVcan

NODE_ID = 1
# Out to MOVE_RAD and back, each leg a quintic of LEG_S (loop time, s): peak 1.9 rad/s.
# Short: the guest's loop runs 20-40 cycles per wall second, slower under a flood.
MOVE_RAD = 0.1
LEG_S = 0.1
# A move starts this much loop time after it is published, and is judged until
# SETTLE_S after its end (the joint in position again).
LEAD_S = 0.05
SETTLE_S = 0.05
# The flood's own cap, s (loop time when paced by SYNC); the test ends it (SIGINT) once the
# move it covers is over.
FLOOD_CAP_S = 120.0
FLOOD_SEED = 8
# The full-load flood, wall s (its own --duration-s).
FULL_LOAD_S = 5.0
# What the controller counts a frame it does not believe as (drive.LinkCounters and
# transport.TransportCounters), and the names the E2E work on main may add.
BAD_FRAME_KEYS = ('unknown_id', 'bad_dlc', 'foreign', 'stale', 'duplicate', 'invalid')
BAD_FRAME_MARKERS = ('crc', 'e2e', 'implausible')


def controller_control():
    with open(os.path.join(ROOT, 'config', 'controller.yaml'), encoding='utf-8') as stream:
        return yaml.safe_load(stream)['controller']['ros__parameters']['control']


class FloodRun(NodesOverVcan):
    """`tsic-plant`, `tsic-controller` on socketcan, a probe node here, `tsic-flood`s."""

    def __init__(self, domain_id):
        can = {'can.node_id': NODE_ID}
        # The internals every cycle (the torque of each cycle is judged); the other topics
        # rarely: nobody here reads them, and publishing costs the guest's loop most.
        # A reply timeout far above the guest's cycle (~20 ms) but short enough that ten
        # missed replies (loop.max_missed_cycles) take seconds, not ten (1 s by default).
        super().__init__(domain_id, 'vcan_flood_probe',
                         plant={**can, 'publish_clock': False, 'publish_every': 1000},
                         controller={**can, 'loop.mode': 'free_run',
                                     'loop.reply_timeout_s': 0.25,
                                     'publish.joint_states_every': 100,
                                     'publish.torque_sensor_every': 100,
                                     'publish.external_torque_every': 100})
        self.traj_pub = self.node.create_publisher(
            JointTrajectory, '/controller/joint_trajectory', 10)
        self._baseline = None

    def start_controller(self):
        super().start_controller()
        self.spin_until(lambda: len(self.states) > 5, 'the controller to run')

    def move(self, what):
        """Out to MOVE_RAD and back, from the command in force (at rest at 0); returns the
        states from its start to SETTLE_S after its end."""
        start = self.now() + LEAD_S + 0.5e-3  # half a period off the cycle grid
        msg = JointTrajectory()
        msg.joint_names = ['tsic_joint']
        for t, p in ((LEG_S, MOVE_RAD), (2 * LEG_S, 0.0)):
            point = JointTrajectoryPoint(positions=[p], velocities=[0.0])
            point.time_from_start.sec = int(t)
            point.time_from_start.nanosec = int(round((t - int(t)) * 1e9))
            msg.points.append(point)
        msg.header.stamp.sec = int(start)
        msg.header.stamp.nanosec = int(round((start - int(start)) * 1e9))
        first = len(self.states)
        self.traj_pub.publish(msg)
        end = start + 2 * LEG_S + SETTLE_S
        self.spin_until(lambda: self.now() >= end, what)
        return [s for s in self.states[first:] if start <= s['t'] <= end]

    def baseline(self):
        """The move without a flood, once for the module: (its states, loop cycles per
        wall second during it)."""
        if self._baseline is None:
            wall0 = time.monotonic()
            states = self.move('the move without the flood')
            self._baseline = states, loop_rate_hz(states, time.monotonic() - wall0)
        return self._baseline

    def flood(self, load, bitrate=1_000_000, own_ids=0.5, duration_s=FLOOD_CAP_S,
              cyclic=False, sync_period_s=None):
        """Start `tsic-flood` on the bus (its JSON summary on stdout); `cyclic`: the
        kernel sends it; `sync_period_s`: paced in loop time."""
        proc = subprocess.Popen(
            [os.path.join(BIN, 'tsic-flood'), '--interface', 'socketcan', '--channel',
             CHANNEL, '--load', str(load), '--bitrate', str(bitrate), '--own-ids',
             str(own_ids), '--node-id', str(NODE_ID), '--duration-s', str(duration_s),
             '--seed', str(FLOOD_SEED), '--json'] + ['--cyclic'] * cyclic
            + ['--sync-period-s', str(sync_period_s)] * (sync_period_s is not None),
            env=self.env,
            cwd=ROOT, stdout=subprocess.PIPE, text=True)
        self.procs.append(proc)
        return proc

    def stop_flood(self, proc, wait=False):
        """End the flood (SIGINT: it prints what it sent; `wait`: let it end by its
        --duration-s); its summary."""
        if proc not in self.procs:
            return None
        self.procs.remove(proc)
        if not wait:
            proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
        # -2: killed by the SIGINT before Python had its handler (still starting).
        assert proc.returncode in (0, 130), f'tsic-flood exited with {proc.returncode}'
        assert out, 'tsic-flood printed no summary: stopped before it flooded?'
        return json.loads(out)


def tracking(states):
    """(RMSE, largest |error|) of θcmd − θl over `states`, rad."""
    err = np.array([s['theta_cmd_rad'] - s['theta_l_rad'] for s in states])
    return float(np.sqrt(np.mean(err ** 2))), float(np.max(np.abs(err)))


def final_error(states):
    """|θcmd − θl| at the end of a move's window, rad."""
    return abs(states[-1]['theta_cmd_rad'] - states[-1]['theta_l_rad'])


def bad_frames(values):
    """The controller's count of frames it did not believe, from its /diagnostics."""
    keys = [k for k in values if k in BAD_FRAME_KEYS
            or any(marker in k for marker in BAD_FRAME_MARKERS)]
    return sum(int(values[k]) for k in keys), {k: int(values[k]) for k in keys}


def flood_seen(values):
    """Frames with ids outside the contract the controller counted: only a flood makes
    them here (a late reply of the guest's slow plant counts as stale, which is not)."""
    return int(values['unknown_id'])


def peak_torque(states):
    """The largest |τm|, N·m; NaN if one was not finite (max() would drop a later NaN)."""
    return float(np.max(np.abs([s['tau_m_nm'] for s in states]), initial=0.0))


@pytest.fixture(scope='module')
def run():
    flood_run = FloodRun(60 + os.getpid() % 40)
    try:
        flood_run.start_controller()
        print(f'\nflood over interface=socketcan channel={CHANNEL}', flush=True)
        yield flood_run
    finally:
        flood_run.close()


def loop_rate_hz(states, wall_s):
    """Loop cycles per wall second over `states` that took `wall_s` (1 kHz loop time)."""
    return (states[-1]['t'] - states[0]['t']) * 1e3 / wall_s


def describe_flood(summary, cycles, wall_s):
    """One line: what the flooder achieved, and the loop's `cycles` in `wall_s` under it."""
    unit = 'loop s' if summary['clock'] == 'sync' else 's'
    return (f'{summary["frames_sent"]} frames ({summary["own_frames"]} own) in '
            f'{summary["elapsed_s"]:.1f} {unit}: {summary["rate_hz"]:.0f} frames/{unit} '
            f'(target '
            f'{summary["target_rate_hz"]:.0f}), load {100 * summary["load"]:.1f} % of '
            f'{summary["bitrate"] / 1e3:g} kbit/s, {summary["send_failures"]} send failures, '
            f'{summary["skipped_s"]:.2f} s skipped; loop {cycles / wall_s:.0f} cycles/s under '
            f'it: {frames_per_cycle(summary, cycles, wall_s):.2f} frames a cycle')


def frames_per_cycle(summary, cycles, wall_s):
    """The flood's frames per loop cycle: its rate over the loop's under it (a flood paced
    by SYNC counts its rate in loop time, 1 ms a cycle)."""
    if summary['clock'] == 'sync':
        return summary['rate_hz'] * 1e-3
    return summary['rate_hz'] * wall_s / max(cycles, 1)


def link_figures(values):
    keys = ('loop_rate_hz', 'missed_feedback', 'timeouts', 'stale', 'foreign', 'invalid',
            'unknown_id', 'bad_dlc', 'rx', 'send_failures', 'tx_errors')
    return {k: values.get(k) for k in keys}


def test_a_10_percent_flood_is_counted_and_the_joint_tracks_through_it(run):
    """10 % of a 1 Mbit/s bus in loop time: 0.9 frames per 1 ms cycle, as on a real bus.

    In lockstep the bus load that matters is per control period, so the flooder keeps its
    schedule on the SYNCs it reads (1 ms each). (At 10 % of 1 Mbit/s on the wall clock,
    ~900 frames/s, 20 frames a cycle here, the guest's plant and controller could not read
    the bus fast enough: the loop fell to ~1 cycle/s. A wall-clock rate scaled to the loop's
    rate before the flood gave 0.46 frames a cycle once, when the guest's loop then ran
    twice as fast as before it: the host's load had changed.)
    """
    tau_max = float(controller_control()['tau_m_max_nm'])
    without, rate = run.baseline()
    before = run.latest_diagnostics(time.monotonic())
    base = flood_seen(before[3])
    proc = run.flood(0.1, sync_period_s=1e-3)
    try:
        # The move once the controller has seen the flood (a bad frame counted).
        flood_wall = time.monotonic()
        run.spin_until(lambda: flood_seen(run.latest_diagnostics(flood_wall)[3]) > base,
                       'the flood to reach the controller')
        flood_loop, seen_wall = run.now(), time.monotonic()
        during = run.move('the move during the flood')
    finally:
        summary = run.stop_flood(proc)
    flood_cycles, flood_wall = (run.now() - flood_loop) * 1e3, time.monotonic() - seen_wall
    after = run.move('the move after the flood')
    # After the move: every frame of the flood has been read by then.
    after_flood = run.latest_diagnostics(time.monotonic())
    faults = [s for s in run.states if s['fault']]
    levels = {level for _, level, _, _ in run.diagnostics}
    counted, detail = bad_frames(after_flood[3])
    before_detail = bad_frames(before[3])[1]
    delta = {k: v - before_detail.get(k, 0) for k, v in detail.items()}
    rms = {name: tracking(states) for name, states in
           (('without', without), ('during', during), ('after', after))}
    peaks = {name: peak_torque(states) for name, states in
             (('without', without), ('during', during), ('after', after))}
    print(f'10 % flood (loop {rate:.0f} cycles/s without it): '
          + describe_flood(summary, flood_cycles, flood_wall), flush=True)
    print(f'  bad frames counted {sum(delta.values())}: {delta}', flush=True)
    print(f'  link before {link_figures(before[3])}, after {link_figures(after_flood[3])}',
          flush=True)
    print('  tracking RMSE / max |e| (rad): ' + ', '.join(
        f'{name} {r:.2e} / {m:.2e}' for name, (r, m) in rms.items())
        + f'; final |e| without {final_error(without):.2e}, after {final_error(after):.2e}',
        flush=True)
    print('  peak |tau_m| (N·m): ' + ', '.join(f'{n} {p:.3f}' for n, p in peaks.items())
          + f' (limit {tau_max})', flush=True)
    assert not faults, f'faulted: {run.diagnostics[-1][2]}'
    assert levels <= {0, 1}, [m for _, lv, m, _ in run.diagnostics if lv > 1]
    assert summary['send_failures'] == 0
    # A real 1 kHz loop sees 0.9 a cycle. A guest too slow to send them (on a busy host a
    # wall-paced flooder skipped half its schedule) would show here.
    assert summary['clock'] == 'sync'
    assert frames_per_cycle(summary, flood_cycles, flood_wall) > 0.5
    # Every frame the flood sent was read and counted as not believed (a few of the own
    # ids may pass as what they claim; before the E2E protection far more would).
    assert sum(delta.values()) >= 0.95 * summary['frames_sent'], delta
    assert delta['unknown_id'] > 0.3 * summary['frames_sent']
    assert max(peaks.values()) <= tau_max + 1e-9
    assert sum(abs(s['theta_cmd_rad']) > 1e-6 for s in during) > 150  # moved in the flood
    for name in ('during', 'after'):
        assert rms[name][0] <= 1.2 * rms['without'][0] + 1e-4, (name, rms)
        assert rms[name][1] <= 1.2 * rms['without'][1] + 2e-4, (name, rms)
    # No bound on the final error alone: the first move starts from rest at 0, the later
    # ones from where the one before left the joint in the backlash (up to 10 mrad off).


# A classical CAN frame in a SocketCAN socket buffer (struct can_frame), bytes: what the
# kernel's traffic control counts per frame, whatever its DLC.
CAN_MTU = 16
# The transmit queue of a SocketCAN interface (txqueuelen of can0), frames.
TX_QUEUE_FRAMES = 10
# The bucket holds a few frames: what a bus in arbitration lets through back to back.
BURST_FRAMES = 4
# The flood runs until the fault, at most this long, wall s. The nodes still put most of
# their frames on the bus (the controller lost 224 of ~1 600 sends in one run): the kernel's
# flood comes in bursts in the guest, and between them the queue has room. So the fault
# waits for loop.max_missed_cycles misses in a row: 30 and 45 s into the flood in two
# runs, ~800 cycles, as if at random; 240 s leaves a margin of about e^-6.
FULL_LOAD_CAP_S = 240.0
# Loop time the joint stays faulted under the flood before the flood ends, s.
FAULTED_HOLD_S = 0.02
# What a full bus may be named for: the replies lost; the drive's watchdog, its torque
# commands lost; its heartbeat lost.
SILENT_REASONS = ('drive silent', 'drive answers stale', 'drive fault: command_timeout',
                  'drive heartbeat lost')


class ShapedBus:
    """vcan with a bus's capacity: a token bucket (`tc` qdisc tbf) on `channel` passes
    `frames_per_s` and queues TX_QUEUE_FRAMES more, as a real interface's transmit queue
    does while the bus is busy; a frame sent to a full queue fails (ENOBUFS), for the
    flooder and the nodes alike. vcan delivers a frame to the other sockets when it is
    queued, so this emulates a full bus's lost frames, not its delay.
    """

    def __init__(self, channel, frames_per_s):
        self.channel = channel
        self.frames_per_s = frames_per_s
        rate_bit_s = int(frames_per_s * CAN_MTU * 8)
        subprocess.run(['tc', 'qdisc', 'replace', 'dev', channel, 'root', 'tbf',
                        'rate', f'{rate_bit_s}bit', 'burst', str(BURST_FRAMES * CAN_MTU),
                        'limit', str(TX_QUEUE_FRAMES * CAN_MTU)], check=True)

    def stats(self):
        """(frames passed, frames dropped) since the bucket was put on."""
        out = subprocess.run(['tc', '-s', '-j', 'qdisc', 'show', 'dev', self.channel],
                             check=True, capture_output=True, text=True).stdout
        (qdisc,) = [q for q in json.loads(out) if q.get('kind') == 'tbf']
        return int(qdisc['packets']), int(qdisc['drops'])

    def close(self):
        subprocess.run(['tc', 'qdisc', 'del', 'dev', self.channel, 'root'], check=True)


def test_a_flood_past_the_bus_capacity_faults_the_joint_and_it_recovers(run):
    """100 %: a bus that carries no more than 1 Mbit/s in loop time (the 10 % flood's bus)
    at the loop's rate before the flood, and a flood of 1 Mbit/s on the wall clock, sent by
    the kernel (`--cyclic`: Python in the guest sends ~300 frames/s, about the bus's
    capacity, and the nodes lost only a few of their frames to it). As on a real interface
    whose transmit queue a flooding process keeps full, the nodes' own frames are lost with
    the flood's, replies go missing, and the controller must fault (`drive silent` or stale; the
    drive's watchdog, which misses the torque commands, may name it first), hold the
    torque at zero while faulted, keep publishing the joint, and, once the flood is over,
    leave the fault by `~/reset_fault` and track as before on the same vcan.
    """
    tau_max = float(controller_control()['tau_m_max_nm'])
    if run.states[-1]['fault']:  # left faulted by the test before: start from a clean loop
        run.recover('a clean start')
        run.move('a move after the reset')
    without, rate = run.baseline()
    # 1 Mbit/s in loop time, in worst-case 8-byte frames: the contract's own frames (SYNC,
    # TORQUE_CMD, FEEDBACK, TORQUE_SENSOR a cycle, ~4 of its 7.4) fill about half of it.
    capacity = 1e6 * rate / 1e3 / frame_bits(8)
    bus = ShapedBus(CHANNEL, capacity)
    try:
        before = run.latest_diagnostics(time.monotonic())
        first = len(run.states)
        proc = run.flood(1.0, duration_s=FULL_LOAD_CAP_S, cyclic=True)
        try:
            start_wall = time.monotonic()
            run.spin_until(lambda: flood_seen(run.latest_diagnostics(start_wall)[3])
                           > flood_seen(before[3]), 'the flood to reach the controller')
            arrived = run.diagnostics[-1]
            # The bus alone, with the nodes' own frames, faulted nothing.
            assert arrived[1] in (0, 1), (arrived[2], link_figures(arrived[3]), bus.stats())
            start_wall = time.monotonic()
            run.spin_until(lambda: run.states[-1]['fault'], 'the fault under the flood',
                           timeout_s=FULL_LOAD_CAP_S)
            detect_wall, detect_loop = time.monotonic(), run.now()
            run.spin_until(lambda: run.now() >= detect_loop + FAULTED_HOLD_S,
                           'the joint published while faulted')
            fault_diag = run.latest_diagnostics(detect_wall)
        finally:
            summary = run.stop_flood(proc)
        flooded = run.states[first:]
        passed, dropped = bus.stats()
        detected = next(i for i, s in enumerate(flooded) if s['fault'])
        after_detection = flooded[detected:]
        # The flood is over: the reset is refused while the drive is still silent.
        run.recover('the reset after the flood')
        recovered_diag = run.latest_diagnostics(time.monotonic())
        _, dropped_after = bus.stats()
    finally:
        bus.close()
    # The move after the recovery, on the same vcan without the bucket: it passes 1 Mbit/s
    # in loop time only at the baseline's cycles per wall second, and a guest that runs
    # faster after the flood than during the baseline (the host less busy) would see the
    # bucket drop the nodes' own frames (half of 1 Mbit/s in loop time), which no real bus
    # at that load does.
    after = run.move('the move after the recovery')
    rms = {'without': tracking(without), 'after': tracking(after)}
    peak_after_detection = peak_torque(after_detection)
    print(f'100 % flood on a bus of {capacity:.0f} frames/s (1 Mbit/s at the loop\'s '
          f'{rate:.0f} cycles/s): the kernel was to send {summary["frames_sent"]} frames in '
          f'{summary["elapsed_s"]:.1f} s ({summary["rate_hz"]:.0f}/s); the bus passed '
          f'{passed} frames of all senders, dropped {dropped}; fault after '
          f'{detect_wall - start_wall:.1f} s wall, {len(flooded[:detected])} cycles: '
          f'{fault_diag[2]}', flush=True)
    print(f'  link at the fault {link_figures(fault_diag[3])}; peak |tau_m| after detection '
          f'{peak_after_detection:.3g} N·m over {len(after_detection)} cycles; after the '
          f'reset: {recovered_diag[2]}; dropped after it {dropped_after - dropped}', flush=True)
    print('  tracking RMSE / max |e| (rad): '
          + ', '.join(f'{n} {r:.2e} / {m:.2e}' for n, (r, m) in rms.items()), flush=True)
    # The flood offered more than the bus carries, and frames were lost.
    assert summary['rate_hz'] > 2 * capacity and dropped > 0
    # A fault of the bus's making, not a forged frame believed.
    assert fault_diag[1] == 2 and fault_diag[2].startswith(SILENT_REASONS), fault_diag[2]
    assert len(after_detection) > 1 and peak_after_detection == 0.0
    assert all(s['fault'] for s in after_detection)
    assert max(peak_torque(flooded), peak_torque(after)) <= tau_max + 1e-9
    assert recovered_diag[1] in (0, 1), recovered_diag[2]
    assert not any(s['fault'] for s in after)
    assert rms['after'][0] <= 1.2 * rms['without'][0] + 1e-4, rms
    assert rms['after'][1] <= 1.2 * rms['without'][1] + 2e-4, rms

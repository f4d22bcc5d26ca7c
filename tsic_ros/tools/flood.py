"""`tsic-flood`: random CAN frames on a bus at a set bus load, for a set time (issue 11, 8).

    tsic-flood [--interface socketcan|udp_multicast|virtual] [--channel CH] [--port P]
               [--load FRACTION] [--bitrate BIT/S] [--duration-s S]
               [--own-ids FRACTION] [--node-id N] [--seed N] [--cyclic | --sync-period-s S]
               [--json]

A share `--own-ids` of the frames is on the contract's own ids of node `--node-id` (SYNC,
FEEDBACK, TORQUE_SENSOR, TORQUE_CMD, DRIVE_STATUS, EMCY, one of them at random) with a
random payload of the length the contract gives it; the rest have a random 11-bit id
(any of the 2048, so now and then a contract id too), a random length 0..8 and a random
payload. `--seed` fixes the sequence of frames, whatever the timing.

The load is a share of `--bitrate` (default 1 Mbit/s): each frame takes its worst-case
length in bits on a classical CAN bus (:func:`frame_bits`), and frame k is due when the
bits of the frames before it fill `load x bitrate` bit/s. Python cannot sleep 125 us
reliably (SPEC section 9: `time.sleep` overshoots by 60-90 us, a shared VM stalls for up
to ~90 ms), so the flooder sleeps to 1 ms ticks and sends every frame due by then in a
batch; after a stall it catches up at most MAX_BACKLOG_S (0.1 s) of frames, back to
back, and counts the schedule it skipped beyond that. The summary says what it
achieved: frames sent, rate, load against the bitrate, send failures.

vcan and udp_multicast have no bitrate and no arbitration: the load is then what a real
bus at `--bitrate` would carry, and a sender that cannot keep up (`--load 1` in the QEMU
guest) sends back to back, as fast as it can; the achieved rate says how fast that was.

`--sync-period-s S` paces the flood in loop time instead of wall time: each SYNC the
flooder reads on the bus (id 0x080, its CRC right: not a forged one) is S seconds of
schedule, and `--duration-s` and the summary's rates are in that time too
(:class:`SyncClock`). A loop in lockstep with a slow plant (the QEMU guest's runs tens of
cycles per wall second) then carries the load a real bus carries per period, whatever its
rate, and however that rate changes during the flood.

`--cyclic` hands the flood to python-can's cyclic tasks instead (:func:`flood_cyclic`):
the first CYCLIC_SEQUENCE frames of the seed, sent over and over at the load's rate. On
socketcan the kernel's broadcast manager (CAN_BCM) sends them, so the rate is not bound
by Python: in the QEMU guest Python sent ~300 frames/s, the kernel ~7 300 of a 1 Mbit/s
bus's 9 000. The kernel does not say which frames a full transmit queue refused: the
summary counts the schedule (`send_failures` 0); `tc -s qdisc` has the drops.

udp_multicast: `--channel` must be an interface-local IPv6 group (ff11::/16, as
`tsic-rig` uses), so that no frame leaves the host. Exit status: 0 after the flood, 1 if
no frame could be sent, 2 on bad input (one line naming the option), 130 on Ctrl-C (the
summary of what was sent is still printed).
"""

import argparse
import dataclasses
import json
import math
import random
import sys
import time
from typing import Dict, Iterator, NamedTuple, Tuple

from tsic_ros.console import ArgumentParser, EXIT_INTERRUPTED, run_cli
from tsic_ros.exceptions import TransportError
from tsic_ros.hal import codec, e2e
from tsic_ros.hal.codec import Kind

__all__ = ['CYCLIC_SEQUENCE', 'CyclicTask', 'DEFAULT_BITRATE', 'FloodConfig', 'FloodFrame',
           'FloodResult', 'FrameSource', 'INTERFACES', 'MAX_BACKLOG_S', 'PROG', 'SyncClock',
           'TICK_S', 'cyclic_plan', 'flood', 'flood_cyclic', 'format_summary', 'frame_bits',
           'main', 'mean_frame_bits', 'nominal_rate_hz', 'open_bus', 'own_frame_ids',
           'parse_args']

PROG = 'tsic-flood'
INTERFACES = ('socketcan', 'udp_multicast', 'virtual')
DEFAULT_BITRATE = 1_000_000
TICK_S = 1e-3
"""The pacing grid, s: frames due by a tick go out together at that tick."""
MAX_BACKLOG_S = 0.1
"""At most this much schedule is caught up after a stall, s; the rest is skipped. The QEMU
guest wakes a sleeper tens of ms late as a matter of course (at 10 ms, a third of a
flood's schedule there was skipped); a hypervisor stall of ~90 ms is still caught up."""
EXIT_NOTHING_SENT = 1
CYCLIC_SEQUENCE = 512
"""Frames of the seed's sequence a `--cyclic` flood repeats."""
BCM_MAX_FRAMES = 256
"""Frames one task of the kernel's broadcast manager holds (MAX_NFRAMES of af_can's bcm)."""
MAX_DLC = 8
ID_COUNT = 0x800  # 11-bit identifiers


# -- frame length and rate ----------------------------------------------------------------

def frame_bits(dlc: int) -> int:
    """Worst-case length of a classical CAN data frame with an 11-bit id, bits.

    From K. Tindell, A. Burns, A. Wellings, "Calculating Controller Area Network (CAN)
    message response times", Control Eng. Practice 3(8), 1995, as corrected in R. Davis,
    A. Burns, R. Bril, J. Lukkien, "Controller Area Network (CAN) schedulability analysis:
    refuted, revisited and revised", Real-Time Systems 35(3), 2007, eq. (1):
    `8·s + g + 13 + floor((g + 8·s − 1) / 4)` with g = 34 for standard ids.
    The 34 + 8·s bits from SOF to the CRC (SOF 1, id 11, RTR 1, IDE 1, r0 1, DLC 4, data
    8·s, CRC 15) are stuffed, worst case one bit after every 4 after the first 5; the
    13 after them are not (CRC delimiter 1, ACK slot 1, ACK delimiter 1, EOF 7, IFS 3).
    0 bytes: 55 bits, 8 bytes: 135 bits.

    :param dlc: data bytes, 0..8
    """
    if isinstance(dlc, bool) or not isinstance(dlc, int) or not 0 <= dlc <= MAX_DLC:
        raise ValueError(f'dlc {dlc!r} is not an integer in 0..{MAX_DLC}')
    stuffed = 34 + 8 * dlc
    return stuffed + 13 + (stuffed - 1) // 4


_BITS = tuple(frame_bits(n) for n in range(MAX_DLC + 1))


def own_frame_ids(node_id: int) -> Tuple[Tuple[int, int], ...]:
    """(arbitration id, DLC) of every message of the contract for node `node_id`.

    :raises ConfigError: for an invalid node id.
    """
    return tuple((codec.frame_id(kind, node_id), codec.DLC[kind]) for kind in Kind)


def mean_frame_bits(own_ids: float, node_id: int = 1) -> float:
    """Expected worst-case bits per frame of the mix: own ids (each kind equally likely,
    its DLC) with probability `own_ids`, else a length uniform in 0..8."""
    own = own_frame_ids(node_id)
    own_bits = sum(_BITS[dlc] for _, dlc in own) / len(own)
    other_bits = sum(_BITS) / len(_BITS)
    return own_ids * own_bits + (1.0 - own_ids) * other_bits


def nominal_rate_hz(load: float, bitrate: int, own_ids: float, node_id: int = 1) -> float:
    """Frames per second of `load` (a share of `bitrate`, bit/s): load·bitrate / bits per
    frame, with the mix's expected worst-case frame length (:func:`mean_frame_bits`)."""
    return load * bitrate / mean_frame_bits(own_ids, node_id)


# -- the frames ---------------------------------------------------------------------------

class FloodFrame(NamedTuple):
    """One random frame: its 11-bit id, its data and whether it is one of the own ids."""

    arbitration_id: int
    data: bytes
    own: bool

    @property
    def bits(self) -> int:
        """Worst-case length on the bus, bits (:func:`frame_bits`)."""
        return _BITS[len(self.data)]


class FrameSource:
    """The flood's frames, the same sequence for the same seed, node id and mix.

    :param node_id: the node whose contract ids get the share `own_ids`
    :param own_ids: share of frames on those ids, 0..1
    :param seed: seed of the sequence
    """

    def __init__(self, node_id: int = 1, own_ids: float = 0.5, seed: int = 0) -> None:
        self.own = own_frame_ids(node_id)
        self.own_ids = own_ids
        self._rng = random.Random(seed)

    def next_frame(self) -> FloodFrame:
        rng = self._rng
        if rng.random() < self.own_ids:
            arbitration_id, length = self.own[rng.randrange(len(self.own))]
            return FloodFrame(arbitration_id, rng.randbytes(length), True)
        length = rng.randrange(MAX_DLC + 1)
        return FloodFrame(rng.randrange(ID_COUNT), rng.randbytes(length), False)

    def __iter__(self) -> Iterator[FloodFrame]:
        while True:
            yield self.next_frame()


# -- configuration and result -------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class FloodConfig:
    """What to flood with: load (share of `bitrate`, bit/s), `duration_s` (s), the share
    of own ids of `node_id`, the seed."""

    load: float = 0.1
    bitrate: int = DEFAULT_BITRATE
    duration_s: float = 5.0
    own_ids: float = 0.5
    node_id: int = 1
    seed: int = 0

    @property
    def bits_per_s(self) -> float:
        return self.load * self.bitrate

    @property
    def nominal_rate_hz(self) -> float:
        """Frames/s the load means for this mix (:func:`nominal_rate_hz`)."""
        return nominal_rate_hz(self.load, self.bitrate, self.own_ids, self.node_id)


@dataclasses.dataclass(frozen=True)
class FloodResult:
    """What a flood achieved (rates per wall second of `elapsed_s`)."""

    frames_sent: int
    own_frames: int
    """Of them, on the contract's own ids of the node."""
    send_failures: int
    bits_sent: int
    """Their worst-case length, bits."""
    elapsed_s: float
    skipped_s: float
    """Schedule given up after stalls longer than MAX_BACKLOG_S, s."""
    bitrate: int
    target_load: float
    target_rate_hz: float
    interrupted: bool = False
    sender: str = 'python'
    """'python' (paced here) or 'cyclic' (python-can's cyclic tasks: the kernel's on
    socketcan); a cyclic flood counts its schedule, not what the bus took."""
    clock: str = 'wall'
    """What `elapsed_s` and the rates are counted in: 'wall' s, or 'sync' (loop time:
    the SYNCs read, :class:`SyncClock`)."""

    @property
    def rate_hz(self) -> float:
        """Frames sent per second."""
        return self.frames_sent / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def load(self) -> float:
        """Bits sent per second over the bitrate: the bus load they make at `bitrate`."""
        return self.bits_sent / self.elapsed_s / self.bitrate if self.elapsed_s > 0 else 0.0

    def as_dict(self) -> Dict[str, object]:
        out = dataclasses.asdict(self)
        out.update(rate_hz=self.rate_hz, load=self.load)
        return out


def format_summary(result: FloodResult) -> str:
    """The one-line summary."""
    r = result
    line = (f'{PROG}: {r.frames_sent} frames ({r.own_frames} on own ids) in '
            f'{r.elapsed_s:.2f} s: {r.rate_hz:.0f} frames/s (target {r.target_rate_hz:.0f}), '
            f'load {100 * r.load:.1f} % of {r.bitrate / 1e6:g} Mbit/s (target '
            f'{100 * r.target_load:.1f} %), {r.send_failures} send failures')
    if r.skipped_s > 0:
        line += f', {r.skipped_s:.3f} s of schedule skipped after stalls'
    if r.sender != 'python':
        line += f', sent by {r.sender} tasks (the schedule: refusals are not known)'
    if r.clock == 'sync':
        line += ', in loop time (s of SYNCs read)'
    return line + (', interrupted' if r.interrupted else '')


# -- the flood ----------------------------------------------------------------------------

class SyncClock:
    """Loop time read off the bus: `period_s` for each SYNC (id 0x080, DLC 2, its E2E CRC
    right, so that a flood's forged SYNCs do not count but 1 in 256) read from `bus`. A
    clock for :func:`flood` (`clock=c, sleep=c.sleep`). What the bus held before is dropped.
    On socketcan the kernel passes the SYNC id only; on the other interfaces every frame is
    read here (python-can would filter them itself, and its `recv(0)` returns None at the
    first frame it drops, with more waiting).

    :param bus: an open :class:`can.BusABC` (the flooder's own: it reads what others send)
    :param period_s: loop time per SYNC, s (the loop's period: 1e-3 at 1 kHz)
    :param idle_s: wall s a sleep waits for a SYNC before it returns anyway
    :raises TransportError: (from every method) if the bus cannot be read
    """

    name = 'sync'

    def __init__(self, bus, period_s: float, idle_s: float = 0.1) -> None:
        self.syncs = 0
        """SYNCs read so far."""
        self._bus = bus
        self._period_s = period_s
        self._idle_s = idle_s
        from can.interfaces.socketcan import SocketcanBus

        if isinstance(bus, SocketcanBus):
            bus.set_filters([{'can_id': codec.SYNC_ID, 'can_mask': 0x7FF, 'extended': False}])
        while self._recv(0.0) is not None:
            pass

    def _recv(self, timeout_s: float):
        import can

        try:
            return self._bus.recv(timeout_s)
        except (can.CanError, OSError) as exc:
            raise TransportError(f'{self._bus.channel_info}: cannot read the SYNCs that pace '
                                 f'the flood: {exc}') from exc

    def _read(self, timeout_s: float) -> bool:
        """One frame off the bus (False: none within `timeout_s`), counted if a SYNC."""
        msg = self._recv(timeout_s)
        if msg is None:
            return False
        data = msg.data
        if (msg.arbitration_id == codec.SYNC_ID and not msg.is_extended_id
                and len(data) == codec.DLC[Kind.SYNC] and e2e.valid(codec.SYNC_ID, data)):
            self.syncs += 1
        return True

    def __call__(self) -> float:
        """Loop time now, s: every SYNC waiting on the bus read first."""
        while self._read(0.0):
            pass
        return self.syncs * self._period_s

    def sleep(self, seconds: float) -> None:
        """Until `seconds` of loop time (at least one SYNC) has passed, or `idle_s` of wall
        time without a frame."""
        target = self.syncs + max(1, math.ceil(seconds / self._period_s - 1e-9))
        while self.syncs < target and self._read(self._idle_s):
            pass


def flood(bus, config: FloodConfig, clock=time.monotonic, sleep=time.sleep) -> FloodResult:
    """Send `config`'s frames on the python-can `bus` for `config.duration_s`, paced.

    Frame k is due at t0 + (bits of frames 0..k−1) / (load·bitrate); the sender sleeps to
    the 1 ms tick at or after the next due frame and sends every frame due by then. It
    does not spin to the deadline: the CPU it would burn belongs to the nodes it floods.
    A KeyboardInterrupt ends the flood early (`interrupted`).

    :param bus: an open :class:`can.BusABC`
    :param clock: s, monotonic (its `name`, if any, goes into the result: 'sync' for a
        :class:`SyncClock`); :param sleep: callable(s)
    """
    import can

    errors = (can.CanError, OSError, ValueError)
    source = FrameSource(config.node_id, config.own_ids, config.seed)
    bits_per_s = config.bits_per_s
    backlog_bits = MAX_BACKLOG_S * bits_per_s
    sent = own = failures = bits = 0
    scheduled = 0.0  # bits of the frames handed out so far, on the schedule
    skipped_s = 0.0
    interrupted = False
    t0 = clock()
    end = t0 + config.duration_s
    now = t0
    try:
        while True:
            now = clock()
            if now >= end:
                break
            due = (now - t0) * bits_per_s
            # A thousandth of a bit: the float round trip bits -> s -> bits must not leave
            # a frame due at a tick undue after the sleep to that tick.
            if scheduled > due + 1e-3:
                # Sleep to the tick at or after the next frame's time, never past the end.
                t_next = t0 + scheduled / bits_per_s
                tick = t0 + math.ceil((t_next - t0) / TICK_S - 1e-9) * TICK_S
                sleep(max(0.0, min(max(tick, t_next), end) - now))
                continue
            if due - scheduled > backlog_bits:
                skipped_s += (due - scheduled - backlog_bits) / bits_per_s
                scheduled = due - backlog_bits
            # One frame, then the clock again: the frames due by this tick go out back to
            # back, and a sender slower than the load still stops at the end.
            frame = source.next_frame()
            scheduled += frame.bits
            try:
                bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                     is_extended_id=False), timeout=0)
            except errors:
                failures += 1
            else:
                sent += 1
                own += frame.own
                bits += frame.bits
    except KeyboardInterrupt:
        interrupted = True
        now = clock()
    return FloodResult(frames_sent=sent, own_frames=own, send_failures=failures,
                       bits_sent=bits, elapsed_s=max(0.0, min(now, end) - t0),
                       skipped_s=skipped_s, bitrate=config.bitrate,
                       target_load=config.load, target_rate_hz=config.nominal_rate_hz,
                       interrupted=interrupted, clock=getattr(clock, 'name', 'wall'))


class CyclicTask(NamedTuple):
    """One cyclic task: one id's frames of the sequence, sent in turn every `period_s`."""

    arbitration_id: int
    frames: Tuple[FloodFrame, ...]
    period_s: float


def cyclic_plan(config: FloodConfig, sequence: int = CYCLIC_SEQUENCE) -> Tuple[CyclicTask, ...]:
    """The first `sequence` frames of `config`'s seed as cyclic tasks, one per id (a
    python-can cyclic task sends one id; a kernel task holds BCM_MAX_FRAMES at most).

    The sequence's frames take T = (their bits) / (load·bitrate) s; a task holding n of
    them sends one every T/n s, so that together they repeat the sequence's mix every T,
    at the load (each id at its share, each frame in its turn).
    """
    source = FrameSource(config.node_id, config.own_ids, config.seed)
    by_id: Dict[int, list] = {}
    for _ in range(sequence):
        frame = source.next_frame()
        by_id.setdefault(frame.arbitration_id, []).append(frame)
    cycle_s = sum(f.bits for frames in by_id.values() for f in frames) / config.bits_per_s
    tasks = []
    for arbitration_id, frames in by_id.items():
        for k in range(0, len(frames), BCM_MAX_FRAMES):
            chunk = tuple(frames[k:k + BCM_MAX_FRAMES])
            tasks.append(CyclicTask(arbitration_id, chunk, cycle_s / len(chunk)))
    return tuple(tasks)


def flood_cyclic(bus, config: FloodConfig, sequence: int = CYCLIC_SEQUENCE,
                 clock=time.monotonic, sleep=time.sleep) -> FloodResult:
    """Flood `bus` with python-can cyclic tasks (:func:`cyclic_plan`) for
    `config.duration_s`; on socketcan the kernel sends them. A KeyboardInterrupt ends it
    early (`interrupted`). The result counts the frames the tasks were due to send by the
    end: the kernel does not tell which a full queue refused.

    :param bus: an open :class:`can.BusABC`
    :raises TransportError: if the bus refuses a task
    """
    import can

    plan = cyclic_plan(config, sequence)
    started = []
    interrupted = False
    t0 = clock()
    try:
        for task in plan:
            messages = [can.Message(arbitration_id=task.arbitration_id, data=f.data,
                                    is_extended_id=False) for f in task.frames]
            try:
                started.append(bus.send_periodic(messages, task.period_s,
                                                 duration=config.duration_s))
            except (can.CanError, OSError, ValueError) as exc:
                raise TransportError(f'{bus.channel_info}: a cyclic task of id '
                                     f'0x{task.arbitration_id:03X} refused: {exc}') from exc
        end = t0 + config.duration_s
        while (now := clock()) < end:
            sleep(min(0.1, end - now))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        now = clock()
        for task in started:
            task.stop()
    elapsed_s = max(0.0, min(now, t0 + config.duration_s) - t0)
    sent = own = bits = 0
    for task in plan:
        due = min(int(elapsed_s / task.period_s), int(config.duration_s / task.period_s))
        turns, rest = divmod(due, len(task.frames))
        for k, frame in enumerate(task.frames):
            n = turns + (k < rest)
            sent += n
            own += n * frame.own
            bits += n * frame.bits
    return FloodResult(frames_sent=sent, own_frames=own, send_failures=0, bits_sent=bits,
                       elapsed_s=elapsed_s, skipped_s=0.0, bitrate=config.bitrate,
                       target_load=config.load, target_rate_hz=config.nominal_rate_hz,
                       interrupted=interrupted, sender='cyclic')


def open_bus(interface: str, channel: str, port: int = 0):
    """Open a python-can bus (its config files ignored, as the nodes do).

    :raises TransportError: if it cannot be opened, naming interface and channel.
    """
    from tsic_ros.hal.transport import open_bus as open_can_bus

    return open_can_bus(interface, channel, **({'port': port} if port else {}))


# -- the command --------------------------------------------------------------------------

def _number(low, high, *, integer=False, low_open=False):
    """An argparse type: a finite number in [low, high] ((low, high] with `low_open`)."""
    def parse(text):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            kind = 'an integer' if integer else 'a number'
            raise argparse.ArgumentTypeError(f'{text!r} is not {kind}') from None
        inside = (low < value if low_open else low <= value) and value <= high
        if not inside:  # NaN compares False: not inside either
            bracket = '(' if low_open else '['
            raise argparse.ArgumentTypeError(f'{text} is not in {bracket}{low}, {high}]')
        return value
    return parse


def build_parser():
    # The module doc (from its usage on) is the help's epilog: one text for both.
    p = ArgumentParser(prog=PROG, description='Random CAN frames at a set bus load, for a '
                       'set time: the flood of issue 11 item 8.',
                       epilog=__doc__.split('\n\n', 2)[2],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--interface', choices=INTERFACES, default='socketcan',
                   help='python-can interface (default %(default)s)')
    p.add_argument('--channel', help='socketcan: vcan0 (default), can0; udp_multicast: an '
                   'ff11::/16 group (required); virtual: its name (default tsic0)')
    p.add_argument('--port', type=_number(1, 65535, integer=True),
                   help="udp_multicast UDP port (default: python-can's, 43113)")
    p.add_argument('--load', type=_number(0.0, 1.0, low_open=True), default=0.1,
                   help='bus load, a share of --bitrate in (0, 1] (default %(default)s)')
    p.add_argument('--bitrate', type=_number(10_000, 8_000_000, integer=True),
                   default=DEFAULT_BITRATE, help='bit/s (default %(default)s)')
    p.add_argument('--duration-s', type=_number(0.0, 86400.0, low_open=True), default=5.0,
                   help='how long to flood, s (loop time with --sync-period-s; default '
                        '%(default)s)')
    p.add_argument('--own-ids', type=_number(0.0, 1.0), default=0.5,
                   help="share of frames on the node's contract ids, 0..1 "
                        '(default %(default)s)')
    p.add_argument('--node-id', type=_number(codec.NODE_ID_MIN, codec.NODE_ID_MAX,
                                             integer=True), default=1,
                   help='node id of the contract ids (default %(default)s)')
    p.add_argument('--seed', type=_number(0, 2**63 - 1, integer=True), default=0,
                   help='seed of the frame sequence (default %(default)s)')
    p.add_argument('--cyclic', action='store_true',
                   help="python-can's cyclic tasks send the flood (socketcan: the kernel's "
                        'broadcast manager), not Python paced here')
    p.add_argument('--sync-period-s', type=_number(0.0, 1.0, low_open=True), metavar='S',
                   help='pace in loop time: S s of schedule per SYNC read on the bus '
                        '(default: the wall clock)')
    p.add_argument('--json', action='store_true', help='the summary as JSON on stdout')
    return p


def parse_args(argv=None):
    """The parsed command line with the bus checked; bad input raises UsageError."""
    from tsic_ros.tools.rig import is_interface_local

    p = build_parser()
    args = p.parse_args(argv)
    if args.interface == 'udp_multicast':
        if args.channel is None:
            p.error('argument --channel: needed with udp_multicast (an ff11::/16 group)')
        if not is_interface_local(args.channel):
            p.error(f'argument --channel: {args.channel!r} is not an interface-local IPv6 '
                    'multicast group (ff11::/16); frames to any other group may leave '
                    'the host')
    elif args.port is not None:
        p.error('argument --port: only for udp_multicast')
    if args.cyclic and args.sync_period_s is not None:
        p.error('argument --sync-period-s: not with --cyclic (the kernel paces a cyclic '
                'flood on its own clock)')
    if args.channel is None:
        args.channel = 'vcan0' if args.interface == 'socketcan' else 'tsic0'
    return args


def _main(argv):
    args = parse_args(argv)
    config = FloodConfig(load=args.load, bitrate=args.bitrate, duration_s=args.duration_s,
                         own_ids=args.own_ids, node_id=args.node_id, seed=args.seed)
    bus = open_bus(args.interface, args.channel, args.port or 0)
    try:
        if args.cyclic:
            result = flood_cyclic(bus, config)
        elif args.sync_period_s is not None:
            clock = SyncClock(bus, args.sync_period_s)
            result = flood(bus, config, clock=clock, sleep=clock.sleep)
        else:
            result = flood(bus, config)
    finally:
        bus.shutdown()
    if args.json:
        out = dict(result.as_dict(), interface=args.interface, channel=args.channel,
                   own_ids=config.own_ids, node_id=config.node_id, seed=config.seed,
                   duration_s=config.duration_s)
        print(json.dumps(out))
    else:
        print(format_summary(result))
    if result.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_NOTHING_SENT if result.frames_sent == 0 else 0


def main(argv=None):
    return run_cli(PROG, _main, sys.argv[1:] if argv is None else argv)


if __name__ == '__main__':
    sys.exit(main())

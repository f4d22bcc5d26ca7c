"""VirtualDrive on python-can's in-process `virtual` bus: watchdog, heartbeat, injection.

The other end is a raw transport (the frames exactly as sent) or a DriveLink (what the
controller makes of them); nothing is mocked.
"""

import random
import time
import uuid

import pytest

from tsic_ros.exceptions import ConfigError
from tsic_ros.hal import codec, e2e
from tsic_ros.hal.codec import Kind
from tsic_ros.hal.device import DeviceEndpoint
from tsic_ros.hal.drive import DriveLink
from tsic_ros.hal.faults import DriveState, EmcyCode, ErrorRegister, FaultCode
from tsic_ros.hal.transport import CanTransport
from tsic_ros.hal.virtual_drive import DriveConfig, InjectConfig, VirtualDrive
from tsic_ros.plant.actuator import Actuator
from tsic_ros.plant.params import PlantParams, Scenario
from tsic_ros.validation import build_dataclass

NODE = 3
TS_S = 1e-3
REPLY_IDS = {codec.feedback_id(NODE), codec.torque_sensor_id(NODE),
             codec.drive_status_id(NODE), codec.emcy_id(NODE)}


class Bench:
    """A VirtualDrive and a raw controller end on one fresh `virtual` channel, stepped in
    lockstep in this thread: each call sends a frame, then the drive handles it."""

    def __init__(self, inject=None, step_ahead=False, **drive):
        self.channel = f'tsic-vd-{uuid.uuid4().hex[:8]}'
        self.device = CanTransport('virtual', self.channel)
        self.peer = CanTransport('virtual', self.channel)
        self.actuator = Actuator(PlantParams(), Scenario(), TS_S)
        self.drive = VirtualDrive(DeviceEndpoint(self.device, NODE), self.actuator,
                                  DriveConfig(**drive), inject=inject, step_ahead=step_ahead)
        self.counter = 0xFF

    def sync(self):
        """SYNC with the next counter; every frame it brought back (arbitration id, data)."""
        self.counter = (self.counter + 1) & 0xFF
        sync = e2e.protect(codec.SYNC_ID, codec.encode_sync(self.counter))
        self.peer.send(codec.SYNC_ID, sync)
        self.drive.serve_pending()
        return self.frames()

    def command(self, torque=0.0, enable=True, fault_reset=False):
        fid = codec.torque_cmd_id(NODE)
        self.peer.send(fid, e2e.protect(fid, codec.encode_torque_cmd(
            self.counter, torque, enable, fault_reset)))
        self.drive.serve_pending()
        return self.frames()

    def cycle(self, torque=0.0, enable=True):
        """One control cycle: SYNC, then the command; the frames of both."""
        return self.sync() + self.command(torque, enable)

    def frames(self):
        return [(f.arbitration_id, f.data) for f in self.peer.drain(1000)]

    def close(self):
        self.device.close()
        self.peer.close()


@pytest.fixture
def bench_factory():
    benches = []

    def make(inject=None, step_ahead=False, **drive):
        benches.append(Bench(inject, step_ahead, **drive))
        return benches[-1]

    yield make
    for bench in benches:
        bench.close()


def decoded(frames, kind):
    """The frames of `kind` for NODE, decoded."""
    fid = codec.frame_id(kind, NODE)
    return [codec.DECODERS[kind](data) for i, data in frames if i == fid]


def kinds(frames):
    return [codec.classify(i, NODE) for i, _ in frames]


# --- watchdog -------------------------------------------------------------------------------

def test_watchdog_takes_the_torque_off_with_a_command_timeout_emcy(bench_factory):
    bench = bench_factory(command_timeout_cycles=5)
    bench.cycle(torque=0.3)
    assert bench.drive.state == DriveState.ENABLED
    # The command after SYNC k is in force at SYNC k+1; then 5 periods without one pass.
    for _ in range(5):
        frames = bench.sync()
        assert not decoded(frames, Kind.EMCY) and bench.actuator.tau_m_nm == 0.3
    frames = bench.sync()
    assert kinds(frames)[:2] == [Kind.EMCY, Kind.DRIVE_STATUS]
    emcy, = decoded(frames, Kind.EMCY)
    assert emcy == (EmcyCode.HEARTBEAT_OR_COMMAND_TIMEOUT,
                    ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
                    FaultCode.COMMAND_TIMEOUT)
    assert decoded(frames, Kind.DRIVE_STATUS)[0][:2] == (DriveState.FAULT,
                                                         FaultCode.COMMAND_TIMEOUT)
    assert bench.actuator.tau_m_nm == 0.0  # off in the very period it tripped
    assert decoded(frames, Kind.FEEDBACK)[0].counter == bench.counter  # still answering
    # Latched: an enabling command does nothing until the fault is reset.
    bench.cycle(torque=0.3)
    assert bench.drive.state == DriveState.FAULT and bench.actuator.tau_m_nm == 0.0
    frames = bench.command(enable=False, fault_reset=True)
    assert decoded(frames, Kind.EMCY)[0].error_code == EmcyCode.NO_ERROR
    assert decoded(frames, Kind.DRIVE_STATUS)[0][:2] == (DriveState.DISABLED, 0)
    bench.cycle(torque=0.1)
    bench.sync()
    assert bench.drive.state == DriveState.ENABLED
    assert bench.actuator.tau_m_nm == pytest.approx(0.1)


def test_watchdog_runs_only_while_enabled(bench_factory):
    bench = bench_factory(command_timeout_cycles=2)
    for _ in range(10):
        assert not decoded(bench.sync(), Kind.EMCY)
    assert bench.drive.state == DriveState.DISABLED


def test_wall_clock_watchdog_when_no_sync_comes(bench_factory):
    """The SYNC master gone (a killed controller): no SYNC counts the periods."""
    bench = bench_factory(command_timeout_cycles=5, command_timeout_s=0.05)
    bench.cycle(torque=0.2)
    # Polling (the in-process lockstep) says nothing about the bus: never trips.
    start = time.monotonic()
    while time.monotonic() - start < 0.1:
        bench.drive.serve_pending()
    assert bench.drive.state == DriveState.ENABLED
    # Waiting, as the plant's thread does: trips once the bus has been quiet long enough.
    start = time.monotonic()
    while bench.drive.state != DriveState.FAULT:
        assert time.monotonic() - start < 5.0, 'the wall-clock watchdog never tripped'
        bench.drive.serve_one(0.01)
    emcy, = decoded(bench.frames(), Kind.EMCY)
    assert emcy.fault_code == FaultCode.COMMAND_TIMEOUT
    assert bench.drive.fault_code == FaultCode.COMMAND_TIMEOUT


def test_wall_clock_watchdog_is_never_shorter_than_the_cycle_one(bench_factory):
    """At 1 ms, 200 periods are 0.2 s: the 0.01 s configured cannot trip it sooner."""
    bench = bench_factory(command_timeout_cycles=200, command_timeout_s=0.01)
    bench.cycle(torque=0.2)
    start = time.monotonic()
    while time.monotonic() - start < 0.1:
        bench.drive.serve_one(0.01)
    assert bench.drive.state == DriveState.ENABLED


def test_wall_clock_watchdog_is_off_by_default(bench_factory):
    bench = bench_factory(command_timeout_cycles=1)
    bench.cycle(torque=0.2)
    start = time.monotonic()
    while time.monotonic() - start < 0.05:
        bench.drive.serve_one(0.01)
    assert bench.drive.state == DriveState.ENABLED


# --- a drive that fell behind (serve_latest) ------------------------------------------------

def send_sync(bench):
    """SYNC with the next counter, not served yet."""
    bench.counter = (bench.counter + 1) & 0xFF
    bench.peer.send(codec.SYNC_ID, e2e.protect(codec.SYNC_ID, codec.encode_sync(bench.counter)))


def send_command(bench, torque):
    fid = codec.torque_cmd_id(NODE)
    bench.peer.send(fid, e2e.protect(fid, codec.encode_torque_cmd(bench.counter, torque, True,
                                                                  False)))


def test_serve_latest_answers_a_sync_with_nothing_behind_it(bench_factory):
    bench = bench_factory()
    send_sync(bench)
    assert type(bench.drive.serve_latest(0.01)) is codec.Sync
    assert [f.counter for f in decoded(bench.frames(), Kind.FEEDBACK)] == [bench.counter]
    assert bench.drive.periods == 1 and bench.drive.late_syncs == 0


def test_serve_latest_runs_the_periods_it_fell_behind_and_answers_only_the_last(
        bench_factory):
    bench = bench_factory()
    bench.cycle(torque=0.3)
    start = bench.drive.periods
    # Behind by three SYNCs and the command the controller sent in its stead.
    send_sync(bench)
    send_command(bench, 0.3)
    send_sync(bench)
    send_sync(bench)
    while bench.drive.serve_latest(0) is not None:
        pass
    frames = bench.frames()
    assert [f.counter for f in decoded(frames, Kind.FEEDBACK)] == [bench.counter]
    assert [f.counter for f in decoded(frames, Kind.TORQUE_SENSOR)] == [bench.counter]
    # Every period ran (the plant's time is the bus's), two of them unanswered.
    assert bench.drive.periods - start == 3 and bench.drive.late_syncs == 2
    assert bench.drive.state == DriveState.ENABLED


# --- step_ahead -----------------------------------------------------------------------------

def test_step_ahead_runs_the_period_at_the_command(bench_factory):
    bench = bench_factory(step_ahead=True)
    plain = bench_factory()
    bench.sync()
    plain.cycle(torque=-0.3)
    assert bench.actuator.t_s == pytest.approx(TS_S)
    bench.command(torque=0.2)
    # The next period is run at the command; the SYNC then only answers.
    assert bench.actuator.t_s == pytest.approx(2 * TS_S)
    bench.command(torque=0.2)  # the same torque again: not run twice
    assert bench.actuator.t_s == pytest.approx(2 * TS_S)
    bench.command(torque=-0.3)  # another: run again from where the period began
    plain.sync()
    assert bench.actuator.state() == plain.actuator.state()
    bench.sync()
    assert bench.actuator.state() == plain.actuator.state() and bench.drive.periods == 2


def test_step_ahead_answers_bit_for_bit_as_a_drive_that_steps_at_the_sync(bench_factory):
    rng = random.Random(5)
    plain = bench_factory(command_timeout_cycles=4, heartbeat_every=7)
    ahead = bench_factory(step_ahead=True, command_timeout_cycles=4, heartbeat_every=7)
    scenarios = [Scenario(), Scenario(user_torque_nm=0.3),
                 Scenario(wall=True, wall_angle_rad=0.01)]
    for step in range(400):
        # Between a command and its SYNC: another torque, a fault, a new scenario.
        if rng.random() < 0.05:
            inject = InjectConfig(mode=rng.choice(('none', 'emcy', 'silent', 'garbage')),
                                  emcy_code=rng.randint(1, 9), seed=rng.randint(0, 99))
            plain.drive.inject = ahead.drive.inject = inject
        if rng.random() < 0.05:
            plain.actuator.scenario = ahead.actuator.scenario = rng.choice(scenarios)
        answers = plain.sync(), ahead.sync()
        assert answers[0] == answers[1], step
        assert plain.actuator.state() == ahead.actuator.state(), step
        for _ in range(rng.choice((0, 1, 1, 1, 2))):
            command = dict(torque=rng.uniform(-0.7, 0.7), enable=rng.random() < 0.9,
                           fault_reset=rng.random() < 0.1)
            assert plain.command(**command) == ahead.command(**command), step
    assert plain.drive.periods == ahead.drive.periods == 400


# --- heartbeat ------------------------------------------------------------------------------

def test_heartbeat_every_n_periods_and_on_state_changes(bench_factory):
    bench = bench_factory(heartbeat_every=4)
    beats = []
    for period in range(1, 13):
        status = decoded(bench.sync(), Kind.DRIVE_STATUS)
        if status:
            beats.append((period, *status[0]))
    assert beats == [(4, DriveState.DISABLED, 0, 0), (8, DriveState.DISABLED, 0, 1),
                     (12, DriveState.DISABLED, 0, 2)]
    # A state change is announced at once, and the heartbeat counter goes on from there.
    bench.sync()
    status, = decoded(bench.command(torque=0.1), Kind.DRIVE_STATUS)
    assert status == (DriveState.ENABLED, 0, 3)
    for _ in range(2):
        assert not decoded(bench.cycle(torque=0.1), Kind.DRIVE_STATUS)
    status, = decoded(bench.sync(), Kind.DRIVE_STATUS)
    assert bench.drive.periods == 16 and status == (DriveState.ENABLED, 0, 4)


# --- injection ------------------------------------------------------------------------------

def test_encoder_slip_grows_the_motor_counts_against_the_plant(bench_factory):
    bench = bench_factory()
    act = bench.actuator

    def offset(frames):
        feedback, = decoded(frames, Kind.FEEDBACK)
        assert feedback.load_pos == act.load_counts()  # the load encoder does not slip
        return feedback.motor_pos - act.motor_counts()

    for _ in range(3):
        assert offset(bench.cycle(torque=0.05)) == 0
    bench.drive.inject = InjectConfig(mode='encoder_slip', slip_counts=50)
    theta_before = act.theta_m_rad
    for k in range(1, 11):
        assert offset(bench.cycle(torque=0.05)) == 50 * k
    assert act.theta_m_rad != theta_before  # the plant moved on, untouched by the slip
    assert bench.drive.slip_offset_counts == 500
    # Back to none: a slipped encoder stays slipped.
    bench.drive.inject = InjectConfig()
    for _ in range(3):
        assert offset(bench.cycle(torque=0.05)) == 500
    # Either way; and the drive itself never faults over it.
    bench.drive.inject = InjectConfig(mode='encoder_slip', slip_counts=-200)
    assert offset(bench.cycle(torque=0.05)) == 300
    assert bench.drive.state == DriveState.ENABLED
    assert bench.drive.injected.slip_periods == 11


def test_a_slipped_register_wraps_and_the_link_counts_the_turns(bench_factory):
    bench = bench_factory()
    link = DriveLink(bench.peer, NODE, on_sent=bench.drive.serve_pending)

    def motor_offset():
        link.send_sync()
        result = link.collect(1.0)
        link.send_torque(0.0, enable=True)
        return result.motor_counts - bench.actuator.motor_counts()

    assert motor_offset() == 0
    # 10⁷ counts of slip: beyond the 24-bit register's 2²³, so it wrapped on the wire.
    bench.drive.inject = InjectConfig(mode='encoder_slip', slip_counts=100_000)
    offsets = [motor_offset() for _ in range(100)]
    assert offsets == [100_000 * k for k in range(1, 101)]
    assert bench.drive.slip_offset_counts == 10**7 - 2**24  # the register's view


def test_emcy_injection_faults_once_with_the_code(bench_factory):
    bench = bench_factory()
    link = DriveLink(bench.peer, NODE, on_sent=bench.drive.serve_pending)

    def cycle(torque=0.2):
        link.send_sync()
        result = link.collect(1.0)
        link.send_torque(torque, enable=True)
        return result

    cycle()
    cycle()
    assert bench.drive.state == DriveState.ENABLED
    bench.drive.inject = InjectConfig(mode='emcy', emcy_code=FaultCode.OVERTEMPERATURE)
    result = cycle()
    # The controller knows in the cycle it happens: EMCY and DRIVE_STATUS come first.
    assert result.feedback_ok and result.drive_state == DriveState.FAULT
    assert result.fault_code == FaultCode.OVERTEMPERATURE
    assert link.last_emcy == (EmcyCode.OVERTEMPERATURE,
                              ErrorRegister.GENERIC | ErrorRegister.TEMPERATURE,
                              FaultCode.OVERTEMPERATURE)
    assert bench.drive.state == DriveState.FAULT and bench.actuator.tau_m_nm == 0.0
    # Once: the mode staying on sends nothing more, and the fault stays latched.
    for _ in range(5):
        cycle()
    assert link.counters.emcy_frames == 1 and bench.actuator.tau_m_nm == 0.0
    # The controller's reset clears it; still in the mode, the drive works again.
    link.reset_fault()
    cycle()
    cycle()
    assert bench.drive.state == DriveState.ENABLED
    assert bench.actuator.tau_m_nm == pytest.approx(0.2)
    assert link.state == DriveState.ENABLED
    # A new code in the mode, or entering it again, is a new fault.
    bench.drive.inject = InjectConfig(mode='emcy', emcy_code=FaultCode.LOAD_ENCODER)
    assert cycle().fault_code == FaultCode.LOAD_ENCODER
    link.reset_fault()
    bench.drive.inject = InjectConfig()
    cycle()
    bench.drive.inject = InjectConfig(mode='emcy', emcy_code=FaultCode.LOAD_ENCODER)
    assert cycle().drive_state == DriveState.FAULT
    assert link.counters.emcy_frames == 5  # three faults, two error resets
    assert bench.drive.injected.emcy_injected == 3


def test_emcy_injected_before_the_first_period(bench_factory):
    bench = bench_factory(inject=InjectConfig(mode='emcy', emcy_code=FaultCode.HARDWARE))
    frames = bench.sync()
    assert decoded(frames, Kind.EMCY)[0].fault_code == FaultCode.HARDWARE
    assert decoded(frames, Kind.DRIVE_STATUS)[0].state == DriveState.FAULT


def test_silent_drive_sends_nothing_and_its_watchdog_takes_the_torque_off(bench_factory):
    bench = bench_factory(command_timeout_cycles=5, heartbeat_every=1)
    bench.cycle(torque=0.3)
    bench.drive.inject = InjectConfig(mode='silent')
    t_before = bench.actuator.t_s
    torques = []
    for _ in range(20):
        assert bench.cycle(torque=0.1) == []  # nothing at all, heartbeat included
        torques.append(bench.actuator.tau_m_nm)
    assert bench.actuator.t_s == pytest.approx(t_before + 20 * TS_S)  # the plant goes on
    # Its commands unheard, the last torque held until the drive's own watchdog trips.
    assert torques == [pytest.approx(0.3)] * 5 + [0.0] * 15
    assert bench.drive.state == DriveState.FAULT
    assert bench.drive.fault_code == FaultCode.COMMAND_TIMEOUT
    assert bench.drive.injected.commands_unheard == 20
    assert bench.drive.injected.silent_periods == 20
    # Back on the bus: its state at once, then the replies; the fault is still latched.
    bench.drive.inject = InjectConfig()
    frames = bench.sync()
    assert kinds(frames) == [Kind.DRIVE_STATUS, Kind.FEEDBACK, Kind.TORQUE_SENSOR,
                             Kind.DRIVE_STATUS]  # the last: heartbeat_every=1
    assert decoded(frames, Kind.DRIVE_STATUS)[0][:2] == (DriveState.FAULT,
                                                         FaultCode.COMMAND_TIMEOUT)
    assert decoded(frames, Kind.FEEDBACK)[0].counter == bench.counter


def test_silent_while_disabled_stays_disabled(bench_factory):
    bench = bench_factory(command_timeout_cycles=2,
                          inject=InjectConfig(mode='silent'))
    for _ in range(10):
        assert bench.sync() == []
    assert bench.drive.state == DriveState.DISABLED


def test_garbage_after_the_replies_every_period(bench_factory):
    inject = InjectConfig(mode='garbage', garbage_per_period=6, seed=7)
    bench = bench_factory(inject=inject)
    garbage = []
    for _ in range(50):
        frames = bench.cycle(torque=0.05)
        # The replies first (and only the first time, the enabling DRIVE_STATUS after the
        # command); the garbage after them.
        assert kinds(frames[:2]) == [Kind.FEEDBACK, Kind.TORQUE_SENSOR]
        assert decoded(frames[:1], Kind.FEEDBACK)[0].counter == bench.counter
        garbage.append(frames[2:8])
    assert bench.drive.injected.garbage_sent == 300
    assert bench.drive.state == DriveState.ENABLED
    flat = [frame for period in garbage for frame in period]
    own, anywhere = flat[0::2], flat[1::2]
    assert all(i in REPLY_IDS and len(d) == 8 for i, d in own)
    assert all(0 <= i <= 0x7FF and 0 <= len(d) <= 8 for i, d in anywhere)
    assert len({len(d) for _, d in anywhere}) == 9  # every length 0..8 turned up
    assert not {i for i, _ in flat} & {codec.SYNC_ID, codec.torque_cmd_id(NODE)}
    # Reproducible: the same seed is the same garbage.
    again = bench_factory(inject=inject)
    for period in garbage[:5]:
        assert again.cycle(torque=0.05)[2:8] == period


def test_stale_injection_repeats_the_counter_before_it_began(bench_factory):
    bench = bench_factory()
    counters = []
    for k in range(6):
        if k == 2:
            bench.drive.inject = InjectConfig(mode='stale')
        if k == 5:
            bench.drive.inject = InjectConfig()
        frames = bench.cycle(torque=0.05)
        feedback, = decoded(frames, Kind.FEEDBACK)
        sensor, = decoded(frames, Kind.TORQUE_SENSOR)
        assert sensor.counter == feedback.counter
        counters.append(feedback.counter)
    assert counters == [0, 1, 1, 1, 1, 5]
    assert bench.drive.injected.stale_periods == 3
    assert bench.drive.state == DriveState.ENABLED  # its commands still carry the SYNC's


def test_garbage_frames_are_counted_by_the_controller_which_keeps_its_cycles(bench_factory):
    bench = bench_factory(inject=InjectConfig(mode='garbage', garbage_per_period=4, seed=1))
    link = DriveLink(bench.peer, NODE, on_sent=bench.drive.serve_pending)
    answered = 0
    for _ in range(100):
        link.send_sync()
        answered += link.collect(1.0).feedback_ok
        link.send_torque(0.0, enable=False)
    assert answered == 100
    counters = {**link.counters.as_dict(), **link.transport.counters.as_dict()}
    noise = sum(counters[name] for name in ('unknown_id', 'bad_dlc', 'stale', 'foreign',
                                            'duplicate', 'status_frames', 'emcy_frames',
                                            'crc_errors'))
    # All but the last cycle's garbage (still queued) was read and counted.
    assert noise >= 4 * 99


def test_no_sequence_of_injections_and_commands_crashes_the_drive(bench_factory):
    rng = random.Random(11)
    bench = bench_factory(command_timeout_cycles=3, heartbeat_every=5)
    answered = syncs = 0
    for step in range(600):
        if step % 7 == 0:
            bench.drive.inject = InjectConfig(
                mode=rng.choice(('none', 'encoder_slip', 'emcy', 'silent', 'garbage')),
                emcy_code=rng.randint(1, 9), slip_counts=rng.randint(-100_000, 100_000),
                garbage_per_period=rng.randint(0, 10), seed=rng.randint(0, 2**31 - 1))
        mode = bench.drive.inject.mode
        frames = bench.sync()
        syncs += 1
        if mode != 'silent':
            answered += any(i == codec.feedback_id(NODE) and data[0] == bench.counter
                            for i, data in frames)
        if rng.random() < 0.8:
            bench.command(torque=rng.uniform(-2.0, 2.0), enable=rng.random() < 0.8,
                          fault_reset=rng.random() < 0.1)
    assert answered == syncs - bench.drive.injected.silent_periods


# --- InjectConfig ---------------------------------------------------------------------------

@pytest.mark.parametrize('field, value', [
    ('mode', 'bogus'), ('mode', ''), ('emcy_code', 0), ('emcy_code', 10),
    ('emcy_code', 2.5), ('slip_counts', 100_001), ('slip_counts', 1.5),
    ('garbage_per_period', -1), ('garbage_per_period', 101), ('seed', -1), ('seed', True),
])
def test_inject_config_names_the_bad_field(field, value):
    with pytest.raises(ConfigError, match=field):
        InjectConfig(**{field: value})
    with pytest.raises(ConfigError, match=f'inject.{field}'):
        build_dataclass(InjectConfig, {field: value}, 'inject')


def test_inject_config_takes_integers_only():
    with pytest.raises(ConfigError, match='emcy_code must be an integer'):
        InjectConfig(emcy_code=2.0)
    # A parameter file's 2.0 is an integer (validation.coerce), as for every section.
    assert build_dataclass(InjectConfig, {'emcy_code': 2.0}, 'inject').emcy_code == 2


def test_inject_config_defaults_and_codes():
    assert InjectConfig() == InjectConfig('none', FaultCode.OVERCURRENT, 50, 1, 0)
    for code in FaultCode:
        if code:
            assert InjectConfig(mode='emcy', emcy_code=int(code)).emcy_code == code


@pytest.mark.parametrize('field, value', [
    ('tau_m_max_nm', 0.0), ('command_timeout_cycles', 0), ('command_timeout_s', -0.1),
    ('command_timeout_s', float('nan')), ('heartbeat_every', 0),
])
def test_drive_config_names_the_bad_field(field, value):
    with pytest.raises(ConfigError, match=field):
        DriveConfig(**{field: value})

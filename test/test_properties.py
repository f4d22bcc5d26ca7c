"""Properties (issue 11, item 8): the codec and the control core take any input safely.

Codec: every payload of every message kind decodes to a valid message or is rejected with
FrameError; nothing else ever raises. Values round-trip within one quantum, and a value the
DBC does not allow is refused by name. Control core: bounded inputs give a finite torque
within the limit; a non-finite input gives a latched fault and exactly 0.0, never a NaN.

Failures print the falsifying example (hypothesis), which reproduces it.
"""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tsic_ros.control import ControllerParams, JointController
from tsic_ros.control.feedback import FEEDBACKS
from tsic_ros.exceptions import FrameError
from tsic_ros.hal import codec
from tsic_ros.hal.codec import Kind

# Sized so that the whole file stays within a few seconds on a busy 2-core machine.
CODEC = settings(max_examples=300, deadline=None)
CONTROL = settings(max_examples=150, deadline=None)

U8 = (0, 255)
SENSOR = (codec.SENSOR_TORQUE_MIN_NM, codec.SENSOR_TORQUE_MAX_NM)
CMD = (codec.CMD_TORQUE_MIN_NM, codec.CMD_TORQUE_MAX_NM)

# Per kind: the encoder's signals with their DBC [min, max] and whether they are integers.
# TORQUE_CMD's `control` is not an argument of its encoder (enable / fault_reset are).
SIGNALS = {
    Kind.SYNC: {'counter': (*U8, True)},
    Kind.FEEDBACK: {'counter': (*U8, True),
                    'motor_pos': (codec.MOTOR_POS_MIN, codec.MOTOR_POS_MAX, True),
                    'load_pos': (codec.LOAD_POS_MIN, codec.LOAD_POS_MAX, True)},
    Kind.TORQUE_SENSOR: {'counter': (*U8, True), 'status': (*U8, True),
                         'torque': (*SENSOR, False)},
    Kind.TORQUE_CMD: {'counter': (*U8, True), 'torque': (*CMD, False)},
    Kind.DRIVE_STATUS: {'state': (0, codec.DRIVE_STATE_MAX, True),
                        'fault_code': (*U8, True), 'heartbeat': (*U8, True)},
    Kind.EMCY: {'error_code': (0, 0xFFFF, True), 'error_register': (*U8, True),
                'fault_code': (*U8, True)},
}
ENCODERS = {
    Kind.SYNC: codec.encode_sync, Kind.FEEDBACK: codec.encode_feedback,
    Kind.TORQUE_SENSOR: codec.encode_torque_sensor, Kind.TORQUE_CMD: codec.encode_torque_cmd,
    Kind.DRIVE_STATUS: codec.encode_drive_status, Kind.EMCY: codec.encode_emcy,
}
MESSAGES = {
    Kind.SYNC: codec.Sync, Kind.FEEDBACK: codec.Feedback,
    Kind.TORQUE_SENSOR: codec.TorqueSensor, Kind.TORQUE_CMD: codec.TorqueCmd,
    Kind.DRIVE_STATUS: codec.DriveStatus, Kind.EMCY: codec.Emcy,
}
# What a decoded field can be at all: the range of its bits on the wire (wider than the DBC
# [min, max] for DRIVE_STATUS.state and TORQUE_CMD.control: see the re-encoding property).
WIRE = {
    'counter': U8, 'status': U8, 'control': U8, 'state': U8, 'fault_code': U8,
    'heartbeat': U8, 'error_register': U8, 'error_code': (0, 0xFFFF),
    'motor_pos': (-2**31, 2**31 - 1), 'load_pos': (-2**23, 2**23 - 1),
}
SCALES = {Kind.TORQUE_SENSOR: codec.SENSOR_TORQUE_SCALE, Kind.TORQUE_CMD: codec.CMD_TORQUE_SCALE}
# Bytes that carry a signal: the rest are reserved, sent as 0 and ignored on reception.
# Bytes the signals use; the last byte of each frame is its crc, which e2e seals.
USED_BYTES = {Kind.SYNC: 1, Kind.FEEDBACK: 7, Kind.TORQUE_SENSOR: 6, Kind.TORQUE_CMD: 6,
              Kind.DRIVE_STATUS: 3, Kind.EMCY: 4}

kinds = st.sampled_from(list(Kind))
# The decoders take what python-can hands over: bytes, bytearray or a memoryview of them.
containers = st.sampled_from([bytes, bytearray, memoryview])


def payloads(kind):
    """Any length 0..8 (most often wrong), or exactly the kind's DLC with random content."""
    return st.one_of(st.binary(max_size=8),
                     st.binary(min_size=codec.DLC[kind], max_size=codec.DLC[kind]))


def valid_value(minimum, maximum, integer):
    if integer:
        return st.integers(minimum, maximum)
    return st.floats(minimum, maximum)


def valid_signals(kind):
    return st.fixed_dictionaries(
        {name: valid_value(*limits) for name, limits in SIGNALS[kind].items()})


def invalid_value(minimum, maximum, integer):
    """A value the signal refuses: beyond [min, max] (ints of any size too), NaN, ±inf, and
    for an integer signal any float."""
    beyond = st.one_of(st.integers(max_value=math.floor(minimum) - 1),
                       st.integers(min_value=math.ceil(maximum) + 1),
                       # beyond what a float holds: the range check must not need a float
                       st.integers(min_value=10**308, max_value=10**400),
                       st.integers(min_value=-10**400, max_value=-10**308))
    if integer:
        return st.one_of(beyond, st.floats())
    return st.one_of(beyond, st.floats(max_value=minimum, exclude_max=True),
                     st.floats(min_value=maximum, exclude_min=True),
                     st.sampled_from([math.nan, math.inf, -math.inf]))


def encode(kind, signals, enable=True, fault_reset=False):
    if kind is Kind.TORQUE_CMD:
        return codec.encode_torque_cmd(enable=enable, fault_reset=fault_reset, **signals)
    return ENCODERS[kind](**signals)


def assert_valid_message(kind, message):
    """`message` is a `kind` message whose fields fit their bits (torques: finite, in the
    int32 raw range times the scale)."""
    assert type(message) is MESSAGES[kind]
    for name, value in message._asdict().items():
        if name == 'torque':
            assert type(value) is float and math.isfinite(value)
            assert abs(value) <= 2**31 * SCALES[kind]
        else:
            low, high = WIRE[name]
            assert type(value) is int and low <= value <= high, (name, value)


# --- codec: decoding -----------------------------------------------------------------------

@CODEC
@given(st.data(), kinds, containers)
def test_any_payload_decodes_to_a_valid_message_or_raises_frame_error(data, kind, container):
    """Lengths 0..8 and random content: the right length always decodes to a valid message,
    any other raises FrameError naming the message; no other exception ever escapes."""
    raw = data.draw(payloads(kind), label='raw')
    try:
        message = codec.DECODERS[kind](container(raw))
    except FrameError as exc:
        assert len(raw) != codec.DLC[kind]
        assert str(exc).startswith(f'{kind.name}: DLC {len(raw)}, expected')
    else:
        assert len(raw) == codec.DLC[kind]
        assert_valid_message(kind, message)


@CODEC
@given(st.data(), kinds)
def test_reencoding_a_decoded_payload_gives_its_bytes_back(data, kind):
    """encode(decode(raw)) is raw with its reserved bits cleared, or FrameError naming a
    decoded signal that lies outside the DBC's [min, max] (a state the contract does not
    know): what the decoder reads is always something the encoder could have meant."""
    raw = data.draw(st.binary(min_size=codec.DLC[kind], max_size=codec.DLC[kind]), label='raw')
    message = codec.DECODERS[kind](raw)
    fields = message._asdict()
    control = fields.pop('control', 0)
    outside = [name for name, value in fields.items()
               if not SIGNALS[kind][name][0] <= value <= SIGNALS[kind][name][1]]
    expected = bytearray(codec.DLC[kind])
    used = USED_BYTES[kind]
    expected[:used] = raw[:used]
    if kind is Kind.TORQUE_CMD:
        # Control bits 2..7 are reserved: only enable and fault_reset travel.
        expected[1] &= codec.CONTROL_ENABLE | codec.CONTROL_FAULT_RESET
    try:
        again = encode(kind, fields, bool(control & codec.CONTROL_ENABLE),
                       bool(control & codec.CONTROL_FAULT_RESET))
    except FrameError as exc:
        assert outside, exc
        assert str(exc).startswith(f'{kind.name}.{outside[0]} = ')
    else:
        assert not outside
        assert again == bytes(expected)


# --- codec: encoding -----------------------------------------------------------------------

@CODEC
@given(st.data(), kinds, st.booleans(), st.booleans())
def test_decode_inverts_encode_across_every_signals_range(data, kind, enable, fault_reset):
    """decode(encode(x)) == x for every value the DBC allows: integers exactly, torques to
    the nearest quantum; the DLC is the contract's."""
    signals = data.draw(valid_signals(kind), label='signals')
    frame = encode(kind, signals, enable, fault_reset)
    assert type(frame) is bytes and len(frame) == codec.DLC[kind]
    decoded = codec.DECODERS[kind](frame)._asdict()
    if kind is Kind.TORQUE_CMD:
        assert decoded.pop('control') == (int(enable) * codec.CONTROL_ENABLE
                                          | int(fault_reset) * codec.CONTROL_FAULT_RESET)
    assert decoded.keys() == signals.keys()
    for name, value in signals.items():
        if name == 'torque':
            # Half a quantum, plus the float error of raw·scale.
            assert abs(decoded[name] - value) <= 0.5 * SCALES[kind] * (1 + 1e-9), name
        else:
            assert decoded[name] == value, name


@CODEC
@given(st.data(), st.sampled_from([(kind, name) for kind in Kind for name in SIGNALS[kind]]))
def test_encode_refuses_a_value_outside_its_signal_by_name(data, kind_signal):
    """One signal out of its DBC range (or NaN, ±inf, a float for an integer signal, an int
    too large for a float), the others valid: FrameError naming that signal, nothing else."""
    kind, name = kind_signal
    signals = data.draw(valid_signals(kind), label='signals')
    signals[name] = data.draw(invalid_value(*SIGNALS[kind][name]), label=name)
    with pytest.raises(FrameError, match=rf'^{kind.name}\.{name} = '):
        encode(kind, signals)


# --- codec: any frame ----------------------------------------------------------------------

@CODEC
@given(st.one_of(st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF)),
       st.binary(max_size=8), st.integers(codec.NODE_ID_MIN, codec.NODE_ID_MAX))
def test_any_id_and_payload_is_identified_or_refused_by_name(arbitration_id, raw, node):
    """Random standard (and extended) ids with random data: identify/classify never raise and
    agree with frame_id; decode_frame gives that kind's message or raises FrameError only."""
    found = codec.identify(arbitration_id)
    if found is not None:
        kind, owner = found
        assert codec.frame_id(kind, owner if owner else node) == arbitration_id
    kind = codec.classify(arbitration_id, node)
    if kind is not None:
        assert codec.frame_id(kind, node) == arbitration_id
    try:
        message = codec.decode_frame(arbitration_id, raw, node)
    except FrameError:
        assert kind is None or len(raw) != codec.DLC[kind]
    else:
        assert kind is not None
        assert_valid_message(kind, message)


# --- control core --------------------------------------------------------------------------

TS = 1e-3
LIMIT_RAD = 10.0  # load-side angles and commands stay within ±10 rad
BAD = [math.nan, math.inf, -math.inf]
INPUTS = ('theta_m', 'theta_l', 'theta_cmd', 'omega_cmd', 'alpha_cmd')

# Variants within the declared ranges; each key is optional, so a failure shrinks towards
# the defaults and shows only the parameters that matter.
variants = st.fixed_dictionaries({}, optional={
    'kp': st.floats(0.0, 1e6, exclude_min=True),
    'kd': st.floats(0.0, 1e4),
    'a_per_nm': st.floats(0.0, 1000.0),
    'feedback': st.sampled_from(FEEDBACKS),
    'ate_compensation': st.booleans(),
    'ate_in_impedance': st.booleans(),
    'ate_gate_nm': st.floats(0.0, 10.0),
    'kf_mode': st.sampled_from(['schedule', 'fixed']),
    'feedforward': st.booleans(),
    'tau_m_max_nm': st.floats(1e-3, 100.0),
})

# A run is a few segments: (cycles, load speed rad/s, gear deflection rate rad/s at the
# load, command rad or None = rest where the load is, command speed rad/s, command
# acceleration rad/s²). At rest nothing moves and the command is still, which is where the
# in-position hold of the *_hold laws engages (after 0.2 s).
segments = st.lists(st.tuples(
    st.integers(1, 400), st.floats(-10.0, 10.0), st.floats(-1.0, 1.0),
    st.one_of(st.none(), st.floats(-LIMIT_RAD, LIMIT_RAD)),
    st.floats(-10.0, 10.0), st.floats(-100.0, 100.0)), min_size=1, max_size=5)
starts = st.tuples(st.floats(-LIMIT_RAD, LIMIT_RAD), st.floats(-0.01, 0.01), st.booleans())


def clip(x, limit):
    return min(max(x, -limit), limit)


def run_inputs(n, start, plan):
    """The per-cycle inputs of a plan: load and motor encoder angles bounded and moving by at
    most 11 rad/s (load side) like a real joint, commands within ±10 rad, speeds ±10 rad/s."""
    theta_l, deflection, _ = start
    for cycles, omega_l, slip, cmd, omega_cmd, alpha_cmd in plan:
        if cmd is None:
            cmd, omega_l, slip, omega_cmd, alpha_cmd = theta_l, 0.0, 0.0, 0.0, 0.0
        for _ in range(cycles):
            theta_l = clip(theta_l + omega_l * TS, LIMIT_RAD)
            deflection = clip(deflection + slip * TS, 0.05)
            yield [n * (theta_l + deflection), theta_l, cmd, omega_cmd, alpha_cmd]


def new_controller(p, start):
    """A controller as the loop starts one (primed at the first angles) or after a bare
    reset() (the first sample only primes the derivatives)."""
    c = JointController(p)
    theta_l, deflection, primed = start
    if primed:
        c.reset(p.n * (theta_l + deflection), theta_l)
    return c


@CONTROL
@given(variants, starts, segments)
def test_bounded_inputs_give_a_finite_torque_within_the_limit(variant, start, plan):
    """Every torque of a run of bounded inputs is finite and |τ| ≤ tau_m_max_nm; no fault."""
    p = ControllerParams(ts_s=TS, **variant)
    c = new_controller(p, start)
    for k, args in enumerate(run_inputs(p.n, start, plan)):
        tau = c.step(*args)
        assert math.isfinite(tau) and abs(tau) <= p.tau_m_max_nm, (k, args, tau)
        assert not c.fault, (k, args, c.fault_reason)


@CONTROL
@given(variants, starts, segments, st.integers(0, 10**6), st.sampled_from(INPUTS),
       st.sampled_from(BAD), st.booleans())
def test_a_non_finite_input_faults_and_sends_exactly_zero_until_reset(
        variant, start, plan, at, bad_input, bad_value, persists):
    """A NaN or ±inf in any input at any cycle: from that cycle on, until reset(), the torque
    is exactly 0.0 and the fault is set with its reason, whether the bad value stays or the
    inputs are good again; after reset() bounded inputs give bounded torques again."""
    p = ControllerParams(ts_s=TS, **variant)
    c = new_controller(p, start)
    steps = list(run_inputs(p.n, start, plan))
    at %= len(steps)
    for k, args in enumerate(steps):
        args = list(args)  # the good inputs stay in `steps` for the run after reset()
        if k == at or (persists and k > at):
            args[INPUTS.index(bad_input)] = bad_value
        tau = c.step(*args)
        if k < at:
            assert math.isfinite(tau) and abs(tau) <= p.tau_m_max_nm, (k, tau)
            assert not c.fault, (k, c.fault_reason)
        else:
            assert tau == 0.0, (k, args, tau)
            assert c.fault and c.fault_reason, (k, args)
            state = c.snapshot()
            assert state.fault and state.tau_m_nm == 0.0 and not state.saturated, (k, state)
    c.reset()
    assert not c.fault and c.fault_reason == ''
    for args in steps[:50]:
        tau = c.step(*args)
        assert math.isfinite(tau) and abs(tau) <= p.tau_m_max_nm and not c.fault

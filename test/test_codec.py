"""The loop's codec agrees with the DBC read by cantools, frame for frame (SPEC §5)."""

import math
import struct
from pathlib import Path

import cantools
import pytest
from cantools.database.errors import EncodeError
from hypothesis import given
from hypothesis import strategies as st

from tsic_ros.exceptions import ConfigError, FrameError
from tsic_ros.hal import codec, faults
from tsic_ros.hal.codec import Kind

DBC_PATH = Path(__file__).resolve().parents[1] / 'hw' / 'tsic.dbc'
DB = cantools.database.load_file(str(DBC_PATH), strict=True)

counters = st.integers(0, 255)
u8 = st.integers(0, 255)
motor_counts = st.integers(codec.MOTOR_POS_MIN, codec.MOTOR_POS_MAX)
load_counts = st.integers(codec.LOAD_POS_MIN, codec.LOAD_POS_MAX)
sensor_torques = st.floats(codec.SENSOR_TORQUE_MIN_NM, codec.SENSOR_TORQUE_MAX_NM)
cmd_torques = st.floats(codec.CMD_TORQUE_MIN_NM, codec.CMD_TORQUE_MAX_NM)
nodes = st.integers(codec.NODE_ID_MIN, codec.NODE_ID_MAX)


def message(kind):
    return DB.get_message_by_name(kind.name)


def dbc_encode(kind, **signals):
    """cantools' bytes with the crc signal 0, as the codec leaves it (e2e seals it)."""
    return bytes(message(kind).encode(dict(signals, crc=0), scaling=True, strict=True))


def dbc_decode(kind, data):
    """cantools' signals but the crc (the codec does not decode it: e2e checks it)."""
    signals = message(kind).decode(data, decode_choices=False, scaling=True)
    del signals['crc']
    return signals


def node_offset(kind):
    return message(kind).dbc.attributes['NodeIdOffset'].value


# --- the DBC itself ------------------------------------------------------------------------

def test_dbc_has_exactly_the_contracts_messages_and_lengths():
    assert sorted(m.name for m in DB.messages) == sorted(kind.name for kind in Kind)
    for kind in Kind:
        assert message(kind).length == codec.DLC[kind], kind
        assert not message(kind).is_extended_frame, kind


def test_dbc_ids_are_the_codecs_for_node_1_and_sync_is_not_offset():
    assert node_offset(Kind.SYNC) == 0
    assert message(Kind.SYNC).frame_id == codec.SYNC_ID == 0x080
    for kind in Kind:
        if kind is not Kind.SYNC:
            assert node_offset(kind) == 1, kind
            assert message(kind).frame_id == codec.frame_id(kind, 1), kind
    assert [codec.feedback_id(1), codec.torque_sensor_id(1), codec.torque_cmd_id(1),
            codec.drive_status_id(1), codec.emcy_id(1)] == [0x181, 0x281, 0x201, 0x701, 0x081]


def test_dbc_torque_scales_and_limits_are_the_codecs():
    sensor = message(Kind.TORQUE_SENSOR).get_signal_by_name('torque')
    command = message(Kind.TORQUE_CMD).get_signal_by_name('torque')
    assert (sensor.scale, sensor.offset, sensor.unit) == (codec.SENSOR_TORQUE_SCALE, 0, 'Nm')
    assert (command.scale, command.offset, command.unit) == (codec.CMD_TORQUE_SCALE, 0, 'Nm')
    assert (sensor.minimum, sensor.maximum) == (
        codec.SENSOR_TORQUE_MIN_NM, codec.SENSOR_TORQUE_MAX_NM)
    assert (command.minimum, command.maximum) == (
        codec.CMD_TORQUE_MIN_NM, codec.CMD_TORQUE_MAX_NM)
    # The limits are the int32 raw range, so the codec can reach every raw value.
    assert round(codec.SENSOR_TORQUE_MAX_NM / codec.SENSOR_TORQUE_SCALE) == 2**31 - 1
    assert round(codec.CMD_TORQUE_MIN_NM / codec.CMD_TORQUE_SCALE) == -2**31
    feedback = message(Kind.FEEDBACK)
    motor, load = feedback.get_signal_by_name('motor_pos'), feedback.get_signal_by_name('load_pos')
    assert (motor.length, motor.is_signed, motor.minimum, motor.maximum) == (
        24, True, codec.MOTOR_POS_MIN, codec.MOTOR_POS_MAX)
    assert (load.length, load.is_signed, load.minimum, load.maximum) == (
        24, True, codec.LOAD_POS_MIN, codec.LOAD_POS_MAX)
    for m in DB.messages:
        for signal in m.signals:
            assert signal.byte_order == 'little_endian', (m.name, signal.name)


def test_every_message_ends_with_its_crc_byte():
    for m in DB.messages:
        crc = m.get_signal_by_name('crc')
        assert (crc.start, crc.length, crc.is_signed) == (8 * m.length - 8, 8, False), m.name
        assert m.signals[-1] is crc, m.name


@pytest.mark.parametrize('frame_name, signal, enum', [
    ('DRIVE_STATUS', 'state', faults.DriveState),
    ('DRIVE_STATUS', 'fault_code', faults.FaultCode),
    ('EMCY', 'fault_code', faults.FaultCode),
    ('EMCY', 'error_code', faults.EmcyCode),
    ('TORQUE_SENSOR', 'status', faults.SensorStatus),
])
def test_dbc_value_tables_are_the_enums(frame_name, signal, enum):
    choices = DB.get_message_by_name(frame_name).get_signal_by_name(signal).choices
    assert {int(value): str(name) for value, name in choices.items()} == {
        int(member): member.name.lower() for member in enum}


def test_every_fault_code_has_an_emcy_in_the_dbc_table():
    assert set(faults.EMCY_FOR_FAULT) == set(faults.FaultCode)
    emcy_choices = message(Kind.EMCY).get_signal_by_name('error_code').choices
    for info in faults.EMCY_FOR_FAULT.values():
        assert int(info.error_code) in emcy_choices
    assert faults.EMCY_FOR_FAULT[faults.FaultCode.COMMAND_TIMEOUT].error_code == 0x8130
    assert faults.EMCY_FOR_FAULT[faults.FaultCode.OVERCURRENT].error_code == 0x2310
    assert faults.EMCY_FOR_FAULT[faults.FaultCode.HARDWARE].error_code == 0x5000
    assert faults.describe_fault(2) == 'overcurrent'
    assert faults.describe_fault(200) == 'unknown(200)'


def test_control_choices_are_the_codecs_bits():
    choices = message(Kind.TORQUE_CMD).get_signal_by_name('control').choices
    assert str(choices[codec.CONTROL_ENABLE]) == 'enable'
    assert str(choices[codec.CONTROL_FAULT_RESET]) == 'disable_fault_reset'


# --- encode: the same bytes as cantools --------------------------------------------------

@given(counters)
def test_sync_matches_dbc(counter):
    data = codec.encode_sync(counter)
    assert data == dbc_encode(Kind.SYNC, counter=counter)
    assert codec.decode_sync(data) == (counter,)
    assert codec.decode_sync(data)._asdict() == dbc_decode(Kind.SYNC, data)


@given(counters, motor_counts, load_counts)
def test_feedback_matches_dbc(counter, motor, load):
    data = codec.encode_feedback(counter, motor, load)
    assert data == dbc_encode(Kind.FEEDBACK, counter=counter, motor_pos=motor, load_pos=load)
    assert codec.decode_feedback(data) == (counter, motor, load)
    assert codec.decode_feedback(data)._asdict() == dbc_decode(Kind.FEEDBACK, data)


@given(counters, u8, sensor_torques)
def test_torque_sensor_matches_dbc(counter, status, torque):
    data = codec.encode_torque_sensor(counter, status, torque)
    assert data == dbc_encode(Kind.TORQUE_SENSOR, counter=counter, status=status, torque=torque)
    decoded = codec.decode_torque_sensor(data)
    assert decoded._asdict() == dbc_decode(Kind.TORQUE_SENSOR, data)
    assert (decoded.counter, decoded.status) == (counter, status)
    # Nearest quantum (plus the float error of raw·scale).
    assert abs(decoded.torque - torque) <= 0.5 * codec.SENSOR_TORQUE_SCALE * (1 + 1e-9)


@given(counters, cmd_torques, st.booleans(), st.booleans())
def test_torque_cmd_matches_dbc(counter, torque, enable, fault_reset):
    data = codec.encode_torque_cmd(counter, torque, enable, fault_reset)
    control = int(enable) | int(fault_reset) << 1
    assert data == dbc_encode(Kind.TORQUE_CMD, counter=counter, control=control, torque=torque)
    decoded = codec.decode_torque_cmd(data)
    assert decoded._asdict() == dbc_decode(Kind.TORQUE_CMD, data)
    assert (decoded.counter, decoded.control) == (counter, control)
    assert (decoded.enable, decoded.fault_reset) == (enable, fault_reset)
    assert abs(decoded.torque - torque) <= 0.5 * codec.CMD_TORQUE_SCALE * (1 + 1e-9)


@given(st.integers(0, codec.DRIVE_STATE_MAX), u8, u8)
def test_drive_status_matches_dbc(state, fault_code, heartbeat):
    data = codec.encode_drive_status(state, fault_code, heartbeat)
    assert data == dbc_encode(
        Kind.DRIVE_STATUS, state=state, fault_code=fault_code, heartbeat=heartbeat)
    assert codec.decode_drive_status(data) == (state, fault_code, heartbeat)
    assert codec.decode_drive_status(data)._asdict() == dbc_decode(Kind.DRIVE_STATUS, data)


@given(st.integers(0, 0xFFFF), u8, u8)
def test_emcy_matches_dbc(error_code, error_register, fault_code):
    data = codec.encode_emcy(error_code, error_register, fault_code)
    assert data == dbc_encode(
        Kind.EMCY, error_code=error_code, error_register=error_register, fault_code=fault_code)
    assert codec.decode_emcy(data) == (error_code, error_register, fault_code)
    assert codec.decode_emcy(data)._asdict() == dbc_decode(Kind.EMCY, data)


# --- decode: any bytes on the wire read the same as cantools reads them --------------------

@pytest.mark.parametrize('kind', list(Kind))
@given(raw=st.binary(min_size=8, max_size=8))
def test_decoding_arbitrary_bytes_matches_dbc(kind, raw):
    data = raw[:codec.DLC[kind]]
    assert codec.DECODERS[kind](data)._asdict() == dbc_decode(kind, data)


def test_reserved_bits_are_sent_as_zero_and_ignored():
    assert codec.encode_torque_cmd(1, 0.0, True)[6:] == b'\0\0'
    assert codec.encode_torque_sensor(1, 0, 0.0)[6:] == b'\0\0'
    assert codec.encode_drive_status(0, 0, 0)[3:] == bytes(5)
    assert codec.encode_emcy(0, 0, 0)[4:] == bytes(4)
    noisy = bytes([5, 3, 1, 0, 0, 0, 0xAA, 0x55])
    assert codec.decode_torque_cmd(noisy) == (5, 3, 1e-6)


def test_known_vectors_worked_out_by_hand():
    # Independent of both libraries: little-endian two's complement at the DBC bit positions.
    assert codec.encode_feedback(0x12, -2, -1) == bytes.fromhex('12feffffffffff00')
    assert codec.encode_feedback(1, 0x020304, 0x050607) == bytes.fromhex('0104030207060500')
    assert codec.decode_feedback(bytes.fromhex('00000080000080ab')) == (0, -2**23, -2**23)
    assert codec.encode_torque_cmd(7, -1e-6, True) == bytes.fromhex('0701ffffffff0000')
    assert codec.encode_torque_sensor(9, 2, 0.01) == bytes.fromhex('0902e80300000000')
    assert codec.encode_emcy(0x8130, 0x11, 1) == bytes.fromhex('3081110100000000')
    assert codec.encode_sync(200) == b'\xc8\0'


@pytest.mark.parametrize('torque, raw', [
    (1.4e-6, 1), (1.6e-6, 2), (-1.4e-6, -1), (-1.6e-6, -2), (0.49e-6, 0), (-0.49e-6, 0),
    (2.0, 2_000_000), (-2.0, -2_000_000),
])
def test_command_torque_rounds_to_the_nearest_quantum(torque, raw):
    data = codec.encode_torque_cmd(0, torque, False)
    assert struct.unpack_from('<i', data, 2)[0] == raw
    assert data == dbc_encode(Kind.TORQUE_CMD, counter=0, control=0, torque=torque)


def test_torque_limits_themselves_encode_to_the_raw_extremes():
    for torque, raw in [(codec.CMD_TORQUE_MAX_NM, 2**31 - 1), (codec.CMD_TORQUE_MIN_NM, -2**31)]:
        assert struct.unpack_from('<i', codec.encode_torque_cmd(0, torque, True), 2)[0] == raw
    for torque, raw in [(codec.SENSOR_TORQUE_MAX_NM, 2**31 - 1),
                        (codec.SENSOR_TORQUE_MIN_NM, -2**31)]:
        assert struct.unpack_from('<i', codec.encode_torque_sensor(0, 0, torque), 2)[0] == raw


def test_numpy_scalars_encode_like_python_numbers():
    np = pytest.importorskip('numpy')
    assert codec.encode_torque_cmd(np.int64(3), np.float64(0.5), True) == \
        codec.encode_torque_cmd(3, 0.5, True)
    assert codec.encode_feedback(1, np.int32(-7), np.int64(9)) == codec.encode_feedback(1, -7, 9)


# --- limits: never wraps, names the signal, and cantools refuses too -----------------------

OUT_OF_RANGE = [
    (Kind.SYNC, codec.encode_sync, {'counter': 256}, 'counter'),
    (Kind.SYNC, codec.encode_sync, {'counter': -1}, 'counter'),
    (Kind.FEEDBACK, codec.encode_feedback,
     {'counter': 0, 'motor_pos': 2**23, 'load_pos': 0}, 'motor_pos'),
    (Kind.FEEDBACK, codec.encode_feedback,
     {'counter': 0, 'motor_pos': 0, 'load_pos': -2**23 - 1}, 'load_pos'),
    (Kind.FEEDBACK, codec.encode_feedback,
     {'counter': 0, 'motor_pos': 0, 'load_pos': 2**23}, 'load_pos'),
    (Kind.TORQUE_SENSOR, codec.encode_torque_sensor,
     {'counter': 0, 'status': 256, 'torque': 0.0}, 'status'),
    (Kind.TORQUE_SENSOR, codec.encode_torque_sensor,
     {'counter': 0, 'status': 0, 'torque': 21474.8365}, 'torque'),
    (Kind.DRIVE_STATUS, codec.encode_drive_status,
     {'state': 3, 'fault_code': 0, 'heartbeat': 0}, 'state'),
    (Kind.DRIVE_STATUS, codec.encode_drive_status,
     {'state': 0, 'fault_code': 0, 'heartbeat': 256}, 'heartbeat'),
    (Kind.EMCY, codec.encode_emcy,
     {'error_code': 0x10000, 'error_register': 0, 'fault_code': 0}, 'error_code'),
]


@pytest.mark.parametrize('kind, encode, values, bad', OUT_OF_RANGE)
def test_out_of_range_raises_frame_error_naming_the_signal(kind, encode, values, bad):
    with pytest.raises(FrameError, match=rf'{kind.name}\.{bad} '):
        encode(**values)
    with pytest.raises(EncodeError):
        message(kind).encode(dict(values, crc=0), strict=True)


@given(counters, st.one_of(
    st.floats(min_value=codec.CMD_TORQUE_MAX_NM, exclude_min=True),
    st.floats(max_value=codec.CMD_TORQUE_MIN_NM, exclude_max=True),
    st.just(math.nan)))
def test_command_torque_beyond_range_or_nan_raises(counter, torque):
    with pytest.raises(FrameError, match=r'TORQUE_CMD\.torque '):
        codec.encode_torque_cmd(counter, torque, True)


@given(st.one_of(st.integers(max_value=-1), st.integers(min_value=256)))
def test_counter_beyond_range_raises_in_every_message(counter):
    with pytest.raises(FrameError, match=r'\.counter '):
        codec.encode_sync(counter)
    with pytest.raises(FrameError, match=r'\.counter '):
        codec.encode_feedback(counter, 0, 0)
    with pytest.raises(FrameError, match=r'\.counter '):
        codec.encode_torque_sensor(counter, 0, 0.0)
    with pytest.raises(FrameError, match=r'\.counter '):
        codec.encode_torque_cmd(counter, 0.0, True)


@given(st.one_of(st.integers(max_value=codec.LOAD_POS_MIN - 1),
                 st.integers(min_value=codec.LOAD_POS_MAX + 1)))
def test_load_counts_beyond_int24_raise_never_wrap(load):
    with pytest.raises(FrameError, match=r'FEEDBACK\.load_pos '):
        codec.encode_feedback(0, 0, load)


@pytest.mark.parametrize('bad', [1.5, 2.0, None, '3'])
def test_counts_must_be_integers(bad):
    with pytest.raises(FrameError, match=r'FEEDBACK\.motor_pos '):
        codec.encode_feedback(0, bad, 0)


@pytest.mark.parametrize('bad', [None, '1.0', math.inf, -math.inf])
def test_torque_must_be_a_finite_number(bad):
    with pytest.raises(FrameError, match=r'TORQUE_SENSOR\.torque '):
        codec.encode_torque_sensor(0, 0, bad)


# --- lengths and ids -----------------------------------------------------------------------

@pytest.mark.parametrize('kind', list(Kind))
def test_wrong_dlc_raises_frame_error(kind):
    decode = codec.DECODERS[kind]
    for length in range(0, 17):
        if length == codec.DLC[kind]:
            assert decode(bytes(length)) is not None
            continue
        with pytest.raises(FrameError, match=rf'{kind.name}: DLC {length}, expected'):
            decode(bytes(length))
    with pytest.raises(FrameError):
        decode(None)


@given(nodes)
def test_ids_are_offset_by_the_node_id(node):
    for kind in Kind:
        expected = message(kind).frame_id + node_offset(kind) * (node - 1)
        assert codec.frame_id(kind, node) == expected
        assert codec.classify(expected, node) is kind
        assert codec.identify(expected) == (kind, 0 if kind is Kind.SYNC else node)
    ids = [codec.frame_id(kind, node) for kind in Kind]
    assert len(set(ids)) == len(ids)


def test_ids_of_all_nodes_are_distinct_and_standard():
    all_ids = {codec.SYNC_ID}
    for node in range(codec.NODE_ID_MIN, codec.NODE_ID_MAX + 1):
        own = {codec.frame_id(kind, node) for kind in Kind if kind is not Kind.SYNC}
        assert len(own) == 5
        assert not own & all_ids
        all_ids |= own
    assert len(all_ids) == 1 + 5 * 31
    assert max(all_ids) <= 0x7FF


@given(st.integers(0, 0x7FF), nodes)
def test_classify_agrees_with_identify(arbitration_id, node):
    kind = codec.classify(arbitration_id, node)
    found = codec.identify(arbitration_id)
    if kind is None:
        assert found is None or found[1] != node
    else:
        assert found[0] is kind and found[1] in (0, node)


def test_unknown_and_foreign_ids_are_not_this_nodes():
    assert codec.classify(0x123, 1) is None
    assert codec.identify(0x123) is None
    assert codec.classify(codec.feedback_id(2), 1) is None
    assert codec.identify(codec.feedback_id(2)) == (Kind.FEEDBACK, 2)
    assert codec.classify(0x180, 1) is None  # base id = node 0: not a valid node
    with pytest.raises(FrameError, match='unknown arbitration id 0x123'):
        codec.decode_frame(0x123, bytes(8), 1)
    assert codec.decode_frame(0x185, codec.encode_feedback(1, 2, 3), 5) == (1, 2, 3)


@pytest.mark.parametrize('node', [0, 32, -1, 1.0, True, None])
def test_invalid_node_ids_raise_config_error(node):
    with pytest.raises(ConfigError, match='node_id'):
        codec.frame_id(Kind.FEEDBACK, node)
    with pytest.raises(ConfigError, match='node_id'):
        codec.classify(0x181, node)

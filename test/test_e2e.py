"""End-to-end CRC of the contract's frames: the published CRC, where the DBC puts it, and
what it catches (a payload changed, a frame moved to another id, a random payload)."""

import random
from pathlib import Path

import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tsic_ros.hal import codec, e2e
from tsic_ros.hal.codec import Kind

DB = cantools.database.load_file(
    str(Path(__file__).resolve().parents[1] / 'hw' / 'tsic.dbc'), strict=True)
nodes = st.integers(codec.NODE_ID_MIN, codec.NODE_ID_MAX)
kinds = st.sampled_from(list(Kind))


def reference_crc8(data):
    """CRC-8 SAE J1850 bit by bit, straight from its definition (no table)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def sealed(kind, node, body):
    fid = codec.frame_id(kind, node)
    return fid, e2e.protect(fid, bytes(body) + b'\0')


def test_the_published_check_values():
    # AUTOSAR SWS CRC Library, CRC8 (SAE J1850): '123456789' → 0x4B, and its other vectors.
    assert e2e.crc8(b'123456789') == 0x4B
    assert e2e.crc8(bytes(4)) == 0x59
    assert e2e.crc8(b'\xff\xff\xff\xff') == 0x74
    assert e2e.crc8(bytes.fromhex('f20183')) == 0x37
    assert e2e.crc8(bytes.fromhex('332255aabbccddeeff')) == 0xCB


@given(kinds, nodes, st.binary(min_size=7, max_size=7))
def test_the_crc_covers_the_id_low_byte_first_then_the_payload(kind, node, raw):
    body = raw[:codec.DLC[kind] - 1]
    fid, data = sealed(kind, node, body)
    assert len(data) == codec.DLC[kind]
    assert data[:-1] == body
    assert data[-1] == reference_crc8(bytes((fid & 0xFF, fid >> 8)) + body)
    assert e2e.valid(fid, data)
    # cantools reads the crc signal where the codec's sealing wrote it.
    signals = DB.get_message_by_frame_id(codec.frame_id(kind, 1)).decode(
        data, decode_choices=False)
    assert signals['crc'] == data[-1]


@given(kinds, nodes, st.binary(min_size=7, max_size=7), st.data())
def test_every_single_and_double_bit_error_is_caught(kind, node, raw, draw):
    fid, data = sealed(kind, node, raw[:codec.DLC[kind] - 1])
    bits = 8 * len(data)
    flips = draw.draw(st.lists(st.integers(0, bits - 1), min_size=1, max_size=2, unique=True))
    corrupted = bytearray(data)
    for bit in flips:
        corrupted[bit // 8] ^= 1 << (bit % 8)
    assert not e2e.valid(fid, bytes(corrupted))


@given(nodes, nodes, st.binary(min_size=7, max_size=7))
def test_a_frame_moved_to_another_nodes_id_fails(node, other, body):
    fid, data = sealed(Kind.FEEDBACK, node, body)
    moved = codec.frame_id(Kind.FEEDBACK, other)
    assert e2e.valid(moved, data) == (moved == fid)


def test_a_random_payload_passes_about_one_time_in_256():
    rng = random.Random(11)
    fid = codec.feedback_id(1)
    passed = sum(e2e.valid(fid, rng.randbytes(8)) for _ in range(51_200))
    assert 120 <= passed <= 280  # 200 expected; binomial σ ≈ 14


def test_an_id_outside_the_contract_is_a_programming_error():
    with pytest.raises(KeyError):
        e2e.protect(0x123, bytes(8))


@given(kinds, nodes, st.binary(min_size=7, max_size=7))
def test_check_is_the_endpoints_gate_length_first_then_crc(kind, node, raw):
    fid, data = sealed(kind, node, raw[:codec.DLC[kind] - 1])
    assert e2e.check(fid, data) == e2e.OK
    assert e2e.check(fid, data + b'\0') == e2e.BAD_DLC
    assert e2e.check(fid, data[:-1]) == e2e.BAD_DLC
    assert e2e.check(fid, data[:-1] + bytes(((data[-1] + 1) & 0xFF,))) == e2e.BAD_CRC

"""End-to-end protection of the contract's frames: a CRC-8 over id and payload (issue 11).

CAN's own CRC protects a frame on the wire; it does not stop a faulty or confused node
from sending a well-formed frame on another node's id. So every frame of the contract
(``hw/tsic.dbc``) carries, in its last byte (signal ``crc``), a CRC over its arbitration
id and the rest of its payload, as AUTOSAR's E2E profiles protect a PDU after packing it:
the codec packs the signals, this module seals and checks the frame, the endpoints
(``drive.DriveLink``, ``device.DeviceEndpoint``) do both on every frame. The counter half
of the protection is already in the contract: the cycle frames carry the SYNC counter,
DRIVE_STATUS its heartbeat.

The CRC is CRC-8 SAE J1850 (polynomial 0x1D, initial value 0xFF, final XOR 0xFF, not
reflected; check value 0x4B for ``b'123456789'``), the one of AUTOSAR's E2E profiles 1
and 11. The data id goes first, as two bytes, low then high: so a frame moved to another
id fails the check, and so does a random payload, 255 times in 256.

Derivation of the table: ``_TABLE[b]`` is the register after shifting byte ``b`` through
the polynomial eight times; feeding a byte is then ``crc = _TABLE[crc ^ byte]``.
"""

from typing import Union

from tsic_ros.hal import codec

__all__ = ['BAD_CRC', 'BAD_DLC', 'OK', 'POLYNOMIAL', 'check', 'crc8', 'protect', 'valid']

POLYNOMIAL = 0x1D
_INIT = 0xFF
_XOR_OUT = 0xFF

Data = Union[bytes, bytearray, memoryview]


def _table() -> bytes:
    table = bytearray(256)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ POLYNOMIAL) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return bytes(table)


_TABLE = _table()
_BYTE = tuple(bytes((value,)) for value in range(256))


def _feed(crc: int, data: Data) -> int:
    table = _TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc


def crc8(data: Data) -> int:
    """CRC-8 SAE J1850 of ``data`` (0..255)."""
    return _feed(_INIT, data) ^ _XOR_OUT


def _id_state(arbitration_id: int) -> int:
    return _feed(_INIT, (arbitration_id & 0xFF, arbitration_id >> 8))


# The register after the two id bytes, for every id of the contract: a frame's check then
# feeds only its payload. And each id's data length.
_ID_STATE = {fid: _id_state(fid) for fid in range(0x800) if codec.identify(fid) is not None}
_DLC = {fid: codec.DLC[codec.identify(fid)[0]] for fid in _ID_STATE}

OK, BAD_DLC, BAD_CRC = 0, 1, 2
""":func:`check`'s answers: believe it; a wrong length; a CRC that fails."""


def protect(arbitration_id: int, data: Data) -> bytes:
    """``data`` with its last byte replaced by the CRC over id and the bytes before it.

    :param arbitration_id: an id of the contract (any node, or SYNC).
    :param data: the packed frame (codec ``encode_*``), its full DLC, at least 1 byte.
    :raises KeyError: for an id that is not the contract's (a programming error).
    """
    body = data[:-1]
    return bytes(body) + _BYTE[_feed(_ID_STATE[arbitration_id], body) ^ _XOR_OUT]


def valid(arbitration_id: int, data: Data) -> bool:
    """True when the last byte of ``data`` is the CRC over id and the bytes before it.

    :param arbitration_id: an id of the contract (any node, or SYNC).
    :param data: a received frame of that id, at least 1 byte (check its DLC first).
    """
    state = _ID_STATE[arbitration_id]
    table = _TABLE
    last = len(data) - 1
    for index in range(last):
        state = table[state ^ data[index]]
    return state ^ _XOR_OUT == data[last]


def check(arbitration_id: int, data: Data) -> int:
    """Whether a received frame of the contract is to be believed: OK, BAD_DLC or BAD_CRC.

    The one gate of both endpoints (the controller's link, the drive's end): a frame of
    the wrong length is the bus's ``bad_dlc``, one that fails its CRC the endpoint's
    ``crc_errors``.

    :param arbitration_id: an id of the contract (any node, or SYNC).
    """
    if len(data) != _DLC[arbitration_id]:
        return BAD_DLC
    return OK if valid(arbitration_id, data) else BAD_CRC

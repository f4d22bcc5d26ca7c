"""Named values of the CAN contract: drive states, fault codes, emergency codes.

These mirror the value tables (``VAL_``) of ``hw/tsic.dbc``; ``test/test_codec.py`` checks
that they agree. The fault-code → EMCY mapping is what a drive (or the virtual plant) sends
when it enters a fault, so that both sides of the bus read the same meaning.
"""

from enum import IntEnum, IntFlag
from typing import NamedTuple


class DriveState(IntEnum):
    """DRIVE_STATUS ``state``: the drive's state machine."""

    DISABLED = 0
    ENABLED = 1
    FAULT = 2


class SensorStatus(IntEnum):
    """TORQUE_SENSOR ``status``: anything but OK means the reading is not valid."""

    OK = 0
    FAULT = 1
    OVERRANGE = 2


class FaultCode(IntEnum):
    """Drive-specific fault code (DRIVE_STATUS and EMCY ``fault_code``); 0 = no fault."""

    NONE = 0
    COMMAND_TIMEOUT = 1
    OVERCURRENT = 2
    OVERVOLTAGE = 3
    UNDERVOLTAGE = 4
    OVERTEMPERATURE = 5
    MOTOR_ENCODER = 6
    LOAD_ENCODER = 7
    HARDWARE = 8
    PROTOCOL = 9


class EmcyCode(IntEnum):
    """EMCY ``error_code``, CANopen (CiA 301 / 402) style; 0 = error reset / no error."""

    NO_ERROR = 0x0000
    OVERCURRENT = 0x2310
    OVERVOLTAGE = 0x3210
    UNDERVOLTAGE = 0x3220
    OVERTEMPERATURE = 0x4310
    DEVICE_HARDWARE = 0x5000
    MOTOR_ENCODER = 0x7305
    LOAD_ENCODER = 0x7306
    HEARTBEAT_OR_COMMAND_TIMEOUT = 0x8130
    PROTOCOL_ERROR = 0x8200


class ErrorRegister(IntFlag):
    """EMCY ``error_register`` bits (CANopen object 0x1001)."""

    NONE = 0
    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    DEVICE_PROFILE = 0x20
    MANUFACTURER = 0x80


class EmcyInfo(NamedTuple):
    """The (error_code, error_register) an EMCY frame carries for one fault code."""

    error_code: EmcyCode
    error_register: ErrorRegister


_G = ErrorRegister.GENERIC
EMCY_FOR_FAULT = {
    FaultCode.NONE: EmcyInfo(EmcyCode.NO_ERROR, ErrorRegister.NONE),
    FaultCode.COMMAND_TIMEOUT: EmcyInfo(
        EmcyCode.HEARTBEAT_OR_COMMAND_TIMEOUT, _G | ErrorRegister.COMMUNICATION),
    FaultCode.OVERCURRENT: EmcyInfo(EmcyCode.OVERCURRENT, _G | ErrorRegister.CURRENT),
    FaultCode.OVERVOLTAGE: EmcyInfo(EmcyCode.OVERVOLTAGE, _G | ErrorRegister.VOLTAGE),
    FaultCode.UNDERVOLTAGE: EmcyInfo(EmcyCode.UNDERVOLTAGE, _G | ErrorRegister.VOLTAGE),
    FaultCode.OVERTEMPERATURE: EmcyInfo(
        EmcyCode.OVERTEMPERATURE, _G | ErrorRegister.TEMPERATURE),
    FaultCode.MOTOR_ENCODER: EmcyInfo(EmcyCode.MOTOR_ENCODER, _G | ErrorRegister.DEVICE_PROFILE),
    FaultCode.LOAD_ENCODER: EmcyInfo(EmcyCode.LOAD_ENCODER, _G | ErrorRegister.DEVICE_PROFILE),
    FaultCode.HARDWARE: EmcyInfo(EmcyCode.DEVICE_HARDWARE, _G),
    FaultCode.PROTOCOL: EmcyInfo(EmcyCode.PROTOCOL_ERROR, _G | ErrorRegister.COMMUNICATION),
}
"""Fault code → what its EMCY frame says. Every :class:`FaultCode` has an entry."""


def describe_fault(fault_code: int) -> str:
    """Name of a fault code for messages and diagnostics (``'unknown(42)'`` if not listed).

    :param fault_code: DRIVE_STATUS / EMCY ``fault_code`` (0..255).
    """
    try:
        return FaultCode(fault_code).name.lower()
    except ValueError:
        return f'unknown({fault_code})'

"""Building the standard messages the nodes publish (SPEC §6: standard packages only)."""

import math

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState


def time_msg(t_s):
    """builtin_interfaces/Time of a time in seconds (≥ 0)."""
    ns = int(round(t_s * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_s(stamp):
    """Seconds of a builtin_interfaces/Time."""
    return stamp.sec + stamp.nanosec * 1e-9


def labelled(stamp, labels, values):
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(labels)
    msg.position = [float(v) for v in values]
    return msg


def wrench_z(stamp, frame_id, torque_z_nm):
    msg = WrenchStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.wrench.torque.z = float(torque_z_nm)
    return msg


def joint_state(stamp, joint, position, velocity, effort):
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = [joint]
    msg.position = [float(position)]
    msg.velocity = [float(velocity)]
    msg.effort = [float(effort)]
    return msg


def diagnostics(stamp, name, hardware_id, level, message, values):
    """A DiagnosticArray with one status; values is {key: anything printable}."""
    status = DiagnosticStatus(level=level, name=name, message=message,
                              hardware_id=hardware_id)
    status.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = [status]
    return msg


def _fmt(value):
    if isinstance(value, float):
        return 'nan' if math.isnan(value) else f'{value:.6g}'
    return str(value)

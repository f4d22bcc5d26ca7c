"""Declare a dataclass's fields as ROS 2 parameters, with descriptors, and read them back.

Descriptions carry the unit (taken from the field name's suffix) and the range the
dataclass declares on the field (`tsic_ros.validation.ranged`); validation itself is the
dataclass's, so the node, the offline tools and the YAML files all reject the same values
with the same message.
"""

import contextlib
import dataclasses

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException

from tsic_ros.exceptions import ConfigError
from tsic_ros.validation import ranges_of

_UNITS = (
    ('_nms_rad', 'N·m·s/rad'), ('_nm_rad', 'N·m/rad'), ('_rad_s2', 'rad/s²'),
    ('_rad_s', 'rad/s'), ('_kgm2', 'kg·m²'), ('_per_nm', '1/(N·m)'), ('_arcmin', 'arcmin'),
    ('_nm', 'N·m'), ('_rad', 'rad'), ('_hz', 'Hz'), ('_kg', 'kg'), ('_m', 'm'), ('_s', 's'),
)


def unit_of(name):
    """The unit a field name announces by its suffix ('' when none)."""
    for suffix, unit in _UNITS:
        if name.endswith(suffix):
            return unit
    return ''


def descriptor(name, value, description='', low=None, high=None, read_only=False):
    """A ParameterDescriptor with the unit in its description and an optional range."""
    unit = unit_of(name)
    text = description or name.replace('_', ' ')
    if unit:
        text = f'{text} [{unit}]'
    desc = ParameterDescriptor(name=name, description=text, read_only=read_only)
    if low is not None and high is not None:
        if isinstance(value, bool):
            pass
        elif isinstance(value, int):
            desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
        elif isinstance(value, float):
            desc.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    return desc


def declare_dataclass(node, prefix, instance, skip=()):
    """Declare every field of `instance` as `prefix.field`, defaulting to its value.

    The descriptor shows the field's declared range and its `doc`, if it has them.

    :returns: the names declared, without the prefix
    """
    ranges = ranges_of(instance)
    names = []
    for field in dataclasses.fields(instance):
        if field.name in skip:
            continue
        value = getattr(instance, field.name)
        low, high = ranges.get(field.name, (None, None))
        node.declare_parameter(f'{prefix}.{field.name}', value, descriptor(
            field.name, value, field.metadata.get('doc', ''), low=low, high=high))
        names.append(field.name)
    return names


def read_section(node, prefix, names, overrides=None):
    """{field: value} of the parameters `prefix.field`; `overrides` are {full_name: value}."""
    overrides = overrides or {}
    values = {}
    for name in names:
        full = f'{prefix}.{name}'
        values[name] = overrides[full] if full in overrides else node.get_parameter(full).value
    return values


@contextlib.contextmanager
def parameter_errors():
    """Turn rclpy's parameter exceptions (a value outside its descriptor's range, a wrong
    type) into :class:`~tsic_ros.exceptions.ConfigError`: one line for the user.

    :raises ConfigError: naming the parameter.
    """
    try:
        yield
    except ParameterException as exc:
        raise ConfigError(str(exc)) from None

"""Declare a dataclass's fields as ROS 2 parameters, with descriptors, and read them back.

Descriptions carry the unit (taken from the field name's suffix) and the range the
dataclass declares on the field (`tsic_ros.validation.ranged`); validation itself is the
dataclass's, so the node, the offline tools and the YAML files all reject the same values
with the same message.

The executables run their node with :func:`spin_node`: :func:`init`, then the node
built under :func:`starting_node`. Bad start-up input (a parameter out of range or of the
wrong type, a parameter file missing or malformed, a malformed `--ros-args` rule) is then
a :class:`~tsic_ros.exceptions.ConfigError` naming it, which `console.run_cli` turns into
one line and exit status 2.
"""

import ast
import contextlib
import dataclasses
import os
import re
import sys
import tempfile

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import (
    InvalidParameterTypeException, InvalidParameterValueException, ParameterException)
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from tsic_ros.console import one_line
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


# rclpy's wording (rclpy/node.py, rclpy/exceptions.py), reworded when it matches.
# ParameterException appends ': NAME' to the reason.
_OUT_OF_RANGE = re.compile(
    r'Parameter (\S+) out of range\.? Min: (\S+), Max: (\S+), value: (.*?)(?:: \1)?$')
_WRONG_TYPE = re.compile(r"Trying to set parameter '(.+?)' to '(.*)' of type '(\w+)', "
                         r"expecting type '(\w+)'")
# rcl's: "Couldn't parse params file: '--params-file PATH'. Error: WHY, at FILE.c:LINE".
_PARAMS_FILE = re.compile(r"Couldn't parse params file: '--params-file (.*)'\. Error: (.*)")
_SOURCE_LOCATION = re.compile(r',? at \S+\.c:\d+')


def parameter_message(exc):
    """One line naming the parameter of rclpy's ParameterException `exc`."""
    text = one_line(exc)
    if isinstance(exc, InvalidParameterValueException):
        match = _OUT_OF_RANGE.search(text)
        if match:
            name, low, high, value = match.groups()
            return f'parameter {name}: {value} is out of range [{low}, {high}]'
    elif isinstance(exc, InvalidParameterTypeException):
        match = _WRONG_TYPE.search(text)
        if match:
            name, value, got, expected = match.groups()
            # `-p x:=1` is an integer: a double wants the point.
            hint = f' (write {value}.0)' if (got, expected) == ('INTEGER', 'DOUBLE') else ''
            return f'parameter {name}: {value} is {got}, expected {expected}{hint}'
    return text


def rcl_message(exc):
    """One line for rcl's RCLError `exc` at init, naming the argument or file."""
    text = one_line(_SOURCE_LOCATION.sub('', str(exc)))
    text = text.removeprefix('failed to initialize rcl: ')
    match = _PARAMS_FILE.search(text)
    if not match:
        return text
    path, reason = match.groups()
    try:
        with open(path, 'rb'):
            pass
    except OSError as err:  # rcl says only "Error opening YAML file"
        reason = err.strerror
    return f'parameter file {path}: {reason}'


@contextlib.contextmanager
def _stderr_held():
    """Hold what is written to file descriptor 2 meanwhile (C code included); yields the
    file that holds it."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield held
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


def init(args=None):
    """`rclpy.init(args=args)`, whose bad `--ros-args` (a parameter file missing or
    malformed, a malformed `-p` rule, an unknown argument) raise ConfigError.

    :raises ConfigError: naming the argument or the file.
    """
    # rcl logs "Failed to parse global arguments" on stderr before it raises: one line
    # of ours says it better. What it writes on success is passed on.
    with _stderr_held() as held:
        try:
            rclpy.init(args=args)
        except _rclpy.RCLError as exc:
            raise ConfigError(rcl_message(exc)) from None
        except _rclpy.UnknownROSArgsError as exc:
            raise ConfigError(f'unknown ROS argument: {_unknown(exc)}') from None
        held.seek(0)
        passed_on = held.read()
    if passed_on:
        os.write(2, passed_on)


def _unknown(exc):
    text = str(exc)  # rclpy gives the list's repr: "['--bogus']"
    try:
        return ' '.join(ast.literal_eval(text))
    except (ValueError, SyntaxError, TypeError):
        return text


@contextlib.contextmanager
def parameter_errors():
    """Turn rclpy's parameter exceptions (a value outside its descriptor's range, a wrong
    type) into :class:`~tsic_ros.exceptions.ConfigError`: one line for the user.

    :raises ConfigError: naming the parameter.
    """
    try:
        yield
    except ParameterException as exc:
        raise ConfigError(parameter_message(exc)) from None


@contextlib.contextmanager
def starting_node():
    """Where an executable builds its node: :func:`parameter_errors`, and an error caused
    by a SIGINT or SIGTERM meanwhile is ExternalShutdownException, a stop.

    :raises ConfigError: naming the parameter.
    """
    try:
        with parameter_errors():
            yield
    except Exception:
        if rclpy.ok():
            raise
        # rclpy's signal handler shut the context down under the node being built (a
        # launcher stopping us at once): its RCLError is no fault of the input.
        raise ExternalShutdownException() from None


def spin_node(make_node, args=None):
    """An executable's life: :func:`init`, its node built under :func:`starting_node`,
    spun until a stop (Ctrl-C, SIGTERM, a shutdown), destroyed, ROS shut down.

    A stop is what ends a spin once ``rclpy.ok()`` is false, whatever rclpy raised for it:
    a SIGINT that shuts the context down while the executor builds its wait set surfaces
    as RCLError ("the given context is not valid"), not as ExternalShutdownException (seen
    in CI, where it made the demo's recorder exit 1).

    :param make_node: builds the node (no arguments)
    :returns: the node, destroyed (None when it was never built)
    :raises ConfigError: bad start-up input, naming it.
    """
    init(args)
    node = None
    try:
        with starting_node():
            node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001 - re-raised unless ROS was shut down under the spin
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return node


def check_interface(interface, name='parameter can.interface'):
    """Raise ConfigError unless python-can knows `interface`, before anything opens it.

    :param name: what the user set it with, which starts the message
    :raises ConfigError: naming it and the interfaces there are.
    """
    from can.interfaces import VALID_INTERFACES

    if interface not in VALID_INTERFACES:
        raise ConfigError(f'{name}: {interface!r} is not a python-can interface '
                          f'(one of {", ".join(sorted(VALID_INTERFACES))})')

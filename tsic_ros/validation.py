"""Small checks shared by the parameter objects: each error names the parameter.

A parameter's range is declared once, on its dataclass field (:func:`ranged`): the object
checks it (:func:`check_ranges`), and the nodes show it in the parameter's descriptor
(:func:`ranges_of`), so that the node, the offline tools and the YAML files agree.
"""

import dataclasses
import math

from tsic_ros.exceptions import ConfigError


def require_finite(name, value):
    """:raises ConfigError: if `value` is not a finite real number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f'{name} must be a number, got {value!r}')
    if not math.isfinite(value):
        raise ConfigError(f'{name} must be finite, got {value!r}')
    return float(value)


def require_positive(name, value):
    """:raises ConfigError: unless `value` is finite and > 0."""
    value = require_finite(name, value)
    if value <= 0.0:
        raise ConfigError(f'{name} must be > 0, got {value!r}')
    return value


def require_non_negative(name, value):
    """:raises ConfigError: unless `value` is finite and >= 0."""
    value = require_finite(name, value)
    if value < 0.0:
        raise ConfigError(f'{name} must be >= 0, got {value!r}')
    return value


def require_range(name, value, low, high):
    """:raises ConfigError: unless low <= value <= high."""
    value = require_finite(name, value)
    if not low <= value <= high:
        raise ConfigError(f'{name} must be in [{low}, {high}], got {value!r}')
    return value


def build_dataclass(cls, mapping, section):
    """Build the dataclass `cls` from `mapping`; errors name `section.key`.

    Unknown keys are an error (a typo must not silently keep a default). Values are
    checked against the field's declared type (bool, int, float, str); ints are accepted
    for floats. The dataclass's own `__post_init__` does the range checks.

    :raises ConfigError: on an unknown key, a wrong type or an invalid value.
    """
    import dataclasses

    fields = {f.name: f for f in dataclasses.fields(cls)}
    mapping = dict(mapping or {})
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        raise ConfigError(
            f'unknown parameter {section}.{unknown[0]} (known: {", ".join(sorted(fields))})')
    kwargs = {}
    for key, value in mapping.items():
        kwargs[key] = coerce(f'{section}.{key}', fields[key].type, value)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f'{section}.{exc}') from None


_TYPES = {'bool': bool, 'int': int, 'float': float, 'str': str}


def coerce(name, type_name, value):
    """Check `value` against a dataclass field type given as a name; returns the value.

    :raises ConfigError: if the value has the wrong type.
    """
    if not isinstance(type_name, str):
        type_name = type_name.__name__
    expected = _TYPES[type_name]
    if expected is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if expected is int and isinstance(value, float) and value.is_integer():
        return int(value)
    if not isinstance(value, expected) or (expected is not bool and isinstance(value, bool)):
        raise ConfigError(f'{name} must be {type_name}, got {value!r}')
    return value


def ranged(default, low, high, doc=''):
    """A dataclass field whose value must lie in [low, high] (shown in ROS descriptors)."""
    return dataclasses.field(default=default, metadata={'range': (low, high), 'doc': doc})


def ranges_of(cls_or_instance):
    """{field name: (low, high)} of the fields declared with :func:`ranged`."""
    return {f.name: f.metadata['range'] for f in dataclasses.fields(cls_or_instance)
            if 'range' in f.metadata}


def check_ranges(instance):
    """Check every :func:`ranged` field of a dataclass instance.

    :raises ConfigError: naming the first field out of its range.
    """
    for name, (low, high) in ranges_of(instance).items():
        require_range(name, getattr(instance, name), low, high)

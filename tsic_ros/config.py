"""Configuration files and overrides shared by the command-line tools and the nodes.

A file is YAML with one mapping per section (`control`, `plant`, `scenario`,
`experiment`, ...). A ROS 2 parameter file (`node: {ros__parameters: {...}}`) is accepted
too: its mappings are read as the sections, and its other parameters (`autostart`,
`rate_hz`, ...) are the node's own scalars, kept apart so that a tool can report them as
not used instead of failing on them. So one file serves `ros2 run` and the offline tools.

Which sections exist and what they build is not decided here (this module sits below
every layer): see :mod:`tsic_ros.runtime.sections`.
"""

import dataclasses
import os

from tsic_ros.exceptions import ConfigError

__all__ = ['Config', 'apply_overrides', 'load_file', 'package_share_dir', 'parse_value']


@dataclasses.dataclass(frozen=True)
class Config:
    """What one or more config files hold, merged in order.

    :param sections: {section: {key: value}}
    :param scalars: {name: value}, the node-level parameters of ROS 2 parameter files
        that are not sections (`autostart`, `joint_name`, `rate_hz`, ...)
    """

    sections: dict = dataclasses.field(default_factory=dict)
    scalars: dict = dataclasses.field(default_factory=dict)


def package_share_dir():
    """The folder holding `config/` and `hw/`: the source tree or `share/tsic_ros`."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    if os.path.isdir(os.path.join(here, 'config')):
        return here
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory('tsic_ros')
    except Exception:  # noqa: BLE001 - no ament index: the source tree is all there is
        return here


def load_file(*paths):
    """Read config files into one :class:`Config`; later files win, key by key.

    No path gives an empty Config. A node's mapping parameters are sections, its other
    parameters (scalars and arrays, as ROS 2 allows) go to `scalars`. In a plain file
    every top-level entry must be a section.

    :raises ConfigError: if a file is missing or not YAML, if a plain file's entry or a
        `ros__parameters` is not a mapping, if a parameter has no value, or if one name
        is a section in one place and a scalar in another; the message names the file.
    """
    config = Config()
    for path in paths:
        _load_one(path, config)
    return config


def _load_one(path, config):
    import yaml

    try:
        with open(path, encoding='utf-8') as stream:
            data = yaml.safe_load(stream)
    except OSError as exc:
        raise ConfigError(f'cannot read config file {path}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise ConfigError(f'config file {path} is not valid YAML: {exc}') from None
    data = data or {}
    if not isinstance(data, dict):
        raise ConfigError(f'config file {path} must hold a mapping of sections')
    for key, value in data.items():
        if isinstance(value, dict) and 'ros__parameters' in value:
            params = value['ros__parameters'] or {}
            if not isinstance(params, dict):
                raise ConfigError(f'{path}: {key}.ros__parameters must be a mapping')
            for name, body in params.items():
                if isinstance(body, dict):
                    _merge_section(config, name, body, path)
                else:
                    _merge_scalar(config, name, body, path)
        else:
            _merge_section(config, key, value, path)


def _merge_section(config, section, body, path):
    if not isinstance(body, dict):
        raise ConfigError(f'{path}: section {section!r} must be a mapping')
    if section in config.scalars:
        raise ConfigError(f'{path}: {section!r} is a section here but a parameter '
                          'in an earlier file')
    config.sections.setdefault(section, {}).update(body)


def _merge_scalar(config, name, value, path):
    # ROS 2 refuses a parameter without a value; refuse it here too rather than guess.
    if value is None:
        raise ConfigError(f'{path}: parameter {name!r} has no value')
    if name in config.sections:
        raise ConfigError(f'{path}: {name!r} is a parameter here but a section '
                          'in an earlier file')
    config.scalars[name] = value


def parse_value(text):
    """A command-line value: bool, int, float, or else the string itself."""
    lowered = text.strip().lower()
    if lowered in ('true', 'false'):
        return lowered == 'true'
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def apply_overrides(config, assignments, known_sections):
    """Apply `section.key=value` strings to `config` (a dict of dicts) in place.

    :param config: {section: {key: value}}, e.g. :attr:`Config.sections`
    :raises ConfigError: on a malformed assignment or an unknown section.
    """
    for item in assignments or ():
        name, sep, text = item.partition('=')
        section, dot, key = name.strip().partition('.')
        if not sep or not dot or not key:
            raise ConfigError(f'override {item!r} must look like section.key=value')
        if section not in known_sections:
            raise ConfigError(f'unknown section {section!r} in override {item!r} '
                              f'(known: {", ".join(known_sections)})')
        config.setdefault(section, {})[key] = parse_value(text)
    return config

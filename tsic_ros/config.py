"""Configuration files and overrides shared by the command-line tools and the nodes.

A file is YAML with one mapping per section (`controller`, `plant`, `scenario`,
`experiment`, ...). A ROS 2 parameter file (`node: {ros__parameters: {...}}`) is accepted
too: its parameters are read as the sections, so one file serves `ros2 run` and the
offline tools.
"""

import os

from tsic_ros.exceptions import ConfigError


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


def load_file(path):
    """Read a config file into {section: {key: value}}.

    :raises ConfigError: if the file is missing, not YAML, or not a mapping of mappings.
    """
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
    merged = {}
    for key, value in data.items():
        if isinstance(value, dict) and 'ros__parameters' in value:
            value = value['ros__parameters']
            for section, body in (value or {}).items():
                _merge_section(merged, section, body, path)
        else:
            _merge_section(merged, key, value, path)
    return merged


def _merge_section(merged, section, body, path):
    if not isinstance(body, dict):
        raise ConfigError(f'{path}: section {section!r} must be a mapping')
    merged.setdefault(section, {}).update(body)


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

"""Console entry points: `tsic-NAME` in a plain venv, `lib/tsic_ros/NAME` for `ros2 run`.

Each entry imports its module only when called, so a command that needs no rclpy (the
offline experiments, the analysis) starts fast and works without a ROS environment.
"""

import importlib
import os
import sys

_ENTRIES = {
    'controller': 'tsic_ros.nodes.controller_node',
    'plant': 'tsic_ros.nodes.plant_node',
    'recorder': 'tsic_ros.nodes.recorder_node',
    'analyze': 'tsic_ros.analysis.analyze_cli',
    'experiment': 'tsic_ros.sim.experiment_cli',
    'demo': 'tsic_ros.tools.demo',
    'bench': 'tsic_ros.tools.bench',
    'move': 'tsic_ros.nodes.move_cli',
    'rig': 'tsic_ros.tools.rig',
    'calibrate': 'tsic_ros.tools.calibrate',
    'flood': 'tsic_ros.tools.flood',
}


def ensure_ament_prefix():
    """Make the running Python's prefix an ament prefix, as the PyPI ROS wheels need, and
    keep ROS 2 discovery on this host unless the user chose otherwise.

    A sourced ROS workspace keeps its own AMENT_PREFIX_PATH; only a plain venv is added.
    A default rclpy node sends DDS discovery out of the network interface (SPEC §9):
    `ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET` (or `SYSTEM_DEFAULT`) opens it again.
    """
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    marker = os.path.join(sys.prefix, 'share', 'ament_index')
    if sys.prefix not in prefixes and os.path.isdir(marker):
        os.environ['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes + [sys.prefix])


def _run(name):
    ensure_ament_prefix()
    module = importlib.import_module(_ENTRIES[name])
    return module.main()


def controller():
    return _run('controller')


def plant():
    return _run('plant')


def recorder():
    return _run('recorder')


def analyze():
    return _run('analyze')


def experiment():
    return _run('experiment')


def demo():
    return _run('demo')


def bench():
    return _run('bench')


def move():
    return _run('move')


def rig():
    return _run('rig')


def calibrate():
    return _run('calibrate')


def flood():
    return _run('flood')

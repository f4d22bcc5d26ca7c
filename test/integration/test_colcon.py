"""A colcon workspace build of the package, and its executables run as `ros2 run` finds them.

The package sources are copied into ``<tmp>/ws/src/tsic_ros`` and built there with colcon
from PyPI (colcon-core, colcon-ros, colcon-python-setup-py; pinned in requirements.txt),
run by the venv's Python.  The install space must hold every executable in
``lib/tsic_ros/`` and the ament index marker, package.xml, config and hw in ``share/``.
The executables are then resolved exactly as ``ros2 run tsic_ros NAME`` resolves them
(ament index -> package prefix -> ``lib/tsic_ros/NAME``) in the environment that the
install space's ``local_setup.sh`` sets up, and started.  The venv also holds an editable
install of tsic_ros, so the tests check that the installed copy is the one that runs.
"""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest
from ament_index_python.packages import get_package_prefix
from pipe_lines import PipeLines

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
VENV_BIN = os.path.dirname(sys.executable)
PACKAGE = 'tsic_ros'
SOURCES = ['package.xml', 'setup.py', 'setup.cfg', 'resource', 'tsic_ros', 'config', 'hw']
EXECUTABLES = ['controller', 'plant', 'recorder', 'analyze', 'experiment', 'demo', 'bench',
               'move', 'rig', 'calibrate', 'flood']
BUILD_TIMEOUT_S = 300
DOMAIN_ID = 150 + os.getpid() % 80  # 150..229: apart from test_recorder's 1..101

# rclpy's first node imports rosidl_parser -> lark-parser, which warns on Python 3.11.
pytestmark = pytest.mark.filterwarnings('ignore::DeprecationWarning:lark.utils')


def _clean_env(**extra):
    """The test's environment with the venv first on PATH and nothing of a workspace."""
    env = {k: v for k, v in os.environ.items()
           if k not in ('PYTHONPATH', 'COLCON_PREFIX_PATH', 'COLCON_CURRENT_PREFIX')}
    env['PATH'] = os.pathsep.join([VENV_BIN, env.get('PATH', '')])
    env['AMENT_PREFIX_PATH'] = sys.prefix
    env.update(extra)
    return env


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    """Build the package with colcon once; return (workspace, install prefix, build time)."""
    ws = tmp_path_factory.mktemp('colcon') / 'ws'
    src = ws / 'src' / PACKAGE
    src.mkdir(parents=True)
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info')
    for name in SOURCES:
        path = os.path.join(ROOT, name)
        if os.path.isdir(path):
            shutil.copytree(path, src / name, ignore=ignore)
        else:
            shutil.copy2(path, src / name)
    colcon = os.path.join(VENV_BIN, 'colcon')
    assert os.access(colcon, os.X_OK), f'{colcon} missing: colcon is in requirements.txt'
    env = _clean_env(COLCON_HOME=str(ws / '.colcon_home'))  # no user defaults/mixins
    start = time.monotonic()
    proc = subprocess.run(
        [colcon, 'build', '--event-handlers', 'console_direct-'],
        cwd=ws, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True,
        timeout=BUILD_TIMEOUT_S)
    elapsed = time.monotonic() - start
    log = ws / 'log' / 'latest_build' / PACKAGE / 'stdout_stderr.log'
    details = log.read_text() if log.exists() else ''
    assert proc.returncode == 0, (f'colcon build failed ({proc.returncode}):\n{proc.stdout}\n'
                                  f'{proc.stderr}\n{details}')
    return ws, ws / 'install' / PACKAGE, elapsed


@pytest.fixture(scope='module')
def run_env(workspace):
    """The environment after `. install/local_setup.sh` on top of the venv (as for ros2 run)."""
    ws, prefix, _ = workspace
    dump = subprocess.run(
        ['sh', '-c', '. install/local_setup.sh && exec "$0" -c '
         '"import json, os; print(json.dumps(dict(os.environ)))"', sys.executable],
        cwd=ws, env=_clean_env(), capture_output=True, text=True, timeout=60, check=True)
    env = json.loads(dump.stdout.strip().splitlines()[-1])
    site = str(prefix / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}'
               / 'site-packages')
    assert env['AMENT_PREFIX_PATH'].split(os.pathsep) == [str(prefix), sys.prefix]
    assert env['PYTHONPATH'].split(os.pathsep)[0] == site
    env.update(ROS_DOMAIN_ID=str(DOMAIN_ID), PYTHONUNBUFFERED='1',
               PYTHONDONTWRITEBYTECODE='1', RCUTILS_LOGGING_BUFFERED_STREAM='0',
               RCUTILS_COLORIZED_OUTPUT='0')
    return env


def resolve(env, name):
    """`ros2 run tsic_ros NAME`: ament index -> package prefix -> lib/tsic_ros/NAME."""
    saved = os.environ.get('AMENT_PREFIX_PATH')
    os.environ['AMENT_PREFIX_PATH'] = env['AMENT_PREFIX_PATH']
    try:
        prefix = get_package_prefix(PACKAGE)
    finally:
        if saved is None:
            del os.environ['AMENT_PREFIX_PATH']
        else:
            os.environ['AMENT_PREFIX_PATH'] = saved
    path = os.path.join(prefix, 'lib', PACKAGE, name)
    assert os.path.isfile(path) and os.access(path, os.X_OK), path
    return path


def test_install_layout(workspace):
    ws, prefix, elapsed = workspace
    print(f'colcon build: {elapsed:.1f} s')
    for name in EXECUTABLES:
        path = prefix / 'lib' / PACKAGE / name
        assert path.is_file(), f'{path} missing'
        assert os.access(path, os.X_OK), f'{path} not executable'
    # Only the `ros2 run` names there; the tsic-* commands are the plain environment's.
    assert sorted(os.listdir(prefix / 'lib' / PACKAGE)) == sorted(EXECUTABLES)
    for name in EXECUTABLES:
        assert os.access(os.path.join(VENV_BIN, f'tsic-{name}'), os.X_OK), f'tsic-{name}'
        assert not os.path.exists(os.path.join(VENV_BIN, name)), f'{name} in {VENV_BIN}'
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file()
    share = prefix / 'share' / PACKAGE
    for rel in ['package.xml', 'config/controller.yaml', 'config/plant.yaml', 'hw/tsic.dbc']:
        assert (share / rel).is_file(), f'{share / rel} missing'
    assert (share / 'package.xml').read_bytes() == open(os.path.join(ROOT, 'package.xml'),
                                                        'rb').read()
    # The scripts run the interpreter that built them: the venv's, which has rclpy.
    with open(prefix / 'lib' / PACKAGE / 'plant') as f:
        shebang = f.readline()
    assert shebang.startswith('#!')
    assert os.path.realpath(shebang[2:].strip()) == os.path.realpath(sys.executable)


def test_resolves_to_install_space(workspace, run_env):
    ws, prefix, _ = workspace
    assert resolve(run_env, 'plant') == str(prefix / 'lib' / PACKAGE / 'plant')


def test_imports_the_installed_copy(workspace, run_env, tmp_path):
    ws, prefix, _ = workspace
    site = prefix / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}'
    out = subprocess.run([sys.executable, '-c', 'import tsic_ros; print(tsic_ros.__file__)'],
                         cwd=tmp_path, env=run_env, capture_output=True, text=True,
                         timeout=60, check=True).stdout.strip()
    assert out.startswith(str(site) + os.sep), out
    # And the executable itself, not only a bare interpreter: Python's verbose import log
    # names the file each module was loaded from.
    proc = subprocess.run([resolve(run_env, 'experiment'), '--help'], cwd=tmp_path,
                          env=dict(run_env, PYTHONVERBOSE='1'), capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    loaded = [line.split(' from ', 1)[1].strip().strip("'") for line in proc.stderr.splitlines()
              if line.startswith('# code object from') and f'{os.sep}tsic_ros{os.sep}' in line]
    cli = re.compile(r'[/\\]tsic_ros[/\\](__pycache__[/\\])?cli\.')
    assert any(cli.search(p) for p in loaded), loaded  # .py, or its .pyc if compiled
    outside = [p for p in loaded if not p.startswith(str(site) + os.sep)]
    assert not outside, f'tsic_ros modules loaded from outside the install space: {outside}'


def test_experiment_help(run_env, tmp_path):
    proc = subprocess.run([resolve(run_env, 'experiment'), '--help'], cwd=tmp_path,
                          env=run_env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith('usage:'), proc.stdout
    assert 'Traceback' not in proc.stderr


def test_analyze_missing_bag(run_env, tmp_path):
    missing = tmp_path / 'no-such-run.mcap'
    proc = subprocess.run([resolve(run_env, 'analyze'), str(missing)], cwd=tmp_path,
                          env=run_env, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert 'Traceback' not in proc.stderr
    assert str(missing) in lines[0]


def _plant_parameter(name, timeout_s):
    """Ask the running plant node for a parameter over ROS (answers only once it spins)."""
    import rclpy
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    node = rclpy.create_node('colcon_test_probe', context=context)
    try:
        client = node.create_client(GetParameters, '/plant/get_parameters')
        assert client.wait_for_service(timeout_sec=timeout_s), 'no /plant/get_parameters'
        future = client.call_async(GetParameters.Request(names=[name]))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        executor.shutdown()
        assert future.done(), f'/plant/get_parameters did not answer in {timeout_s} s'
        return future.result().values[0].string_value
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_plant_node_runs_and_stops_on_sigint(run_env, tmp_path, monkeypatch):
    monkeypatch.setenv('AMENT_PREFIX_PATH', run_env['AMENT_PREFIX_PATH'])  # for the probe
    cmd = [resolve(run_env, 'plant'), '--ros-args', '-p', 'can.interface:=virtual',
           '-p', f'can.channel:=colcon{os.getpid()}']
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=run_env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = PipeLines(proc.stdout)
    try:
        started = out.wait_for('plant on CAN', 60)
        assert started, f'plant did not log that it runs:\n{out.text()}'
        assert proc.poll() is None
        # The log line comes from the node's constructor; SIGINT before rclpy.spin has
        # built its executor trips an rclpy bug (Executor.__del__ on a half-built executor
        # prints a traceback). A parameter-service answer proves the executor spins.
        assert _plant_parameter('can.interface', 30) == 'virtual'
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = out.until_closed()
    assert code == 0, text
    assert 'Traceback' not in text, text

"""`tsic-rig` (plant, controller, recorder as processes) with `tsic-move` against it.

The rigs run the controller in `free_run` (lockstep, use_sim_time): in `timer` mode at
1 kHz on this shared 2-core host the controller latched `drive silent` (10 missed cycles:
a 10 ms stall of either process) in most start-ups while another job ran (see the
report of issue 12); lockstep has no deadline to miss, so these tests do not depend on
the host's load. Each rig gets a ROS domain of its own (from the pid) and its own UDP
port (tsic-rig picks a free one). Every wait is a condition with a timeout.
"""

import os
import re
import signal
import subprocess
import sys
import time

import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from tsic_ros import topics
from tsic_ros.tools import rig as rig_tool

from pipe_lines import PipeLines

BIN = os.path.dirname(sys.executable)
# 102..141: apart from the other tests' domains, and low enough that Fast DDS's ports
# (7400 + 250·domain + …) stay below the rigs' UDP ports (44000 on).
DOMAIN = 102 + 2 * (os.getpid() % 20)
START_TIMEOUT_S = 90.0
MOVE_TIMEOUT_S = 90.0
STOP_TIMEOUT_S = 60.0

pytestmark = pytest.mark.filterwarnings('ignore::DeprecationWarning:lark.utils')


class _Rig:
    """`tsic-rig --free-run` as a subprocess, its output read as it comes."""

    def __init__(self, out_dir, domain):
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1')
        # In lockstep the simulation may outrun tsic-move's stream, which samples its
        # quintic at the newest /joint_states stamp: when it falls behind, consecutive
        # setpoints lie more than the default limits.setpoint_step_max_rad (0.1 rad)
        # apart and are refused (in the clean-clone CI it stopped 0.37 rad short). The
        # step limit is test_limits_node's; here a stream is to arrive.
        params = out_dir / 'rig_controller.yaml'
        params.write_text('controller:\n  ros__parameters:\n    limits:\n'
                          '      setpoint_step_max_rad: 1.0\n')
        self.proc = subprocess.Popen(
            [os.path.join(BIN, 'tsic-rig'), '--free-run', '--out', str(out_dir),
             '--log-level', 'warn', '--config', str(params)],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, env=self.env)
        self.out = PipeLines(self.proc.stdout)
        self.pids = {}
        self.peaks = []  # |τ̂ext| peaks tsic-move reported, N·m

    def wait_running(self):
        found = self.out.wait_for(r'tsic-rig: running', START_TIMEOUT_S)
        assert found, f'the rig did not come up:\n{self.out.text()}'
        for name in ('plant', 'recorder', 'controller'):
            match = self.out.wait_for(rf'started {name} \(pid (\d+)', 0)
            self.pids[name] = int(match.group(1))

    def bag(self):
        return self.out.wait_for(r'bag (\S+rig_\S+)', 0).group(1)

    def wait(self, timeout_s):
        try:
            code = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            code = None
        self.out.until_closed(10)
        return code

    def kill(self):
        """Whatever is left, by pid (the rig, then its children)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for pid in self.pids.values():
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f'/proc/{pid}/stat', encoding='ascii') as f:
        return f.read().rsplit(')', 1)[1].split()[0] != 'Z'


def _wait_gone(pids, timeout_s):
    deadline = time.monotonic() + timeout_s
    while any(_alive(p) for p in pids):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _move(env, *argv, timeout_s=MOVE_TIMEOUT_S):
    return subprocess.run([os.path.join(BIN, 'tsic-move'), *argv], capture_output=True,
                          text=True, timeout=timeout_s, env=env)


@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    rig = _Rig(tmp_path_factory.mktemp('rig'), DOMAIN)
    try:
        rig.wait_running()
        yield rig
    finally:
        rig.kill()


def test_move_arrives_and_reports_error_and_peak(rig):
    proc = _move(rig.env, '1.0', '--duration', '1', '--tolerance', '0.005')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    match = re.search(r'arrived: final error ([-+\d.e]+) rad, peak \|tau_ext\| ([\d.e]+) N',
                      proc.stdout)
    assert match, proc.stdout
    assert abs(float(match.group(1))) <= 0.005
    # Free motion of the balanced link: τ̂ext stays small, but the move shows in it.
    peak = float(match.group(2))
    assert 0.0 < peak < 1.0
    rig.peaks.append(peak)
    assert proc.stderr == ''


def test_move_with_an_impossible_timeout_exits_1(rig):
    proc = _move(rig.env, '0.0', '--duration', '1', '--timeout', '0.2')
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert 'not arrived: final error' in proc.stdout
    assert proc.stderr.startswith('tsic-move: failed: not arrived after 0.2 s'), proc.stderr
    assert 'Traceback' not in proc.stderr


def test_setpoint_stream_arrives(rig):
    # From rest: the test before left a trajectory running, and a setpoint more than
    # limits.setpoint_step_max_rad from the command in force is refused (on_violation:
    # reject), so a stream that starts while it runs loses its first points.
    settled = _move(rig.env, '0.0', '--duration', '1')
    assert settled.returncode == 0, settled.stdout + settled.stderr
    proc = _move(rig.env, '0.5', '--duration', '1', '--setpoint')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'setpoints on /controller/setpoint' in proc.stdout
    error = float(re.search(r'final error ([-+\d.e]+) rad', proc.stdout).group(1))
    assert abs(error) <= 0.005


def test_move_bad_input_exits_2_in_one_line(rig):
    proc = _move(rig.env, '0.5', 'nan', '--duration', '1')
    assert proc.returncode == 2
    assert proc.stdout == ''
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("tsic-move: error: argument POSITION: 'nan' is not finite")


def test_sigint_stops_all_three_and_the_bag_reads_in_rosbags(rig):
    rig.proc.send_signal(signal.SIGINT)
    code = rig.wait(STOP_TIMEOUT_S)
    text = rig.out.text()
    assert code == 0, text
    assert 'stopped: controller exited with 0, recorder exited with 0, plant exited with 0' \
        in text, text
    assert _wait_gone(rig.pids.values(), 10), f'children left: {rig.pids}'
    assert 'Traceback' not in text, text
    bag = rig.bag()
    assert os.path.isfile(os.path.join(bag, 'metadata.yaml'))
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        sensor = [c for c in reader.connections if c.topic == topics.TORQUE_SENSOR]
        assert sensor and sensor[0].msgtype == 'geometry_msgs/msg/WrenchStamped'
        assert sum(1 for _ in reader.messages(connections=sensor)) == counts[
            topics.TORQUE_SENSOR]
        estimate = [c for c in reader.connections if c.topic == topics.EXTERNAL_TORQUE]
        peak = max(abs(store.deserialize_cdr(raw, c.msgtype).wrench.torque.z)
                   for c, _, raw in reader.messages(connections=estimate))
    assert counts[topics.TORQUE_SENSOR] > 1000, counts
    assert counts[topics.JOINT_STATES] > 1000, counts
    # The moves are in the bag: its τ̂ext peaks at least where tsic-move saw one (printed
    # to 4 decimals).
    assert rig.peaks and peak >= max(rig.peaks) - 1e-4, (peak, rig.peaks)


def test_a_child_that_dies_stops_the_rig_naming_it(tmp_path):
    rig = _Rig(tmp_path, DOMAIN + 1)
    try:
        rig.wait_running()
        os.kill(rig.pids['plant'], signal.SIGKILL)
        code = rig.wait(STOP_TIMEOUT_S)
        text = rig.out.text()
        assert code == 1, text
        assert re.search(rf'failed: plant \(pid {rig.pids["plant"]}\) killed by SIGKILL; '
                         'stopping the others', text), text
        assert 'stopped: controller exited with 0, recorder exited with 0, plant killed ' \
            'by SIGKILL' in text, text
        assert _wait_gone(rig.pids.values(), 10)
        assert os.path.isfile(os.path.join(rig.bag(), 'metadata.yaml'))
    finally:
        rig.kill()


@pytest.mark.parametrize('argv, names', [
    (['--channel', 'ff02::1'], '--channel'),          # link-local: leaves the host
    (['--channel', '239.0.0.1'], '--channel'),
    (['--interface', 'socketcan'], '--channel'),
    (['--interface', 'virtual'], '--interface'),
    (['--interface', 'socketcan', '--channel', 'vcan0', '--port', '5000'], '--port'),
    (['--duration', '0'], '--duration'),
    (['--domain-id', '300'], '--domain-id'),
    (['--config', '/no/such/file.yaml'], '--config'),
    (['--hardware'], '--hardware'),                   # a real drive is on socketcan
    (['--hardware', '--interface', 'socketcan', '--channel', 'can0', '--free-run'],
     '--free-run'),
])
def test_rig_bad_input_names_the_argument(capsys, argv, names):
    assert rig_tool.main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ''
    assert err.count('\n') == 1 and names in err, err


def test_rig_names_a_malformed_config(tmp_path, capsys):
    config = tmp_path / 'rig.yaml'
    config.write_text('controller:\n  ros__parameters:\n    loop: [unclosed\n')
    assert rig_tool.main(['--config', str(config)]) == 2
    out, err = capsys.readouterr()
    assert out == '' and err.count('\n') == 1 and f'{config} is not valid YAML' in err, err


def test_hardware_starts_no_virtual_plant(tmp_path):
    """With --hardware the rig starts recorder and controller only. This host has no
    kernel CAN, so the controller cannot configure on can0: the rig says so and stops."""
    proc = subprocess.run(
        [os.path.join(BIN, 'tsic-rig'), '--hardware', '--interface', 'socketcan', '--channel',
         'can0', '--out', str(tmp_path), '--domain-id', str(DOMAIN + 3)],
        capture_output=True, text=True, timeout=START_TIMEOUT_S)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 1, text
    assert 'started recorder' in text and 'started controller' in text
    assert 'started plant' not in text
    assert 'the controller did not configure' in text, text


def test_rig_bus_defaults_stay_on_the_host():
    args = rig_tool.parse_args([])
    assert args.interface == 'udp_multicast'
    assert rig_tool.is_interface_local(args.channel)
    assert rig_tool.is_interface_local('ff01::1') and not rig_tool.is_interface_local('ff15::1')
    port = rig_tool.free_port()
    assert rig_tool.PORT_BASE <= port < rig_tool.PORT_BASE + rig_tool.PORT_SPAN


@pytest.mark.parametrize('script, sibling', [('rig', 'plant'), ('tsic-rig', 'tsic-plant')])
def test_rig_starts_the_nodes_beside_itself(tmp_path, monkeypatch, script, sibling):
    # `ros2 run tsic_ros rig` runs lib/tsic_ros/rig, whose nodes are lib/tsic_ros/plant ...
    for name in (script, sibling):
        path = tmp_path / name
        path.write_text('#!/bin/sh\n')
        path.chmod(0o755)
    monkeypatch.setattr(sys, 'argv', [str(tmp_path / script)])
    assert rig_tool.executable('plant') == [str(tmp_path / sibling)]

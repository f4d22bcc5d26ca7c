"""Bad start-up input is one line and exit 2; a failed autostart says so; no child outlives
`tsic-demo` (issue 11, item 9).

The executables are the installed ones in the venv's bin, run as a user runs them. The
bad-input cases fail before any discovery; the others get a ROS domain of their own (odd
103..141: test_rig takes the even ones). Every wait is a condition with a timeout.
"""

import os
import signal
import subprocess
import sys
import time

import pytest

BIN = os.path.dirname(sys.executable)
DOMAIN = 103 + 2 * (os.getpid() % 20)
MALFORMED = 'controller:\n  ros__parameters:\n    loop: [unclosed\n'

pytestmark = pytest.mark.filterwarnings('ignore::DeprecationWarning:lark.utils')


def _env(**extra):
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', **extra)


def _wait(condition, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')
        time.sleep(0.02)


CASES = [
    ('controller', ['-p', 'loop.rate_hz:=0.0'], 'loop.rate_hz'),
    ('controller', ['-p', 'control.kp:=-5.0'], 'control.kp'),
    ('controller', ['-p', 'can.interface:=nosuch'], "can.interface: 'nosuch'"),
    ('controller', ['--params-file', '/nonexistent.yaml'], '/nonexistent.yaml'),
    ('controller', ['--params-file', '{malformed}'], '{malformed}'),
    ('plant', ['-p', 'rate_hz:=0.0'], 'rate_hz'),
    ('plant', ['-p', 'can.interface:=nosuch'], "can.interface: 'nosuch'"),
    ('plant', ['--params-file', '/nonexistent.yaml'], '/nonexistent.yaml'),
    ('plant', ['--params-file', '{malformed}'], '{malformed}'),
    ('recorder', ['-p', 'chunk_size_bytes:=1'], 'chunk_size_bytes'),
    ('recorder', ['--params-file', '/nonexistent.yaml'], '/nonexistent.yaml'),
    ('recorder', ['--params-file', '{malformed}'], '{malformed}'),
]


@pytest.mark.parametrize('exe,args,named', CASES,
                         ids=[f'{e}:{" ".join(a)}' for e, a, _ in CASES])
def test_bad_start_up_input_is_one_line_and_exit_2(tmp_path, exe, args, named):
    malformed = tmp_path / 'malformed.yaml'
    malformed.write_text(MALFORMED)
    args = [a.format(malformed=malformed) for a in args]
    named = named.format(malformed=malformed)
    # cwd: a recorder that started after all would leave its bag here, not in runs/.
    proc = subprocess.run([os.path.join(BIN, f'tsic-{exe}'), '--ros-args', *args],
                          capture_output=True, text=True, timeout=60, env=_env(),
                          cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert 'Traceback' not in proc.stdout + proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f'{exe}: error: ') and named in lines[0], lines[0]


@pytest.mark.parametrize('args, named', [
    (['--interface', 'nosuch', '--channel', 'x'], "--interface: 'nosuch'"),
    (['--interface', 'socketcan'], '--channel'),
    (['--out', '{file}'], '{file}'),
    (['--bogus'], '--bogus'),
])
def test_demo_bad_input_is_one_line_and_exit_2(tmp_path, args, named):
    taken = tmp_path / 'a_file'
    taken.write_text('')
    args = [a.format(file=taken) for a in args]
    named = named.format(file=taken)
    proc = subprocess.run([os.path.join(BIN, 'tsic-demo'), *args], capture_output=True,
                          text=True, timeout=60, env=_env(), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == '' and 'Traceback' not in proc.stderr
    line, = proc.stderr.splitlines()
    assert line.startswith('tsic-demo: error: ') and named in line, line


def test_failed_autostart_configure_stays_up_and_says_so_on_diagnostics():
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    # No such SocketCAN link (nor SocketCAN at all, in some containers): configure fails.
    proc = subprocess.Popen(
        [os.path.join(BIN, 'tsic-controller'), '--ros-args', '-p', 'autostart:=true',
         '-p', 'can.interface:=socketcan', '-p', 'can.channel:=nosuch0'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=_env(ROS_DOMAIN_ID=str(DOMAIN)))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    try:
        node = rclpy.create_node('startup_probe', context=context)
        got = []
        node.create_subscription(DiagnosticArray, '/diagnostics',
                                 lambda m: got.extend(m.status), 10)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)

        def seen():
            executor.spin_once(timeout_sec=0.05)
            return got or proc.poll() is not None

        _wait(seen, 30, 'a /diagnostics status from the controller')
        assert proc.poll() is None, 'the controller exited instead of staying up'
        status = got[-1]
        assert status.level == DiagnosticStatus.ERROR
        assert status.message.startswith('configure failed: ') and 'nosuch0' in status.message
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        rclpy.shutdown(context=context)
    assert 'Traceback' not in err
    failed = [line for line in err.splitlines() if 'configure failed' in line]
    assert len(failed) == 1 and 'nosuch0' in failed[0], err


def _children(pid):
    kids = set()
    try:
        for task in os.listdir(f'/proc/{pid}/task'):
            with open(f'/proc/{pid}/task/{task}/children') as f:
                kids.update(int(k) for k in f.read().split())
    except OSError:  # gone
        pass
    return kids


def _cmdline(pid):
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            return f.read().replace(b'\0', b' ').decode()
    except OSError:
        return ''


def _alive(pid):
    """Running, not a zombie (an orphan's zombie waits for whoever reaps it)."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def test_die_with_parent_takes_the_child_down_with_a_killed_parent():
    code = ('import subprocess, sys\n'
            'from tsic_ros.console import die_with_parent\n'
            "child = subprocess.Popen(['sleep', '60'], preexec_fn=die_with_parent())\n"
            'print(child.pid, flush=True)\n'
            'sys.stdin.read()\n')
    parent = subprocess.Popen([sys.executable, '-c', code], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    parent.kill()
    parent.wait()
    try:
        _wait(lambda: not _alive(child), 5, 'the child of a killed parent to die')
    finally:
        if _alive(child):
            os.kill(child, signal.SIGKILL)


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGKILL], ids=['SIGTERM', 'SIGKILL'])
def test_demo_children_die_with_it(tmp_path, sig):
    """SIGTERM: the demo stops its children; SIGKILL: the kernel does (PR_SET_PDEATHSIG)."""
    proc = subprocess.Popen([os.path.join(BIN, 'tsic-demo'), '--out', str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(ROS_DOMAIN_ID=str(DOMAIN)))
    try:
        _wait(lambda: proc.poll() is not None or any(
            'tsic-recorder' in _cmdline(k) for k in _children(proc.pid)),
            30, 'the demo to start its recorder')
        assert proc.poll() is None, proc.communicate()
        children = _children(proc.pid)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    try:
        _wait(lambda: not any(_alive(k) for k in children), 15,
              f'the children {sorted(children)} to die with the demo')
    finally:  # a failure leaves no orphan behind
        for pid in children:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
    # 128 + SIGTERM, as a shell reports a command a SIGTERM stopped.
    assert proc.returncode == (143 if sig == signal.SIGTERM else -signal.SIGKILL)
    assert 'Traceback' not in err

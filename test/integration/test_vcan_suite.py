"""Run ``test/integration/vcan/`` on a real SocketCAN ``vcan0`` through the vcan runner.

The host kernel here has no CAN, so ``test/vcan_vm/run.py`` boots a QEMU guest that has
one and runs the inner pytest there (on a host with CAN it runs it directly).  This test
fails, never skips, when the runner cannot provide the bus.  The runner output goes to
``test/vcan_vm/cache/suite-<pid>.log`` while it runs (``tail -f`` it) and is kept as
``last-suite.log``.  ``TSIC_VCAN_SUITE_TIMEOUT_S`` overrides the time limit and
``TSIC_VCAN_SUITE_TESTS`` the inner test paths (space-separated).
"""

import os
import re
import signal
import subprocess
import sys
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
RUNNER = os.path.join(ROOT, 'test', 'vcan_vm', 'run.py')
LOG_DIR = os.path.join(ROOT, 'test', 'vcan_vm', 'cache')
LOG = os.path.join(LOG_DIR, 'last-suite.log')
VENV = os.path.join(ROOT, '.venv')
TIMEOUT_S = float(os.environ.get('TSIC_VCAN_SUITE_TIMEOUT_S', '1200'))
TESTS = os.environ.get('TSIC_VCAN_SUITE_TESTS', 'test/integration/vcan').split()
INNER_PYTEST = ['-m', 'pytest', '-q', '-p', 'no:cacheprovider',
                # hypothesis' plugin costs ~30 s of imports in the guest; no vcan test uses it
                '-p', 'no:hypothesispytest',
                # the passing tests' prints (RMSE, peaks) and timings belong in the log too
                '-rP', '--durations=5', *TESTS]
WHERE = re.compile(r'^vcan runner: running (in qemu guest|on host)\b.*'
                   r'interface=(\S+) channel=(\S+)', re.MULTILINE)
SUMMARY = re.compile(r'^=*\s*(.*\b(passed|failed|errors?|skipped|no tests ran)\b.*'
                     r'\bin [0-9.]+s\b.*?)\s*=*$', re.MULTILINE)
ANSI = re.compile(r'\x1b\[[0-9;]*m')


def venv_python():
    """The venv's interpreter (the one running this test if the venv is not found)."""
    path = os.path.join(VENV, 'bin', 'python')
    return path if os.path.exists(path) else sys.executable


def suite_environment():
    """Environment for the runner: real-bus marker, ament prefix, no colours."""
    env = dict(os.environ, TSIC_VCAN_GUEST='1', PY_COLORS='0', PYTHONUNBUFFERED='1')
    env.setdefault('AMENT_PREFIX_PATH', VENV)
    return env


def run_suite():
    """Run the inner suite through the runner; return ``(exit code, output, seconds)``."""
    command = [sys.executable, RUNNER, '--timeout', str(TIMEOUT_S), '--', venv_python(),
               *INNER_PYTEST]
    os.makedirs(LOG_DIR, exist_ok=True)
    live_log = os.path.join(LOG_DIR, f'suite-{os.getpid()}.log')
    started = time.monotonic()
    with open(live_log, 'w', encoding='utf-8') as log:
        proc = subprocess.Popen(command, cwd=ROOT, env=suite_environment(), text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                errors='replace', start_new_session=True)
        # The runner enforces TIMEOUT_S itself; this only catches a runner that hangs.
        watchdog = threading.Timer(TIMEOUT_S + 120, os.killpg, (proc.pid, signal.SIGKILL))
        watchdog.start()
        lines = []
        try:
            for line in proc.stdout:
                lines.append(line)
                log.write(line)
                log.flush()
            code = proc.wait()
        finally:
            watchdog.cancel()
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    os.replace(live_log, LOG)
    return code, ANSI.sub('', ''.join(lines)), time.monotonic() - started


def test_vcan_suite_on_real_socketcan(capsys):
    """The vcan tests pass on socketcan vcan0 (in the QEMU guest on this machine)."""
    code, output, seconds = run_suite()
    where = WHERE.search(output)
    summaries = SUMMARY.findall(output)
    summary = summaries[-1][0] if summaries else 'no pytest summary found'
    with capsys.disabled():
        place = where.group(1).replace('in ', '') if where else 'runner failed'
        interface, channel = where.group(2, 3) if where else ('?', '?')
        print(f'\nvcan suite: interface={interface} channel={channel} ({place})')
        print(f'vcan suite: {summary} [runner exit {code}, {seconds:.0f} s; log {LOG}]')
    tail = output[-6000:]
    assert where, f'the vcan runner did not start (exit {code}):\n{tail}'
    assert code == 0, f'vcan suite failed (runner exit {code}); output tail:\n{tail}'
    assert summaries, f'no pytest summary in the runner output:\n{tail}'
    assert 'no tests ran' not in summary and re.search(r'\b[1-9]\d* passed', summary), \
        f'the inner run executed no tests: {summary}\n{tail}'

"""The fault table's bus scenarios over a real SocketCAN vcan1 (issue 11, items 3, 4, 10).

`make test-faults` runs every scenario on python-can's in-process bus; here the ones whose
fault is on the bus run again with every frame through the kernel's CAN stack: the drive
falling silent, its EMCY, its heartbeat stopping, a slipping encoder's counts, replies with
a stale counter, garbage on the bus, and the CAN controller's error frames (bus-off,
error-passive, error-warning), which vcan carries from one socket to the others as a
controller's driver would. The rows not about the bus (a collision, a joint pushed beyond
its limits, the loop's overruns) stay on the host. vcan1: one SYNC master a bus, and the
other tests use vcan0.
"""

import subprocess
import sys

# Every row whose fault comes over the bus: a frame the drive sends, stops sending or
# garbles, or an error frame (the collision, the pushed joint and the overrun streak are
# the loop's own and stay on the host).
BUS_ROWS = ('drive silent', 'EMCY', 'heartbeat lost', 'encoder slip', 'drive replies stale',
            'garbage', 'CAN bus-off', 'CAN error-passive', 'CAN error-warning')
TIMEOUT_S = 600.0


def test_the_bus_scenarios_of_the_fault_table_hold_over_vcan():
    only = [arg for row in BUS_ROWS for arg in ('--only', row)]
    proc = subprocess.run(
        [sys.executable, '-m', 'tsic_ros.tools.fault_table', '--interface', 'socketcan',
         '--channel', 'vcan1', *only],
        capture_output=True, text=True, timeout=TIMEOUT_S)
    print(proc.stdout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = [line for line in proc.stdout.splitlines() if line[:1].strip()]
    for name in BUS_ROWS:
        assert any(line.startswith(name) for line in rows), name
    assert 'socketcan:vcan1' in proc.stdout  # the bus rows name the bus they ran on

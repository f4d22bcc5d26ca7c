"""The fault table's bus scenarios over real SocketCAN vcan1..vcan3 (issue 11, items 3, 4,
10).

`make test-faults` runs every scenario on python-can's in-process bus; here the ones whose
fault is on the bus run again with every frame through the kernel's CAN stack: the drive
falling silent, its EMCY, its heartbeat stopping, a slipping encoder's counts, replies with
a stale counter, garbage on the bus, and the CAN controller's error frames (bus-off,
error-passive, error-warning), which vcan carries from one socket to the others as a
controller's driver would. The rows not about the bus (a collision, a joint pushed beyond
its limits, the loop's overruns) stay on the host. vcan1..vcan3: one SYNC master a bus;
the other tests use vcan0.
"""

import subprocess
import sys

# Every row whose fault comes over the bus: a frame the drive sends, stops sending or
# garbles, or an error frame (the collision, the pushed joint and the overrun streak are
# the loop's own and stay on the host). Three processes at once, each with a bus of its
# own and one error-frame row: the guest's 80 s for the nine in one process, shared out.
GROUPS = {'vcan1': ('drive silent', 'EMCY', 'CAN bus-off'),
          'vcan2': ('drive replies stale', 'heartbeat lost', 'CAN error-passive'),
          'vcan3': ('encoder slip', 'garbage', 'CAN error-warning')}
TIMEOUT_S = 600.0


def test_the_bus_scenarios_of_the_fault_table_hold_over_vcan():
    procs = {channel: subprocess.Popen(
        [sys.executable, '-m', 'tsic_ros.tools.fault_table', '--interface', 'socketcan',
         '--channel', channel, *[arg for row in rows for arg in ('--only', row)]],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for channel, rows in GROUPS.items()}
    named = []
    for channel, proc in procs.items():
        out, err = proc.communicate(timeout=TIMEOUT_S)
        print(out)
        assert proc.returncode == 0, out + err
        lines = [line for line in out.splitlines() if line[:1].strip()]
        for name in GROUPS[channel]:
            assert any(line.startswith(name) for line in lines), name
        if f'socketcan:{channel}' in out:
            named.append(channel)
    # Bus-off and error-passive name the bus they ran on (error-warning is no fault).
    assert named == ['vcan1', 'vcan2']

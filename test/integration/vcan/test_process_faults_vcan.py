"""Process faults over vcan (issue 11, item 5): the controller or the plant killed mid-run,
the survivor a process on the kernel's CAN bus. The same scenarios run on the host over
udp_multicast in test/integration/test_process_faults.py (with the recorder's SIGKILL).
"""

import os
import time

import can
import pytest

from nodes_over_vcan import CHANNEL, NodesOverVcan
from tsic_ros.hal import codec
from tsic_ros.hal.faults import FaultCode

NODE = 1
# The drive's wall-clock watchdog: a controller that dies stops the SYNCs too. The reply
# timeout far above the guest's cycle (~20 ms), short enough that a silent drive faults
# the controller in seconds (as in the flood test).
PLANT = {'drive.command_timeout_s': 0.5, 'publish_clock': False, 'publish_every': 1000}
CONTROLLER = {'loop.mode': 'free_run', 'loop.reply_timeout_s': 0.25}


@pytest.fixture(scope='module')
def run():
    """One plant and controller for the module (starting both takes ~27 s in the guest):
    the plant's death first, which the controller survives, then the controller's."""
    nodes = NodesOverVcan(110 + os.getpid() % 40, 'vcan_process_faults_probe', PLANT,
                          CONTROLLER)
    try:
        nodes.start_controller()
        nodes.spin_until(lambda: len(nodes.states) > 20, 'the joint controlled')
        yield nodes
    finally:
        nodes.close()


def test_a_killed_plant_faults_the_controller_and_a_restarted_one_resets(run):
    run.kill(run.procs[0])
    run.spin_until(lambda: run.diagnostics and 'drive silent' in run.diagnostics[-1][2],
                   'the silent-drive fault on /diagnostics')
    ok, message = run.reset_fault()
    assert not ok and 'the cause persists' in message
    run.start_plant()
    # Until the new plant answers (a reset to the fault its watchdog latched included).
    run.recover('the reset with the new plant', timeout_s=300.0)
    seen = len(run.states)
    run.spin_until(lambda: len(run.states) > seen + 20, 'the joint controlled again')
    assert not any(s['fault'] for s in run.states[seen:])


def test_a_killed_controller_lets_the_drive_watchdog_take_the_torque_off(run):
    # Only the drive's EMCY, filtered in the kernel so that nothing else queues up
    # meanwhile (but for what came between the socket's bind and its filter).
    emcy_id = codec.emcy_id(NODE)
    with can.Bus(interface='socketcan', channel=CHANNEL,
                 can_filters=[{'can_id': emcy_id, 'can_mask': 0x7FF}]) as listener:
        run.kill(run.procs[1])
        deadline = time.monotonic() + 60.0
        message = None
        while message is None and time.monotonic() < deadline:
            message = listener.recv(timeout=1.0)
            if message is not None and message.arbitration_id != emcy_id:
                message = None
    assert message is not None, 'no EMCY after the controller died'
    emcy = codec.decode_frame(message.arbitration_id, bytes(message.data), NODE)
    assert emcy.fault_code == FaultCode.COMMAND_TIMEOUT

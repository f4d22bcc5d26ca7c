"""The virtual drive in a process of its own (runtime.drive_process), over udp_multicast.

The other end is the controller's DriveLink on the same host-local group, so what is
checked is what a controller sees; the records are read back through the public reader.
"""

import dataclasses
import os
import signal
import subprocess
import sys
import time

import pytest

from tsic_ros.nodes.inprocess import wait_for
from tsic_ros.exceptions import TransportError
from tsic_ros.hal.drive import DriveLink
from tsic_ros.hal.faults import DriveState, FaultCode
from tsic_ros.hal.transport import CanTransport
from tsic_ros.hal.virtual_drive import InjectConfig
from tsic_ros.runtime import sections
from tsic_ros.runtime.drive_process import DriveProcess, DriveSetup

RATE_HZ = 1000.0


@pytest.fixture
def joint(request):
    # An interface-local group and a port of this test's own (SPEC §9: stays on the host).
    key = abs(hash(request.node.name)) % 4000
    base = sections.joint_parameters({})
    can = dataclasses.replace(base.can, interface='udp_multicast',
                              channel=f'ff11::7473:{os.getpid() & 0xFFFF:x}:{key:x}',
                              port=50000 + key)
    return dataclasses.replace(base, can=can)


@pytest.fixture
def rig(joint):
    """(the drive process, the controller's link to it)."""
    process = DriveProcess(DriveSetup(joint, InjectConfig(), RATE_HZ, publish_every=1,
                                      clock_every=10))
    transport = CanTransport('udp_multicast', joint.can.channel, port=joint.can.port)
    yield process, DriveLink(transport, joint.can.node_id)
    transport.close()
    process.close()


def cycle(link, torque=0.05):
    link.send_sync()
    result = link.collect(1.0)
    link.send_torque(torque, enable=True)
    return result


def read_all(process, count, timeout_s=10.0):
    periods = []
    deadline = time.monotonic() + timeout_s
    while len(periods) < count and time.monotonic() < deadline:
        periods.extend(process.read(0.1) or [])
    return periods


def test_it_answers_every_sync_and_hands_over_each_period(rig):
    process, link = rig
    assert process.alive and process.realtime_status == 'not applied'
    assert process.transport_name.startswith('udp_multicast:')
    results = [cycle(link) for _ in range(30)]
    assert all(r.feedback_ok for r in results)
    assert link.state == DriveState.ENABLED
    periods = read_all(process, 30)
    assert len(periods) == 30
    steps = [b.t_s - a.t_s for a, b in zip(periods, periods[1:])]
    assert steps == pytest.approx([1.0 / RATE_HZ] * 29)
    assert all(p.truth is not None and len(p.truth) == 6 for p in periods)
    # The clock every 10th period (periods counted from 1).
    assert [i + 1 for i, p in enumerate(periods) if p.clock] == [10, 20, 30]
    process.close()
    process.close()  # idempotent
    assert process.counters == {'periods': 30, 'late_syncs': 0, 'dropped': 0}
    assert not process.alive
    link.send_sync()
    assert not link.collect(0.05).feedback_ok  # closed: the drive is silent


def test_a_change_reaches_the_drive_between_frames(rig):
    process, link = rig
    wait_for(lambda: cycle(link).feedback_ok, 10, 'the drive to answer')
    process.update(inject=InjectConfig(mode='emcy', emcy_code=int(FaultCode.OVERCURRENT)),
                   publish_every=1000)
    wait_for(lambda: cycle(link).drive_state == DriveState.FAULT, 10, 'the injected fault')
    assert link.fault_code == FaultCode.OVERCURRENT
    # Only the clock now: publish_every went up with it.
    read_all(process, 10**6, timeout_s=0.3)  # what was written before the change
    for _ in range(20):
        cycle(link)
    periods = read_all(process, 2, timeout_s=2.0)
    assert periods and all(p.truth is None for p in periods)


def test_a_bus_it_cannot_open_is_a_transport_error_naming_it(joint):
    can = dataclasses.replace(joint.can, interface='socketcan', channel='tsicnosuch0',
                              port=0)
    with pytest.raises(TransportError, match='tsicnosuch0'):
        DriveProcess(DriveSetup(dataclasses.replace(joint, can=can), InjectConfig(),
                                RATE_HZ))


def test_it_dies_with_its_owner(joint, tmp_path):
    # The owner, a process of its own, is killed: nothing can stop the child then but the
    # kernel's parent-death signal.
    script = tmp_path / 'owner.py'
    script.write_text(
        'import pickle, sys, time\n'
        'from tsic_ros.hal.virtual_drive import InjectConfig\n'
        'from tsic_ros.runtime.drive_process import DriveProcess, DriveSetup\n'
        'joint = pickle.loads(sys.stdin.buffer.read())\n'
        'p = DriveProcess(DriveSetup(joint, InjectConfig(), 1000.0))\n'
        'print(p.pid, flush=True)\n'
        'time.sleep(600)\n')
    import pickle

    owner = subprocess.Popen([sys.executable, str(script)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=False)
    owner.stdin.write(pickle.dumps(joint))
    owner.stdin.close()
    child = int(owner.stdout.readline())
    os.kill(child, 0)  # alive
    owner.send_signal(signal.SIGKILL)
    owner.wait(10)

    def gone():
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            return True
        # A zombie until its new parent reaps it: gone for the bus all the same.
        with open(f'/proc/{child}/stat') as stat:
            return stat.read().split(') ', 1)[1].startswith('Z')

    wait_for(gone, 10, 'the drive process to end with its owner')


def test_due_period_is_the_one_rule_of_thread_and_process():
    from types import SimpleNamespace

    from tsic_ros.runtime.drive_process import due_period

    act = SimpleNamespace(t_s=0.5, theta_m_rad=1.0, theta_l_rad=2.0, omega_l_rad_s=3.0,
                          tau_ext_nm=4.0, tau_contact_nm=5.0, tau_s_nm=6.0)
    assert due_period(act, 3, 2, 10) is None  # neither due
    only_clock = due_period(act, 10, 3, 10)
    assert (only_clock.t_s, only_clock.clock, only_clock.truth) == (0.5, True, None)
    both = due_period(act, 6, 2, 3)
    assert both.clock and both.truth == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    assert due_period(act, 10, 1, 0).clock is False  # clock_every 0: never

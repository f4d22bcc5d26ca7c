"""Test-tree configuration: discovery on this host, the real-vcan tests out of host runs.

``test/integration/vcan/`` needs a kernel with SocketCAN and a ``vcan0`` link; it is only
collected when ``TSIC_VCAN_GUEST=1`` (set by ``test/vcan_vm/run.py``, which provides that
bus).  On the host, ``test/integration/test_vcan_suite.py`` runs it through the runner.
"""

import os

# Nothing a test starts talks to the network: ROS 2 discovery stays on this host (SPEC §9),
# for the nodes of this process and for every child process started from it.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

collect_ignore = [] if os.environ.get('TSIC_VCAN_GUEST') == '1' else ['integration/vcan']

import pytest  # noqa: E402 (after the environment is set)


@pytest.fixture(scope='session')
def stability_at_defaults():
    """One run of `stability()` at the defaults (~1 min), shared by the tests that read it:
    the analysis's own (test_stability) and the CLI's output of it (test_experiment_cli)."""
    from tsic_ros.sim.experiments import Setup
    from tsic_ros.sim.stability import stability

    return stability(Setup.from_config({}))

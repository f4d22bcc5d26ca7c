"""A destroyed controller node takes its DDS participant (and the participant's threads)
with it, so that nothing of it is left for the C++ static destructors at exit."""

import collections
import os

import rclpy

from tsic_ros.nodes.controller_node import ControllerNode


def _dds_threads():
    """This process's Fast DDS threads by name (several participants share names)."""
    names = collections.Counter()
    for task in os.listdir('/proc/self/task'):
        try:
            with open(f'/proc/self/task/{task}/comm', encoding='ascii') as comm:
                name = comm.read().strip()
        except OSError:
            continue  # a thread that ended meanwhile
        # The shared-memory watchdog is one per process, started with the first participant.
        if name.startswith('dds.') and name != 'dds.shm.wdog':
            names[name] += 1
    return names


def test_a_destroyed_controller_leaves_no_dds_participant_behind():
    before = _dds_threads()
    context = rclpy.Context()
    rclpy.init(context=context)
    node = ControllerNode(context=context)
    try:
        assert _dds_threads() != before  # the node's participant runs its threads
    finally:
        node.destroy_node()
        context.try_shutdown()
    # rclpy's lifecycle state machine held the rcl node after destroy_node(): the
    # participant lived on to exit, where it went with its threads still running (SIGABRT).
    assert _dds_threads() == before

"""The controller's loop and the virtual drive on one in-process python-can bus, lockstep.

No ROS: :class:`~tsic_ros.runtime.control_loop.ControlLoop` over a real
:class:`~tsic_ros.hal.drive.DriveLink`, the :class:`~tsic_ros.hal.virtual_drive.
VirtualDrive` answering each frame the link sends (as `tsic-calibrate --virtual` does),
the cycles run by the caller. The fault table and the loop's tests use it.
"""

import itertools

import can

from tsic_ros.control.command import trajectory_from_points
from tsic_ros.control.joint_controller import JointController
from tsic_ros.control.params import ControllerParams
from tsic_ros.hal.can_config import CanConfig
from tsic_ros.hal.device import DeviceEndpoint
from tsic_ros.hal.encoder import EncoderConfig
from tsic_ros.hal.virtual_drive import DriveConfig, VirtualDrive
from tsic_ros.plant.actuator import Actuator
from tsic_ros.plant.params import PlantParams, Scenario
from tsic_ros.runtime.control_loop import ControlLoop, Follow, LoopConfig, ResetFault
from tsic_ros.runtime.sections import JointParameters

__all__ = ['TS_S', 'LoopRig']

TS_S = 1e-3
_channels = itertools.count()


class LoopRig:
    """The controller's loop and the virtual drive on one in-process bus, in lockstep.

    The drive answers each frame the link sends (as `tsic-calibrate --virtual` does); the
    caller runs the cycles (:meth:`run`), every sample is kept in `samples`.

    :param collision: CollisionParams for the joint controller
    :param scenario: the plant's environment
    :param loop: LoopConfig overrides; `drive`: DriveConfig overrides; `encoder`:
        EncoderConfig overrides
    :param supervise_heartbeat: the link watches DRIVE_STATUS
        (`loop.heartbeat_timeout_cycles`), as the node's does
    :param limits: the loop's JointLimits (default: their defaults)
    :param waiter, clock: the loop's timer-mode pacing (see ControlLoop), for a test
        that runs `loop.run(cycles)` itself
    :param bus: the bus, a CanConfig (default: python-can's in-process `virtual` bus on a
        channel of its own); `CanConfig(interface='socketcan', channel='vcan0')` puts every frame
        through the kernel's CAN stack, one SYNC master per bus
    """

    def __init__(self, collision=None, scenario=Scenario(), loop=None, drive=None,
                 encoder=None, supervise_heartbeat=False, limits=None, waiter=None, clock=None,
                 bus=None):
        self.can = bus or CanConfig(channel=f'loop-rig-{next(_channels)}')
        self.channel = self.can.channel
        self.ends = [self.can.open() for _ in range(2)]
        self.plant = Actuator(PlantParams(), scenario, TS_S)
        self.drive = VirtualDrive(DeviceEndpoint(self.ends[1], self.can.node_id), self.plant,
                                  DriveConfig(**(drive or {})))
        # In this process a reply is there at once: a short wait keeps a silent drive's
        # cycles short.
        config = LoopConfig(**{'mode': 'free_run', 'rate_hz': 1.0 / TS_S,
                               'reply_timeout_s': 0.01, **(loop or {})})
        encoders = EncoderConfig(**(encoder or {}))
        params = self.control = ControllerParams(ts_s=TS_S)
        # The node's wiring of the link (sections.JointParameters), its drive in-process.
        self.link = JointParameters(control=params, loop=config, can=self.can,
                                    encoder=encoders).drive_link(
            self.ends[0], supervise_heartbeat=supervise_heartbeat,
            on_sent=lambda: self.drive.serve_one(0.01))
        self.samples = []
        self.logs = []
        self.loop = ControlLoop(self.link, JointController(params, collision),
                                *encoders.encoders(), config,
                                publish=self.samples.append,
                                log=lambda level, text: self.logs.append((level, text)),
                                limits=limits, **{name: value for name, value in (
                                    ('waiter', waiter), ('clock', clock)) if value})
        self.k = 0

    def run(self, seconds):
        for _ in range(int(round(seconds / TS_S))):
            self.loop.run_cycle(self.k)
            self.k += 1

    def send_from_peer(self, *messages):
        """Send python-can messages (error frames, say) from a third bus on the channel,
        as another node or the interface would: both ends receive them."""
        peer = can.Bus(interface=self.can.interface, channel=self.channel,
                       ignore_config=True)
        try:
            for message in messages:
                peer.send(message)
        finally:
            peer.shutdown()

    def move(self, times_s, positions_rad):
        """A trajectory through the points, from the command in force."""
        self.loop.submit(Follow(lambda t, current: trajectory_from_points(
            t, current, times_s, positions_rad)))

    def reset_fault(self):
        """Ask for a fault reset and run the cycle that answers; (ok, reason)."""
        ask = ResetFault()
        self.loop.submit(ask)
        self.run(TS_S)
        return ask.ok, ask.reason

    def close(self):
        for end in self.ends:
            end.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

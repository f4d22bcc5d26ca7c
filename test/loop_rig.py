"""The controller's loop and the virtual drive on one in-process python-can bus, lockstep.

No ROS: `ControlLoop` over a real `DriveLink`, the `VirtualDrive` answering each frame the
link sends (as `tsic-calibrate --virtual` does), the cycles run by the test
(`ControlLoop.run_cycle`), the samples kept.
"""

import itertools

from tsic_ros.control.command import trajectory_from_points
from tsic_ros.control.joint_controller import JointController
from tsic_ros.control.params import ControllerParams
from tsic_ros.hal.can_config import CanConfig
from tsic_ros.hal.device import DeviceEndpoint
from tsic_ros.hal.drive import DriveLink
from tsic_ros.hal.encoder import EncoderConfig
from tsic_ros.hal.virtual_drive import DriveConfig, VirtualDrive
from tsic_ros.plant.actuator import Actuator
from tsic_ros.plant.params import PlantParams, Scenario
from tsic_ros.runtime.control_loop import ControlLoop, Follow, LoopConfig, ResetFault

TS = 1e-3
_channels = itertools.count()


class LoopRig:
    """:param collision: CollisionParams; `loop`, `drive`, `encoder`: config overrides."""

    def __init__(self, collision=None, scenario=Scenario(), loop=None, drive=None,
                 encoder=None, heartbeat_cycles=None):
        channel = f'loop-rig-{next(_channels)}'
        self.ends = [CanConfig(channel=channel).open() for _ in range(2)]
        self.plant = Actuator(PlantParams(), scenario, TS)
        self.drive = VirtualDrive(DeviceEndpoint(self.ends[1], 1), self.plant,
                                  DriveConfig(**(drive or {})))
        link = DriveLink(self.ends[0], 1, on_sent=lambda: self.drive.serve_one(1.0),
                         max_status_age_cycles=heartbeat_cycles)
        self.samples = []
        config = LoopConfig(**{'mode': 'free_run', 'rate_hz': 1.0 / TS, **(loop or {})})
        self.loop = ControlLoop(link, JointController(ControllerParams(ts_s=TS), collision),
                                *EncoderConfig(**(encoder or {})).encoders(), config,
                                publish=self.samples.append, log=self._log)
        self.logs = []
        self.k = 0

    def _log(self, level, text):
        self.logs.append((level, text))

    def run(self, seconds):
        for _ in range(int(round(seconds / TS))):
            self.loop.run_cycle(self.k)
            self.k += 1

    def move(self, times, positions):
        self.loop.submit(Follow(lambda t, current: trajectory_from_points(
            t, current, times, positions)))

    def reset_fault(self):
        """Ask for a fault reset and run the cycle that answers; (ok, reason)."""
        ask = ResetFault()
        self.loop.submit(ask)
        self.run(TS)
        assert ask.done.is_set()
        return ask.ok, ask.reason

    def close(self):
        for end in self.ends:
            end.close()

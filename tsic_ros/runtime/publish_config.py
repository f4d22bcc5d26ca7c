"""How often each of the controller's topics is published: the `publish.*` parameters.

Decimation is by the loop's cycle index k (a topic goes out when k % N == 0), so the rates
are exact; the defaults publish every topic at the loop rate.
"""

import dataclasses

from tsic_ros.validation import check_ranges, ranged

__all__ = ['PublishConfig']

_EVERY_RANGE = (1, 100000)


@dataclasses.dataclass(frozen=True)
class PublishConfig:
    """Per-topic publish rates: each topic every N loop cycles (cycle index k % N == 0)."""

    joint_states_every: int = ranged(1, *_EVERY_RANGE,
                                     doc='publish /joint_states every N loop cycles')
    torque_sensor_every: int = ranged(1, *_EVERY_RANGE,
                                      doc='publish the torque sensor every N loop cycles')
    external_torque_every: int = ranged(
        1, *_EVERY_RANGE, doc='publish the MEDOB estimate every N loop cycles')
    controller_state_every: int = ranged(
        1, *_EVERY_RANGE, doc='publish the controller internals every N loop cycles')

    def __post_init__(self):
        check_ranges(self)

    @property
    def decimated(self):
        """True when some topic is published less often than every cycle."""
        return (self.joint_states_every != 1 or self.torque_sensor_every != 1
                or self.external_torque_every != 1 or self.controller_state_every != 1)

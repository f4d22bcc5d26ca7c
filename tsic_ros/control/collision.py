"""The collision reflex: what the joint does when the estimated contact torque is too large.

As Franka's collision thresholds do it: |τ̂| above `torque_nm` for `cycles` periods in a
row is a collision (τ̂ is what drives the Kf schedule: τ̂ext, plus τ̂bl where the ATE
compensation adds it). The reaction (`collision.reaction`):

- `none`: nothing (the default: the Kf schedule alone softens the joint, as in the paper);
- `comply`: the command becomes the present load position and Kf is held at Jc_min, so the
  impedance yields to the contact, until a new command arrives;
- `stop`: the command becomes the present load position with the schedule's Kf (the joint
  holds still where it is) until a new command arrives;
- `fault`: the controller faults: torque zero, drive disabled.
"""

import dataclasses

from tsic_ros.exceptions import ConfigError
from tsic_ros.validation import check_ranges, ranged

__all__ = ['REACTIONS', 'CollisionDetector', 'CollisionParams']

REACTIONS = ('none', 'comply', 'stop', 'fault')


@dataclasses.dataclass(frozen=True)
class CollisionParams:
    """The `collision.*` parameters."""

    reaction: str = 'none'
    torque_nm: float = ranged(2.0, 0.0, 1000.0, 'collision threshold on |τ̂|, N·m (load)')
    cycles: int = ranged(3, 1, 100000, 'periods above the threshold in a row')

    def __post_init__(self):
        if self.reaction not in REACTIONS:
            raise ConfigError(f'reaction must be one of {REACTIONS}, got {self.reaction!r}')
        check_ranges(self)


class CollisionDetector:
    """Counts the periods |τ̂| stays above the threshold; latches once it reaches `cycles`.

    :param params: :class:`CollisionParams`
    """

    def __init__(self, params):
        self.params = params
        self.count = 0
        """Collisions detected since construction (not cleared by :meth:`clear`)."""
        self.reset()

    def reset(self):
        self._run = 0
        self.active = False
        self.peak_nm = 0.0
        """|τ̂| when the collision was detected, N·m (0 while none is)."""

    def clear(self):
        """The reaction is over (a new command): watch again."""
        self.reset()

    def step(self, tau_hat_nm):
        """One period's τ̂, N·m; True in the period a collision is detected."""
        p = self.params
        if p.reaction == 'none' or self.active:
            return False
        magnitude = abs(tau_hat_nm)
        self._run = self._run + 1 if magnitude > p.torque_nm else 0
        if self._run < p.cycles:
            return False
        self.active = True
        self.peak_nm = magnitude
        self.count += 1
        return True

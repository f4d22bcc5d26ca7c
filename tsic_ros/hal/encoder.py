"""Encoder scaling: counts on the wire ↔ angle in rad.

The motor encoder gives the angle at the motor shaft (rad at the motor, before the gear),
the load encoder the angle at the output; SPEC §3 works with both as they are (θm, θl).
"""

import dataclasses
import math
from typing import Union

from tsic_ros.exceptions import ConfigError
from tsic_ros.hal.codec import MOTOR_POS_SPAN
from tsic_ros.validation import check_ranges, ranged

TAU = 2.0 * math.pi


class Encoder:
    """Linear map between encoder counts and shaft angle.

    ``angle_rad = direction · (counts − zero_counts) · 2π / counts_per_rev``

    :param counts_per_rev: counts per shaft revolution (after quadrature), > 0.
    :param direction: +1, or −1 when the encoder counts against the joint's positive sense.
    :param zero_counts: count value at angle 0 (homing offset).
    :raises ConfigError: for a non-positive resolution or a direction other than ±1.
    """

    __slots__ = ('counts_per_rev', 'direction', 'zero_counts', 'rad_per_count',
                 '_counts_per_rad')

    def __init__(self, counts_per_rev: int, *, direction: int = 1, zero_counts: int = 0):
        if (isinstance(counts_per_rev, bool) or not isinstance(counts_per_rev, int)
                or counts_per_rev <= 0):
            raise ConfigError(f'counts_per_rev: {counts_per_rev!r} is not a positive integer')
        if direction not in (1, -1):
            raise ConfigError(f'direction: {direction!r} is not +1 or -1')
        if isinstance(zero_counts, bool) or not isinstance(zero_counts, int):
            raise ConfigError(f'zero_counts: {zero_counts!r} is not an integer')
        self.counts_per_rev = counts_per_rev
        self.direction = direction
        self.zero_counts = zero_counts
        self.rad_per_count = direction * TAU / counts_per_rev
        """Angle of one count, rad (signed with the direction)."""
        self._counts_per_rad = 1.0 / self.rad_per_count

    def to_rad(self, counts: int) -> float:
        """Angle, rad, of an encoder reading in counts."""
        return (counts - self.zero_counts) * self.rad_per_count

    def to_counts(self, angle_rad: Union[float, int]) -> int:
        """Encoder reading, counts, of an angle in rad: the nearest count (quantisation).

        Used by the virtual plant to produce what a real encoder would report.
        """
        return round(angle_rad * self._counts_per_rad) + self.zero_counts

    @property
    def resolution_rad(self) -> float:
        """Size of one count, rad (positive)."""
        return abs(self.rad_per_count)

    def __repr__(self) -> str:
        return (f'Encoder(counts_per_rev={self.counts_per_rev}, direction={self.direction}, '
                f'zero_counts={self.zero_counts})')


_MAX_COUNTS = 2 ** 31 - 1


@dataclasses.dataclass(frozen=True)
class EncoderConfig:
    """The two encoders (the `encoder.*` parameters): counts per revolution and sense.

    A direction is −1 when the encoder counts against the joint's positive sense;
    `tsic-calibrate` reports a wrong one by name instead of guessing it.
    """

    counts_per_rev_m: int = ranged(65536, 16, _MAX_COUNTS, 'motor encoder counts per rev')
    counts_per_rev_l: int = ranged(1048576, 16, _MAX_COUNTS, 'load encoder counts per rev')
    direction_m: int = ranged(1, -1, 1, 'motor encoder sense, +1 or -1')
    direction_l: int = ranged(1, -1, 1, 'load encoder sense, +1 or -1')
    # A joint cannot move faster than this, pushed or not (10× the default velocity limit;
    # the fault table's 60 N·m push reaches 60 rad/s on the virtual plant): a step beyond
    # it in one cycle is a glitch or a forged frame (issue 11 item 7), not believed.
    max_speed_rad_s: float = ranged(
        100.0, 0.0, 10_000.0, 'fastest believable load speed, rad/s: an encoder step '
        'beyond it in one cycle is not believed (0: not checked)')

    def __post_init__(self):
        check_ranges(self)
        for name in ('direction_m', 'direction_l'):
            if getattr(self, name) not in (1, -1):
                raise ConfigError(f'{name}: {getattr(self, name)!r} is not +1 or -1')

    def max_step_counts(self, period_s, n):
        """(motor, load) largest believable step per cycle, counts; None when not checked.

        The motor's is at most what its 24-bit register on the bus can tell from a wrap
        (2²³ − 1 counts): at a low rate that, not the speed, bounds it.

        :param period_s: control period, s.
        :param n: gear ratio (motor turns per load turn).
        """
        if not self.max_speed_rad_s:
            return None
        turns_l = self.max_speed_rad_s * period_s / TAU
        motor = max(1, math.ceil(turns_l * abs(n) * self.counts_per_rev_m))
        load = max(1, math.ceil(turns_l * self.counts_per_rev_l))
        return min(motor, MOTOR_POS_SPAN // 2 - 1), load

    def encoders(self):
        """(motor, load) :class:`Encoder` pair."""
        return (Encoder(self.counts_per_rev_m, direction=self.direction_m),
                Encoder(self.counts_per_rev_l, direction=self.direction_l))

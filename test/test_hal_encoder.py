"""Encoder scaling counts ↔ rad."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tsic_ros.exceptions import ConfigError
from tsic_ros.hal import codec
from tsic_ros.hal.encoder import Encoder, EncoderConfig

resolutions = st.integers(1, 1 << 24)


def test_one_revolution_is_two_pi():
    encoder = Encoder(4096)
    assert encoder.to_rad(4096) == pytest.approx(2 * math.pi, rel=1e-15)
    assert encoder.to_rad(-1024) == pytest.approx(-math.pi / 2, rel=1e-15)
    assert encoder.resolution_rad == pytest.approx(2 * math.pi / 4096)


def test_direction_and_zero_offset():
    encoder = Encoder(1000, direction=-1, zero_counts=250)
    assert encoder.to_rad(250) == 0.0
    assert encoder.to_rad(500) == pytest.approx(-2 * math.pi / 4)
    assert encoder.to_counts(-2 * math.pi / 4) == 500
    assert encoder.resolution_rad > 0 > encoder.rad_per_count


@given(resolutions, st.integers(codec.MOTOR_POS_MIN, codec.MOTOR_POS_MAX),
       st.sampled_from([1, -1]), st.integers(-1000, 1000))
def test_counts_survive_the_round_trip(counts_per_rev, counts, direction, zero):
    encoder = Encoder(counts_per_rev, direction=direction, zero_counts=zero)
    assert encoder.to_counts(encoder.to_rad(counts)) == counts


@given(resolutions, st.floats(-100.0, 100.0))
def test_quantisation_is_to_the_nearest_count(counts_per_rev, angle):
    encoder = Encoder(counts_per_rev)
    quantised = encoder.to_rad(encoder.to_counts(angle))
    assert abs(quantised - angle) <= 0.5 * encoder.resolution_rad * (1 + 1e-9) + 1e-12


@pytest.mark.parametrize('kwargs', [
    {'counts_per_rev': 0}, {'counts_per_rev': -5}, {'counts_per_rev': 1024.0},
    {'counts_per_rev': True}, {'counts_per_rev': 1024, 'direction': 0},
    {'counts_per_rev': 1024, 'direction': 2}, {'counts_per_rev': 1024, 'zero_counts': 0.5},
])
def test_invalid_configuration_raises_config_error(kwargs):
    with pytest.raises(ConfigError):
        Encoder(**kwargs)


def test_the_believable_step_is_the_fastest_speed_over_one_period():
    config = EncoderConfig(max_speed_rad_s=50.0)  # 65536 and 2²⁰ counts per rev
    motor, load = config.max_step_counts(1e-3, 75.8)
    assert motor == math.ceil(50.0 * 1e-3 / (2 * math.pi) * 75.8 * 65536)  # 39 537
    assert load == math.ceil(50.0 * 1e-3 / (2 * math.pi) * 2**20)           # 8 345
    assert EncoderConfig(max_speed_rad_s=0.0).max_step_counts(1e-3, 75.8) is None
    assert EncoderConfig(max_speed_rad_s=1e-6).max_step_counts(1e-3, 75.8) == (1, 1)


def test_at_a_low_rate_the_24_bit_register_bounds_the_motor_step():
    # 100 rad/s at 5 Hz would be 15.8 M motor counts a cycle; the register tells 8.4 M.
    motor, load = EncoderConfig().max_step_counts(0.2, 75.8)
    assert motor == 2**23 - 1
    assert load == math.ceil(100.0 * 0.2 / (2 * math.pi) * 2**20)
    assert EncoderConfig().max_step_counts(0.1, 75.8)[0] == 7_906_227  # 10 Hz: the speed's

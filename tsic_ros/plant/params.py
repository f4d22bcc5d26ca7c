"""Parameters of the virtual actuator and of its environment (SPEC §4).

The plant's friction is the *true* friction: by default it differs from the controller's
model (paper Table II) in Coulomb level, viscosity and a Stribeck bump, and the load side
has friction of its own that the controller does not model at all.
"""

import dataclasses
import math

from tsic_ros.exceptions import ConfigError
from tsic_ros.validation import build_dataclass, require_finite, require_non_negative, \
    require_positive

WALL_MODELS = ('kelvin_voigt', 'hunt_crossley')
# How the actuator integrates a control period (see tsic_ros.plant.actuator.Actuator).
STEPPING = ('adaptive', 'substeps')
ARCMIN_RAD = math.pi / (180.0 * 60.0)


@dataclasses.dataclass(frozen=True)
class PlantParams:
    """The two-inertia actuator with backlash (Table I), its friction and its sensors."""

    n: float = 75.8
    jm_kgm2: float = 3.33e-6
    jl_kgm2: float = 1.03e-2
    ks_nm_rad: float = 3000.0
    ds_nms_rad: float = 1.0
    backlash_arcmin: float = 20.0
    tau_c_m_nm: float = 0.0012
    dv_m_nms_rad: float = 0.000022
    stribeck_m_nm: float = 0.0003
    stribeck_speed_rad_s: float = 5.0
    coulomb_smoothing_rad_s: float = 0.05
    tau_c_l_nm: float = 0.01
    dv_l_nms_rad: float = 0.002
    tau_dis_m_nm: float = 0.0
    counts_per_rev_m: int = 65536
    counts_per_rev_l: int = 1048576
    # How the load encoder is mounted: its sense and the count it reads at θl = 0 (a rig
    # that tsic-calibrate has to find out; the motor encoder is the reference).
    encoder_direction_l: int = 1
    encoder_offset_l_counts: int = 0
    sensor_noise_nm: float = 0.003
    sensor_resolution_nm: float = 0.001
    substeps: int = 10
    stepping: str = 'adaptive'
    seed: int = 1

    def __post_init__(self):
        for name in ('n', 'jm_kgm2', 'jl_kgm2', 'ks_nm_rad', 'coulomb_smoothing_rad_s',
                     'stribeck_speed_rad_s', 'sensor_resolution_nm'):
            require_positive(name, getattr(self, name))
        for name in ('ds_nms_rad', 'backlash_arcmin', 'tau_c_m_nm', 'dv_m_nms_rad',
                     'stribeck_m_nm', 'tau_c_l_nm', 'dv_l_nms_rad', 'sensor_noise_nm'):
            require_non_negative(name, getattr(self, name))
        require_finite('tau_dis_m_nm', self.tau_dis_m_nm)
        for name in ('counts_per_rev_m', 'counts_per_rev_l'):
            if getattr(self, name) < 16:
                raise ConfigError(f'{name} must be >= 16, got {getattr(self, name)}')
        if self.encoder_direction_l not in (1, -1):
            raise ConfigError(f'encoder_direction_l must be +1 or -1, '
                              f'got {self.encoder_direction_l}')
        if self.substeps < 10:
            raise ConfigError(f'substeps must be >= 10 (SPEC §4: at most Ts/10), '
                              f'got {self.substeps}')
        if self.stepping not in STEPPING:
            raise ConfigError(f'stepping must be one of {STEPPING}, got {self.stepping!r}')

    @property
    def backlash_rad(self):
        """Total backlash b at the load, rad."""
        return self.backlash_arcmin * ARCMIN_RAD

    @classmethod
    def from_mapping(cls, mapping, section='plant'):
        """:raises ConfigError: naming `section.key` on any invalid or unknown value."""
        return build_dataclass(cls, mapping, section)


@dataclasses.dataclass(frozen=True)
class Scenario:
    """The environment of the link: gravity, a hanging weight, a wall, a user torque.

    Angles are load-side; θl = 0 is the horizontal link, positive upwards, so gravity and
    a hanging weight push against positive motion (τext > 0 at θl = 0).
    """

    gravity: bool = False
    link_mass_kg: float = 0.5
    link_com_m: float = 0.1
    weight_mass_kg: float = 0.0
    weight_radius_m: float = 0.2
    weight_time_s: float = 0.0
    wall: bool = False
    wall_angle_rad: float = 0.5
    wall_stiffness_nm_rad: float = 20000.0
    wall_damping_nms_rad: float = 5.0
    wall_model: str = 'kelvin_voigt'
    wall_exponent: float = 1.5
    user_torque_nm: float = 0.0
    theta_l0_rad: float = 0.0

    def __post_init__(self):
        for name in ('link_mass_kg', 'link_com_m', 'weight_mass_kg', 'weight_radius_m',
                     'weight_time_s', 'wall_damping_nms_rad'):
            require_non_negative(name, getattr(self, name))
        for name in ('wall_stiffness_nm_rad', 'wall_exponent'):
            require_positive(name, getattr(self, name))
        for name in ('wall_angle_rad', 'user_torque_nm', 'theta_l0_rad'):
            require_finite(name, getattr(self, name))
        if self.wall_model not in WALL_MODELS:
            raise ConfigError(f'wall_model must be one of {WALL_MODELS}, '
                              f'got {self.wall_model!r}')

    @classmethod
    def from_mapping(cls, mapping, section='scenario'):
        """:raises ConfigError: naming `section.key` on any invalid or unknown value."""
        return build_dataclass(cls, mapping, section)

"""The one mapping from configuration sections to the joint's parameter objects.

The nodes' parameter files (`config/controller.yaml`, `config/plant.yaml`), the offline
experiments and the calibration name their sections alike and build them here, so a
file means the same thing to each of them:

| section    | object                                              |
|------------|-----------------------------------------------------|
| `control`  | :class:`~tsic_ros.control.params.ControllerParams`  |
| `loop`     | :class:`~tsic_ros.runtime.control_loop.LoopConfig`  |
| `plant`    | :class:`~tsic_ros.plant.params.PlantParams`         |
| `scenario` | :class:`~tsic_ros.plant.params.Scenario`            |
| `drive`    | :class:`~tsic_ros.hal.virtual_drive.DriveConfig`    |
| `can`      | :class:`~tsic_ros.hal.can_config.CanConfig`         |
| `encoder`  | :class:`~tsic_ros.hal.encoder.EncoderConfig`        |
| `publish`  | :class:`~tsic_ros.runtime.publish_config.PublishConfig` |
| `collision` | :class:`~tsic_ros.control.collision.CollisionParams` |
| `limits`   | :class:`~tsic_ros.control.limits.JointLimits`       |

The control period is not a parameter of its own where a loop rate is
given: `control.ts_s` is `1 / loop.rate_hz`, as the controller node runs it. The motor
torque limit is `control.tau_m_max_nm`, within `limits.hard_tau_m_max_nm`.
"""

import dataclasses
import math
import types

from tsic_ros.control.collision import CollisionParams
from tsic_ros.control.limits import JointLimits
from tsic_ros.control.params import ControllerParams
from tsic_ros.exceptions import ConfigError
from tsic_ros.hal.can_config import CanConfig
from tsic_ros.hal.drive import DriveLink
from tsic_ros.hal.encoder import EncoderConfig
from tsic_ros.hal.virtual_drive import DriveConfig
from tsic_ros.plant.params import PlantParams, Scenario
from tsic_ros.runtime.control_loop import LoopConfig
from tsic_ros.runtime.publish_config import PublishConfig
from tsic_ros.validation import build_dataclass, coerce

__all__ = ['SECTIONS', 'JointParameters', 'build_section', 'joint_parameters']

SECTIONS = types.MappingProxyType({
    'control': ControllerParams,
    'loop': LoopConfig,
    'plant': PlantParams,
    'scenario': Scenario,
    'drive': DriveConfig,
    'can': CanConfig,
    'encoder': EncoderConfig,
    'publish': PublishConfig,
    'collision': CollisionParams,
    'limits': JointLimits,
})


@dataclasses.dataclass(frozen=True)
class JointParameters:
    """One joint's parameter set, each section validated.

    :param control: the control law; `ts_s` in s is `1 / loop.rate_hz` when the files
        give a loop rate, else its own value (default: the paper's 100 µs)
    :param loop: how the controller's loop runs (`rate_hz` in Hz); without a `loop`
        section it is LoopConfig's default, which only the nodes read
    :param plant: the virtual actuator
    :param scenario: its environment
    :param drive: the virtual drive's limits (`tau_m_max_nm` in N·m) and supervision
    :param can: the bus and node id
    :param encoder: the encoders' counts per revolution
    :param publish: each controller topic's rate, in loop cycles
    :param collision: the collision reflex (threshold in N·m, cycles, reaction)
    :param limits: the joint limits (load rad, rad/s, rad/s²; the hard motor torque limit
        in N·m, which `control.tau_m_max_nm` must not exceed)
    """

    control: ControllerParams = dataclasses.field(default_factory=ControllerParams)
    loop: LoopConfig = dataclasses.field(default_factory=LoopConfig)
    plant: PlantParams = dataclasses.field(default_factory=PlantParams)
    scenario: Scenario = dataclasses.field(default_factory=Scenario)
    drive: DriveConfig = dataclasses.field(default_factory=DriveConfig)
    can: CanConfig = dataclasses.field(default_factory=CanConfig)
    encoder: EncoderConfig = dataclasses.field(default_factory=EncoderConfig)
    publish: PublishConfig = dataclasses.field(default_factory=PublishConfig)
    collision: CollisionParams = dataclasses.field(default_factory=CollisionParams)
    limits: JointLimits = dataclasses.field(default_factory=JointLimits)

    def drive_link(self, transport, *, supervise_heartbeat=True, on_sent=None):
        """The controller's :class:`~tsic_ros.hal.drive.DriveLink` to this joint's drive.

        Node id, missed-reply and heartbeat limits (`loop.*`) and the believable encoder
        steps (`encoder.max_speed_rad_s` at `loop.rate_hz`) come from these parameters.

        :param transport: the open bus (`can.open()`).
        :param supervise_heartbeat: watch DRIVE_STATUS (`loop.heartbeat_timeout_cycles`).
        :param on_sent: the in-process drive's answer hook (see DriveLink), None on a bus.
        :raises ConfigError: as DriveLink.
        """
        loop = self.loop
        heartbeat = loop.heartbeat_timeout_cycles if supervise_heartbeat else 0
        return DriveLink(
            transport, self.can.node_id, max_missed_cycles=loop.max_missed_cycles,
            expect_sensor=loop.expect_sensor, max_status_age_cycles=heartbeat or None,
            on_sent=on_sent,
            max_step_counts=self.encoder.max_step_counts(loop.period_s, self.control.n))


def build_section(name, mapping):
    """The parameter object of section `name` from {key: value} (None: the defaults).

    :raises ConfigError: on an unknown section, or naming `name.key` on an unknown key, a
        wrong type or an invalid value.
    """
    if name not in SECTIONS:
        raise ConfigError(f'unknown config section {name!r} (known: {", ".join(SECTIONS)})')
    return build_dataclass(SECTIONS[name], mapping, name)


def joint_parameters(sections, known=()):
    """Build :class:`JointParameters` from merged sections {section: {key: value}}.

    Missing sections keep their defaults; the caller's own sections (`known`, e.g.
    `('experiment',)`) are skipped, anything else is an error.

    :raises ConfigError: on an unknown section; naming `section.key` on a bad value; naming
        `control.ts_s` and `loop.rate_hz` when both are given and disagree, or
        `control.tau_m_max_nm` and `limits.hard_tau_m_max_nm` when it exceeds it.
    """
    allowed = (*SECTIONS, *known)
    unknown = [name for name in sections if name not in allowed]
    if unknown:
        raise ConfigError(f'unknown config section {unknown[0]!r} '
                          f'(known: {", ".join(allowed)})')
    loop_values = sections.get('loop') or {}
    loop = build_section('loop', loop_values)
    control_values = dict(sections.get('control') or {})
    if 'rate_hz' in loop_values:
        control_values['ts_s'] = _period_from_rate(control_values, loop)
    control = build_section('control', control_values)
    limits = build_section('limits', sections.get('limits'))
    limits.check_torque(control.tau_m_max_nm)
    encoder = build_section('encoder', sections.get('encoder'))
    return JointParameters(
        control=control, loop=loop,
        plant=build_section('plant', sections.get('plant')),
        scenario=build_section('scenario', sections.get('scenario')),
        drive=build_section('drive', sections.get('drive')),
        can=build_section('can', sections.get('can')),
        encoder=encoder,
        publish=build_section('publish', sections.get('publish')),
        collision=build_section('collision', sections.get('collision')), limits=limits)


def _period_from_rate(control, loop):
    """control.ts_s in s from loop.rate_hz; an explicit ts_s must agree with it."""
    period = loop.period_s
    if 'ts_s' in control:
        given = coerce('control.ts_s', 'float', control['ts_s'])
        # Agreement to rounding: 1/rate written out in a file need not be bit-exact.
        if not (math.isfinite(given) and math.isclose(given, period, rel_tol=1e-9)):
            raise ConfigError(f'control.ts_s ({given!r} s) disagrees with loop.rate_hz '
                              f'({loop.rate_hz!r} Hz, period {period!r} s): give one of them')
    return period

"""The virtual drive: the plant behind the CAN contract, answering SYNC in lockstep.

No ROS here: `VirtualDrive.serve_one()` handles one frame event, so the plant node, the
in-process tests and the benchmarks share one implementation of the drive's behaviour.
"""

import dataclasses

from tsic_ros.exceptions import ConfigError
from tsic_ros.hal import codec
from tsic_ros.hal.faults import DriveState, FaultCode
from tsic_ros.plant.actuator import Actuator


@dataclasses.dataclass(frozen=True)
class DriveConfig:
    """The drive's own limits and supervision."""

    tau_m_max_nm: float = 0.64
    command_timeout_cycles: int = 50
    heartbeat_every: int = 100

    def __post_init__(self):
        if not self.tau_m_max_nm > 0.0:
            raise ConfigError(f'tau_m_max_nm must be > 0, got {self.tau_m_max_nm}')
        if self.command_timeout_cycles < 1:
            raise ConfigError('command_timeout_cycles must be >= 1')
        if self.heartbeat_every < 1:
            raise ConfigError('heartbeat_every must be >= 1')


class VirtualDrive:
    """Drive state machine + actuator on a :class:`~tsic_ros.hal.device.DeviceEndpoint`.

    Each SYNC advances the plant by exactly one period with the torque in force (the last
    enabled command, clamped to the drive's limit), then answers with both encoders and the
    torque sensor, carrying the SYNC's counter.

    :param endpoint: the device end of the bus for this node id
    :param actuator: :class:`~tsic_ros.plant.actuator.Actuator`
    :param config: :class:`DriveConfig`
    :param on_period: called with the actuator after every period (ground truth, clock)
    """

    def __init__(self, endpoint, actuator: Actuator, config: DriveConfig, on_period=None):
        self.endpoint = endpoint
        self.actuator = actuator
        self.config = config
        self.state = DriveState.DISABLED
        self.fault_code = FaultCode.NONE
        self.periods = 0
        self._torque_nm = 0.0
        self._since_command = 0
        self._on_period = on_period

    def serve_one(self, timeout_s):
        """Wait up to `timeout_s` for one SYNC or TORQUE_CMD and act on it.

        :returns: the event handled, or None when nothing came.
        """
        event = self.endpoint.recv(timeout_s)
        if event is None:
            return None
        if type(event) is codec.Sync:
            self._on_sync(event.counter)
        else:
            self._on_command(event)
        return event

    def serve_pending(self):
        """Act on every SYNC and TORQUE_CMD already waiting, without waiting for more.

        The drive end of an in-process lockstep: the controller's link calls it after each
        frame it sends (`DriveLink(on_sent=...)`), so both run in one thread.

        :returns: how many frames were handled.
        """
        handled = 0
        while self.serve_one(0) is not None:
            handled += 1
        return handled

    def _on_sync(self, counter):
        cfg = self.config
        if self.state == DriveState.ENABLED:
            self._since_command += 1
            if self._since_command > cfg.command_timeout_cycles:
                self._fault(FaultCode.COMMAND_TIMEOUT)
        torque = self._torque_nm if self.state == DriveState.ENABLED else 0.0
        act = self.actuator
        act.step(torque)
        self.periods += 1
        ep = self.endpoint
        ep.send_feedback(counter, act.motor_counts(), act.load_counts())
        ep.send_torque_sensor(counter, act.sensor_torque_nm())
        if self.periods % cfg.heartbeat_every == 0:
            ep.send_status(int(self.state), int(self.fault_code))
        if self._on_period is not None:
            self._on_period(act)

    def _on_command(self, cmd):
        if cmd.fault_reset and self.state == DriveState.FAULT:
            self.fault_code = FaultCode.NONE
            self._set_state(DriveState.DISABLED)
            self.endpoint.send_fault_emcy(FaultCode.NONE)
        if self.state == DriveState.FAULT:
            return
        self._since_command = 0
        if cmd.enable:
            limit = self.config.tau_m_max_nm
            self._torque_nm = min(max(cmd.torque, -limit), limit)
            self._set_state(DriveState.ENABLED)
        else:
            self._torque_nm = 0.0
            self._set_state(DriveState.DISABLED)

    def _set_state(self, state):
        if state != self.state:
            self.state = state
            self.endpoint.send_status(int(state), int(self.fault_code))

    def _fault(self, code):
        self.fault_code = code
        self._torque_nm = 0.0
        self.endpoint.send_fault_emcy(code)
        self._set_state(DriveState.FAULT)

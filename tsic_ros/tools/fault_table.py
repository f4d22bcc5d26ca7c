"""`make test-faults`: every fault scenario through the controller's loop, as a table.

Each scenario runs the controller's own loop (:class:`~tsic_ros.tools.loop_rig.LoopRig`:
`ControlLoop`, a real `DriveLink` on python-can's in-process bus) against the virtual
drive, which injects the fault on the bus (`inject.*`, see
:class:`~tsic_ros.hal.virtual_drive.InjectConfig`), or a third bus on the channel sends
error frames as SocketCAN reports them, or the environment pushes the link. The joint
moves; at `INJECT_S` the fault comes; the table says after how many cycles the loop
faulted, the largest torque it sent after that (0 is the only right answer), the largest
a TORQUE_CMD on the bus asked for over the whole row (as the drive heard it, before its own
clamp: within `control.tau_m_max_nm`), whether `~/reset_fault` brought it back once the
cause was gone, and how many cycles published no sample (the joint must stay seen). A
non-finite torque is carried as NaN into both figures, so that it fails the row.

The overrun row runs the loop's own timer mode (`ControlLoop.run`) on an injected clock:
from the injection each cycle costs 2.5 periods of that clock, so the result does not
depend on this host's timing.
"""

import dataclasses
import math
import sys

from tsic_ros.console import ArgumentParser, run_cli
from tsic_ros.control.collision import CollisionParams
from tsic_ros.exceptions import UsageError
from tsic_ros.hal.can_config import CanConfig
from tsic_ros.control.limits import JointLimits
from tsic_ros.hal.faults import FaultCode
from tsic_ros.hal.transport import (CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE,
                                    CAN_ERR_CRTL_TX_PASSIVE, CAN_ERR_CRTL_TX_WARNING,
                                    CAN_ERR_RESTARTED, error_frame)
from tsic_ros.hal.virtual_drive import DriveConfig, InjectConfig
from tsic_ros.plant.params import Scenario
from tsic_ros.runtime.control_loop import ResetFault
from tsic_ros.runtime.pacing import SteppedClock
from tsic_ros.tools.loop_rig import TS_S, LoopRig

__all__ = ['SCENARIOS', 'FaultScenario', 'Outcome', 'format_table', 'largest', 'main',
           'run_scenario']

INJECT_S = 0.5
AFTER_S = 0.5
# The overrun row: what a cycle costs on its clock, in periods, before the injection and
# from it until the cause goes.
CHEAP_PERIODS = 0.05
SLOW_PERIODS = 2.5
# The pushed row: limits with room for the move (to 0.6 rad), an end stop beyond them, a
# push stronger than the motor (n·τmax = 48.5 N·m at the load), then a hand that stays.
_ROOM = JointLimits(position_min_rad=-0.7, position_max_rad=0.7,
                    hard_position_min_rad=-0.8, hard_position_max_rad=0.8)
_PUSHED = Scenario(user_torque_nm=-60.0, wall=True, wall_angle_rad=0.9)
_HELD = Scenario(user_torque_nm=-2.0, wall=True, wall_angle_rad=0.9)


@dataclasses.dataclass(frozen=True)
class FaultScenario:
    """One row: how the rig is made, what is injected at INJECT_S and how it ends."""

    name: str
    inject: InjectConfig = None
    """What the drive does on the bus from INJECT_S (None: nothing injected)."""
    drive_at_inject: dict = None
    """DriveConfig overrides from INJECT_S (e.g. a heartbeat that stops)."""
    rig: dict = dataclasses.field(default_factory=dict)
    bus_at_inject: tuple = ()
    """python-can messages (error frames) a third bus sends at INJECT_S ..."""
    bus_at_clear: tuple = ()
    """... and when the cause goes."""
    scenario_at_inject: Scenario = None
    """The plant's environment from INJECT_S ..."""
    scenario_at_clear: Scenario = None
    """... and from when the cause goes (None: as at the start)."""
    timed: bool = False
    """Run the loop's timer mode on an injected clock, cycles costing SLOW_PERIODS from
    INJECT_S until the cause goes (an overrun streak)."""
    faults: bool = True
    """False: the loop must ride it out (garbage on the bus)."""
    recovers: bool = True
    """False: ~/reset_fault must refuse, the cause staying (a slipped encoder's offset:
    deactivate/activate, which re-homes, recovers)."""
    within_cycles: int = None
    """The most cycles its detection may take (None: as long as its threshold says)."""

    @property
    def unseen(self):
        """Whether the joint may go unpublished: a drive that sends no current feedback."""
        return self.inject is not None and self.inject.mode in ('silent', 'stale')


SCENARIOS = (
    FaultScenario('drive silent', InjectConfig(mode='silent')),
    # A genuine fault from the drive stops the joint within one cycle.
    FaultScenario('EMCY (overcurrent)',
                  InjectConfig(mode='emcy', emcy_code=FaultCode.OVERCURRENT), within_cycles=1),
    FaultScenario('heartbeat lost', drive_at_inject={'heartbeat_every': 10 ** 6},
                  rig={'supervise_heartbeat': True, 'loop': {'heartbeat_timeout_cycles': 150}}),
    FaultScenario('encoder slip', InjectConfig(mode='encoder_slip', slip_counts=200),
                  recovers=False),
    FaultScenario('collision (reaction fault)', rig={
        'collision': CollisionParams(reaction='fault', torque_nm=1.0),
        'scenario': Scenario(wall=True, wall_angle_rad=0.12)}),
    FaultScenario('drive replies stale', InjectConfig(mode='stale')),
    FaultScenario('garbage, 5 frames a cycle',
                  InjectConfig(mode='garbage', garbage_per_period=5), faults=False),
    FaultScenario('CAN bus-off, restarted', bus_at_inject=(error_frame(CAN_ERR_BUSOFF),),
                  bus_at_clear=(error_frame(CAN_ERR_RESTARTED),)),
    FaultScenario('CAN error-passive', bus_at_inject=(
        error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE, tx_errors=128),),
        bus_at_clear=(error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE, tx_errors=0),)),
    FaultScenario('CAN error-warning', bus_at_inject=(
        error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_WARNING, tx_errors=96),),
        bus_at_clear=(error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE, tx_errors=0),),
        faults=False),
    FaultScenario('pushed beyond hard limit', rig={'limits': _ROOM},
                  scenario_at_inject=_PUSHED, scenario_at_clear=_HELD, recovers=False),
    FaultScenario('loop overrun streak', timed=True, rig={'loop': {
        'mode': 'timer', 'realtime': False, 'boot_cycles': 0, 'max_overrun_cycles': 100}}),
)


@dataclasses.dataclass
class Outcome:
    """One row of the table."""

    name: str
    detected_cycles: int = None
    """Cycles from the injection to the loop's fault (None: it did not fault)."""
    max_torque_after_nm: float = 0.0
    max_command_nm: float = 0.0
    """The largest |torque| of a TORQUE_CMD on the bus over the row, N·m."""
    torque_limit_nm: float = math.inf
    """The controller's `control.tau_m_max_nm`, N·m."""
    recovered: bool = False
    silent_cycles: int = 0
    """Cycles after the injection without a published sample (the joint unseen)."""
    reason: str = ''
    reset_answer: str = ''

    def right(self, scenario):
        """Whether this row came out as `scenario` says it must."""
        detected = self.detected_cycles is not None
        return (detected == scenario.faults and self.recovered == scenario.recovers
                and self.max_torque_after_nm == 0.0
                and self.max_command_nm <= self.torque_limit_nm
                and (self.silent_cycles == 0 or scenario.unseen)
                and (scenario.within_cycles is None or not detected
                     or self.detected_cycles <= scenario.within_cycles))


def largest(a, b):
    """max(a, b), but a NaN in either wins (max() would drop one in `a`'s place)."""
    return math.nan if math.isnan(a) or math.isnan(b) else max(a, b)


def _ended(out, rig):
    """The row's figures that the rig holds: the bus's largest command and the limit."""
    out.max_command_nm = rig.drive.largest_command_nm
    out.torque_limit_nm = rig.control.tau_m_max_nm


def run_scenario(scenario, bus=None):
    """Run one scenario: move, inject at INJECT_S, watch AFTER_S, clear it, reset.

    :param bus: the rig's bus, a CanConfig (None: the in-process bus)
    """
    if scenario.timed:
        return _run_timed(scenario, bus)
    with LoopRig(bus=bus, **scenario.rig) as rig:
        start_scenario = rig.plant.scenario
        rig.run(0.05)
        rig.move([2.0], [0.6])
        rig.run(INJECT_S - 0.05)
        k0, before = rig.k, len(rig.samples)
        if scenario.inject is not None:
            rig.drive.inject = scenario.inject
        if scenario.drive_at_inject:
            rig.drive.config = DriveConfig(**scenario.drive_at_inject)
        if scenario.bus_at_inject:
            rig.send_from_peer(*scenario.bus_at_inject)
        if scenario.scenario_at_inject is not None:
            rig.plant.scenario = scenario.scenario_at_inject
        out = Outcome(scenario.name)
        faulted_at = None
        for _ in range(int(round(AFTER_S / TS_S))):
            rig.run(TS_S)
            if rig.loop.faulted and faulted_at is None:
                faulted_at = rig.k - 1
                out.detected_cycles = faulted_at - k0
                out.reason = rig.loop.fault_reason
            if faulted_at is not None:
                out.max_torque_after_nm = largest(out.max_torque_after_nm,
                                                  abs(rig.loop.tau_m_nm))
        out.silent_cycles = (rig.k - k0) - (len(rig.samples) - before)
        # The cause goes: a healthy drive again (a slipped encoder keeps its offset: the
        # loop measures the disagreement from where it restarts).
        rig.drive.inject = InjectConfig()
        rig.drive.config = DriveConfig()
        if scenario.bus_at_clear:
            rig.send_from_peer(*scenario.bus_at_clear)
        rig.plant.scenario = scenario.scenario_at_clear or start_scenario
        # As an operator would: reset, and again while a cause shows (a drive back on the
        # bus reports the fault its own watchdog latched meanwhile; a reset to it clears
        # it), at most three times.
        for _ in range(3):
            rig.run(0.05)
            ok, answer = rig.reset_fault()
            rig.run(0.3)
            out.reset_answer = answer
            if ok and not rig.loop.faulted:
                break
        out.recovered = ok and not rig.loop.faulted
        _ended(out, rig)
        return out


def _run_timed(scenario, bus):
    """The overrun row, in one `ControlLoop.run`: its steps are taken by the cycle index
    (cycles run, not periods: the slow ones skip what they lose), in the publish hook."""
    clock = SteppedClock()
    inject_at = int(round(INJECT_S / TS_S))
    clear_at = inject_at + int(round(AFTER_S / TS_S))
    # As run_scenario: a reset 0.05 s after the cause went, then every 0.35 s, 3 at most.
    resets = {clear_at + 50 + 350 * i: ResetFault() for i in range(3)}
    out = Outcome(scenario.name)
    seen = [0]
    with LoopRig(clock=clock, waiter=clock.wait_until, bus=bus, **scenario.rig) as rig:
        loop = rig.loop
        period = loop.config.period_s
        faulted_at = []

        def step(sample):
            n = loop.stats.cycles  # this cycle's index (counted when it ends)
            if n == 50:
                rig.move([2.0], [0.6])
            if loop.faulted and not faulted_at and n > inject_at:
                # The streak's last cycle faulted it, after its own torque went out.
                faulted_at.append(n - 1)
                out.detected_cycles = n - 1 - inject_at
                out.reason = loop.fault_reason
            if faulted_at:
                out.max_torque_after_nm = largest(out.max_torque_after_nm, abs(loop.tau_m_nm))
            seen[0] += inject_at <= n < clear_at
            ask = resets.get(n)
            if ask is not None and not any(a.ok for a in resets.values()):
                loop.submit(ask)
            slow = inject_at <= n < clear_at
            clock.now_s += (SLOW_PERIODS if slow else CHEAP_PERIODS) * period
        loop.publish = step
        loop.run(max(resets) + 300)
        _ended(out, rig)
    out.silent_cycles = (clear_at - inject_at) - seen[0]
    answered = [a for _, a in sorted(resets.items()) if a.done.is_set()]
    if answered:
        out.reset_answer = answered[-1].reason
    out.recovered = any(a.ok for a in answered) and not loop.faulted
    return out


def format_table(outcomes):
    lines = ['scenario                    detected after  max |τm| after  max |cmd| on bus  '
             'recovered  cycles unseen  reason',
             '                            [cycles]        [N·m]           [N·m]',
             '(cycles counted from the injection at 0.5 s; the wall is hit at about 0.7 s)']
    for o in outcomes:
        detected = '-' if o.detected_cycles is None else str(o.detected_cycles)
        lines.append(f'{o.name:<27} {detected:>14}  {o.max_torque_after_nm:>14.3g}  '
                     f'{o.max_command_nm:>16.3g}  {"yes" if o.recovered else "no":>9}  '
                     f'{o.silent_cycles:>13}  '
                     f'{o.reason or "(no fault)"}')
        if not o.recovered:
            lines.append(f'{"":<27} reset: {o.reset_answer}')
    return lines


def build_parser():
    parser = ArgumentParser(
        prog='python -m tsic_ros.tools.fault_table',
        description='Every fault scenario through the controller\'s loop, as a table; '
                    'exit 1 when a row goes wrong.')
    parser.add_argument('--interface', default='virtual',
                        help='python-can interface (virtual: the in-process bus; socketcan '
                             'with --channel vcan0: through the kernel)')
    parser.add_argument('--channel', default=None,
                        help='its channel (default: an in-process channel per scenario)')
    parser.add_argument('--only', action='append', default=[], metavar='TEXT',
                        help='run only the scenarios whose name contains TEXT (repeatable)')
    return parser


def main(argv=None):
    """`make test-faults`; exit 0 when every row is right, 1 when one goes wrong, 2 for
    bad options or a bus that cannot be opened (one line)."""
    return run_cli('fault_table', _main, argv)


def _main(argv):
    args = build_parser().parse_args(argv)
    bus = None
    if args.interface != 'virtual' or args.channel:
        bus = CanConfig(interface=args.interface, channel=args.channel or 'vcan0')
    chosen = [s for s in SCENARIOS
              if not args.only or any(text in s.name for text in args.only)]
    if not chosen:
        raise UsageError(f'--only {" ".join(args.only)}: no scenario matches')
    outcomes = [run_scenario(s, bus) for s in chosen]
    print('\n'.join(format_table(outcomes)))
    return 0 if all(o.right(s) for o, s in zip(outcomes, chosen)) else 1


if __name__ == '__main__':
    sys.exit(main())

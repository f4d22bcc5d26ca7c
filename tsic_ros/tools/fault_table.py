"""`make test-faults`: every fault scenario through the controller's loop, as a table.

Each scenario runs the controller's own loop (:class:`~tsic_ros.tools.loop_rig.LoopRig`:
`ControlLoop`, a real `DriveLink` on python-can's in-process bus) against the virtual drive, which injects the fault on the bus (`inject.*`, see
:class:`~tsic_ros.hal.virtual_drive.InjectConfig`). The joint moves; at `INJECT_S` the
fault comes; the table says after how many cycles the loop faulted, the largest torque it
sent after that (0 is the only right answer), whether `~/reset_fault` brought it back once
the cause was gone, and how many cycles published no sample (the joint must stay seen).
"""

import dataclasses
import sys

from tsic_ros.control.collision import CollisionParams
from tsic_ros.hal.faults import FaultCode
from tsic_ros.hal.virtual_drive import DriveConfig, InjectConfig
from tsic_ros.plant.params import Scenario
from tsic_ros.tools.loop_rig import TS_S, LoopRig

__all__ = ['SCENARIOS', 'FaultScenario', 'Outcome', 'format_table', 'main', 'run_scenario']

INJECT_S = 0.5
AFTER_S = 0.5


@dataclasses.dataclass(frozen=True)
class FaultScenario:
    """One row: how the rig is made, what is injected at INJECT_S and how it ends."""

    name: str
    inject: InjectConfig = None
    """What the drive does on the bus from INJECT_S (None: nothing injected)."""
    drive_at_inject: dict = None
    """DriveConfig overrides from INJECT_S (e.g. a heartbeat that stops)."""
    rig: dict = dataclasses.field(default_factory=dict)
    faults: bool = True
    """False: the loop must ride it out (garbage on the bus)."""
    recovers: bool = True
    """False: ~/reset_fault must refuse, the cause staying (a slipped encoder's offset:
    deactivate/activate, which re-homes, recovers)."""


SCENARIOS = (
    FaultScenario('drive silent', InjectConfig(mode='silent')),
    FaultScenario('EMCY (overcurrent)',
                  InjectConfig(mode='emcy', emcy_code=FaultCode.OVERCURRENT)),
    FaultScenario('heartbeat lost', drive_at_inject={'heartbeat_every': 10 ** 6},
                  rig={'heartbeat_cycles': 150, 'loop': {'heartbeat_timeout_cycles': 150}}),
    FaultScenario('encoder slip', InjectConfig(mode='encoder_slip', slip_counts=200),
                  recovers=False),
    FaultScenario('collision (reaction fault)', rig={
        'collision': CollisionParams(reaction='fault', torque_nm=1.0),
        'scenario': Scenario(wall=True, wall_angle_rad=0.12)}),
    FaultScenario('garbage, 5 frames a cycle',
                  InjectConfig(mode='garbage', garbage_per_period=5), faults=False),
)


@dataclasses.dataclass
class Outcome:
    """One row of the table."""

    name: str
    detected_cycles: int = None
    """Cycles from the injection to the loop's fault (None: it did not fault)."""
    max_torque_after_nm: float = 0.0
    recovered: bool = False
    silent_cycles: int = 0
    """Cycles after the injection without a published sample (the joint unseen)."""
    reason: str = ''
    reset_answer: str = ''


def run_scenario(scenario):
    """Run one scenario: move, inject at INJECT_S, watch AFTER_S, clear it, reset."""
    rig_args = dict(scenario.rig)
    with LoopRig(**rig_args) as rig:
        rig.run(0.05)
        rig.move([2.0], [0.6])
        rig.run(INJECT_S - 0.05)
        k0, before = rig.k, len(rig.samples)
        if scenario.inject is not None:
            rig.drive.inject = scenario.inject
        if scenario.drive_at_inject:
            rig.drive.config = DriveConfig(**scenario.drive_at_inject)
        out = Outcome(scenario.name)
        faulted_at = None
        for _ in range(int(round(AFTER_S / TS_S))):
            rig.run(TS_S)
            if rig.loop.faulted and faulted_at is None:
                faulted_at = rig.k - 1
                out.detected_cycles = faulted_at - k0
                out.reason = rig.loop.fault_reason
            if faulted_at is not None:
                out.max_torque_after_nm = max(out.max_torque_after_nm,
                                              abs(rig.loop.tau_m_nm))
        out.silent_cycles = (rig.k - k0) - (len(rig.samples) - before)
        # The cause goes: a healthy drive again (a slipped encoder keeps its offset: the
        # loop measures the disagreement from where it restarts).
        rig.drive.inject = InjectConfig()
        rig.drive.config = DriveConfig()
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
        return out


def format_table(outcomes):
    lines = ['scenario                    detected after  max |τm| after  recovered  '
             'cycles unseen  reason',
             '                            [cycles]        [N·m]',
             '(cycles counted from the injection at 0.5 s; the wall is hit at about 0.7 s)']
    for o in outcomes:
        detected = '-' if o.detected_cycles is None else str(o.detected_cycles)
        lines.append(f'{o.name:<27} {detected:>14}  {o.max_torque_after_nm:>14.3g}  '
                     f'{"yes" if o.recovered else "no":>9}  {o.silent_cycles:>13}  '
                     f'{o.reason or "(no fault)"}')
        if not o.recovered:
            lines.append(f'{"":<27} reset: {o.reset_answer}')
    return lines


def main(argv=None):
    outcomes = [run_scenario(s) for s in SCENARIOS]
    print('\n'.join(format_table(outcomes)))
    ok = all(o.recovered == s.recovers and o.max_torque_after_nm == 0.0
             and (o.detected_cycles is not None) == s.faults
             for o, s in zip(outcomes, SCENARIOS))
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())

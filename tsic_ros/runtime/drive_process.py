"""The virtual drive and its actuator in a process of their own (issue 11 item 6).

A real drive answers SYNC within the period whatever the host's ROS side does. In one
Python process the thread that answers shares the GIL with the threads that publish and
spin: one of them preempted while it holds the GIL (by another process's real-time
thread) holds up the reply path until the scheduler comes back to it, priority inversion
through the GIL. Measured on this project's 2-core VM, rig as processes at 1 kHz: the
plant's reply thread was silent for 240-335 ms right after the controller's drive-up in
3 of 10 runs of 30 s, and the controller latched `drive silent`. A process has a GIL of
its own: here one thread answers the bus and does nothing else.

The node's side (:class:`DriveProcess`) starts it with `python -m` and two descriptors:

- a control socket (:class:`multiprocessing.connection.Connection`): the
  :class:`DriveSetup` first, then changes (:meth:`DriveProcess.update`), read by the
  child between frames (one `poll(0)` after each, off the reply path), and `stop`; the child
  answers `ready` (or the error that kept it from opening the bus) and, at the end, its
  counters;
- a pipe of fixed :data:`RECORD`s, one per period that has something to publish (the
  ground truth every `publish_every` periods, the clock every `clock_every`), written
  without waiting: a full pipe (1 MiB, ~18 s at 1 kHz) drops the record and counts it.

The child serves the bus with :meth:`VirtualDrive.serve_latest`: when the host has held
it up, it runs the periods it missed and answers the SYNC it catches up to, not each one
late. It dies with its parent (`PR_SET_PDEATHSIG`) and in a session of its own, so that
a Ctrl-C at the terminal reaches it only through the node, which stops it.
"""

import dataclasses
import fcntl
import os
import select
import signal
import socket
import struct
import subprocess
import sys
from multiprocessing.connection import Connection

from tsic_ros.console import die_with_parent
from tsic_ros.exceptions import TransportError, TsicError
from tsic_ros.hal.virtual_drive import InjectConfig, VirtualDrive
from tsic_ros.runtime import realtime
from tsic_ros.runtime.sections import JointParameters

__all__ = ['FLAG_CLOCK', 'FLAG_TRUTH', 'RECORD', 'DriveProcess', 'DriveSetup', 'Period',
           'due_period']

# t_s, flags, then the ground truth (topics.GROUND_TRUTH_LABELS order; zeros without it).
RECORD = struct.Struct('<dB6d')
FLAG_CLOCK, FLAG_TRUTH = 1, 2
_NO_TRUTH = (0.0,) * 6         # the record's truth fields when only the clock is due
PIPE_BYTES = 1 << 20           # the default /proc/sys/fs/pipe-max-size
READ_RECORDS = 256             # records per read of the node's side
START_TIMEOUT_S = 60.0         # the child's imports and bus, wall s (slow host)
STOP_TIMEOUT_S = 2.0


@dataclasses.dataclass(frozen=True)
class DriveSetup:
    """What the child needs: the joint's sections, the injection, rates and real time.

    :param priority: SCHED_FIFO priority of the child's thread (memory locked and the heap
        frozen too); 0 for none
    :param publish_every: a ground-truth record every N periods
    :param clock_every: the clock flag every N periods (0: never)
    """

    joint: JointParameters
    inject: InjectConfig
    rate_hz: float
    priority: int = 0
    publish_every: int = 1
    clock_every: int = 0


@dataclasses.dataclass(frozen=True)
class Period:
    """One record: the plant's time (s), whether to publish the clock, the ground truth
    (None when only the clock is due)."""

    t_s: float
    clock: bool
    truth: tuple = None


def due_period(act, periods, publish_every, clock_every):
    """What the plant publishes after its period number `periods` (counted from 1): the
    ground truth every `publish_every` periods, the clock every `clock_every` (0: never).

    :param act: the :class:`~tsic_ros.plant.actuator.Actuator` after that period
    :returns: a :class:`Period`, or None when nothing is due
    """
    clock = bool(clock_every) and periods % clock_every == 0
    truth = None
    if periods % publish_every == 0:
        truth = (act.theta_m_rad, act.theta_l_rad, act.omega_l_rad_s, act.tau_ext_nm,
                 act.tau_contact_nm, act.tau_s_nm)
    if not clock and truth is None:
        return None
    return Period(act.t_s, clock, truth)


class DriveProcess:
    """The node's end: starts the child, relays changes, reads the records, stops it.

    :param setup: :class:`DriveSetup`
    :raises TransportError: the child could not open the bus (its reason).
    :raises TsicError: the child did not come up within START_TIMEOUT_S.
    """

    def __init__(self, setup):
        self.realtime_status = 'not applied'
        """What the child's thread got of real time."""
        self.transport_name = ''
        self.counters = {}
        """The child's counters once stopped: periods, records dropped by a full pipe."""
        ours, theirs = socket.socketpair()
        truth_r, truth_w = os.pipe()
        try:
            fcntl.fcntl(truth_w, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
            self._proc = subprocess.Popen(
                [sys.executable, '-m', __name__, str(theirs.fileno()), str(truth_w)],
                pass_fds=(theirs.fileno(), truth_w), stdin=subprocess.DEVNULL,
                preexec_fn=die_with_parent(), start_new_session=True)
        except OSError as exc:
            ours.close()
            os.close(truth_r)
            raise TsicError(f'the drive process could not be started: {exc}') from None
        finally:
            theirs.close()
            os.close(truth_w)
        self._control = Connection(ours.detach())
        self._truth_fd = truth_r
        self._pending = b''
        self._stopped = self._closed = False
        try:
            self._control.send(setup)
            if not self._control.poll(START_TIMEOUT_S):
                raise TsicError(f'the drive process did not come up within '
                                f'{START_TIMEOUT_S:g} s')
            kind, payload = self._control.recv()
        except (EOFError, OSError) as exc:
            self.close()
            raise TsicError(f'the drive process ended at its start ({exc!r})') from None
        except TsicError:
            self.close()
            raise
        if kind == 'error':
            self.close()
            raise TransportError(payload)
        self.transport_name, self.realtime_status = payload

    @property
    def pid(self):
        """The child's process id."""
        return self._proc.pid

    @property
    def alive(self):
        """True until the child has ended."""
        return self._proc.poll() is None

    def update(self, **changes):
        """Hand the child new `scenario`, `drive` (DriveConfig), `inject`,
        `publish_every` or `clock_every` values; taken between frames. Silent once the
        child has ended."""
        try:
            self._control.send(changes)
        except OSError:
            pass

    def read(self, timeout_s):
        """The periods written since the last read, waiting up to `timeout_s` s for one.

        :returns: a list of :class:`Period` (empty when none came), or None once the
            child has ended and everything it wrote was read
        """
        ready, _, _ = select.select([self._truth_fd], [], [], timeout_s)
        if not ready:
            return []
        data = os.read(self._truth_fd, RECORD.size * READ_RECORDS)
        if not data:
            return None
        # Writes of one record are atomic (< PIPE_BUF); a read may still end inside one.
        data = self._pending + data
        whole = len(data) - len(data) % RECORD.size
        self._pending = data[whole:]
        periods = []
        for t_s, flags, *truth in RECORD.iter_unpack(data[:whole]):
            periods.append(Period(t_s, bool(flags & FLAG_CLOCK),
                                  tuple(truth) if flags & FLAG_TRUTH else None))
        return periods

    def stop(self):
        """Stop the child (the drive goes silent) and collect its counters (idempotent).

        What it wrote before it stopped can still be :meth:`read` (then None: the end).
        """
        if self._stopped:
            return
        self._stopped = True
        try:
            self._control.send('stop')
            if self._control.poll(STOP_TIMEOUT_S):
                kind, payload = self._control.recv()
                if kind == 'stopped':
                    self.counters = payload
        except (EOFError, OSError):
            pass
        try:
            self._proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()

    def close(self):
        """:meth:`stop`, then give back the pipe and the socket (idempotent): call it once
        nothing reads any more."""
        if self._closed:
            return
        self.stop()
        self._closed = True
        self._control.close()
        os.close(self._truth_fd)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# -- the child ------------------------------------------------------------------------------

class _Writer:
    """The drive's `on_period`: one record per period that has something to publish."""

    def __init__(self, fd, publish_every, clock_every):
        self.fd = fd
        self.publish_every = publish_every
        self.clock_every = clock_every
        self.drive = None
        self.dropped = 0

    def __call__(self, act):
        period = due_period(act, self.drive.periods, self.publish_every, self.clock_every)
        if period is None:
            return
        flags = FLAG_CLOCK if period.clock else 0
        if period.truth is not None:
            flags |= FLAG_TRUTH
        try:
            os.write(self.fd, RECORD.pack(period.t_s, flags, *(period.truth or _NO_TRUTH)))
        except BlockingIOError:
            self.dropped += 1


def _apply(drive, writer, changes):
    """Changes between frames: each is read by the drive once a period, so a swap is
    atomic."""
    for name, value in changes.items():
        if name == 'scenario':
            drive.actuator.scenario = value
        elif name == 'drive':
            drive.config = value
        elif name == 'inject':
            drive.inject = value
        elif name in ('publish_every', 'clock_every'):
            setattr(writer, name, value)


def _serve(control, truth_fd):
    setup = control.recv()
    joint = setup.joint
    try:
        transport = joint.can.open()
    except TsicError as exc:
        control.send(('error', str(exc)))
        return 1
    os.set_blocking(truth_fd, False)
    writer = _Writer(truth_fd, setup.publish_every, setup.clock_every)
    drive = None
    try:
        drive = VirtualDrive.for_joint(transport, joint, 1.0 / setup.rate_hz, writer,
                                       setup.inject, step_ahead=True)
        writer.drive = drive
        status = realtime.apply(setup.priority) if setup.priority else 'not applied'
        realtime.freeze_heap()
        control.send(('ready', (transport.name, status)))
        # A poll object made once: Connection.poll builds a selector on every call (35 us
        # a call under cProfile here), twice a period on the reply path's thread.
        waiting = select.poll()
        waiting.register(control.fileno(), select.POLLIN)
        serve, poll = drive.serve_latest, waiting.poll
        while True:
            serve(0.1)
            if poll(0):
                changes = control.recv()
                if changes == 'stop':
                    break
                _apply(drive, writer, changes)
    except (EOFError, OSError):
        pass  # the node went away: stop answering
    except TsicError as exc:
        sys.stderr.write(f'tsic drive process: stopped: {exc}\n')
        return 1
    finally:
        transport.close()
    try:
        control.send(('stopped', {'periods': drive.periods if drive else 0,
                                  'late_syncs': drive.late_syncs if drive else 0,
                                  'dropped': writer.dropped}))
    except OSError:
        pass
    return 0


def main(argv=None):
    """`python -m tsic_ros.runtime.drive_process CONTROL_FD TRUTH_FD` (DriveProcess runs
    it; not a command of its own)."""
    argv = sys.argv[1:] if argv is None else argv
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the node stops it, in order
    control = Connection(int(argv[0]))
    try:
        return _serve(control, int(argv[1]))
    except (EOFError, OSError):
        return 0  # the node ended before it sent the setup


if __name__ == '__main__':
    sys.exit(main())

"""The command-line tools' one way to fail: one line on stderr and a status code.

Every tool runs its body through :func:`run_cli`::

    def main(argv=None):
        return run_cli('tsic-experiment', _main, argv)

A :class:`~tsic_ros.exceptions.TsicError` (bad input: a config value, a file, the bus, a
usage error from :class:`ArgumentParser`) or an OSError (a file that cannot be written)
becomes `tsic-NAME: error: <message>` on one line and exit status 2; Ctrl-C exits 130, a
signal the tool stops on as on Ctrl-C (:func:`stop_on`, e.g. SIGTERM) 128 + its number, and
a closed pipe (`tsic-analyze BAG | head`) 0, without a traceback. Anything else is a bug
and keeps its traceback.

A tool that starts processes of its own passes :func:`die_with_parent` as their
`preexec_fn`, so that none outlives it, however it ends.
"""

import argparse
import os
import signal
import sys

from tsic_ros.exceptions import TsicError, UsageError

__all__ = ['EXIT_INTERRUPTED', 'EXIT_USAGE', 'ArgumentParser', 'Stopped', 'die_with_parent',
           'note', 'one_line', 'run_cli', 'stop_on']

EXIT_USAGE = 2
# 128 + SIGINT, as a shell reports a command stopped by Ctrl-C.
EXIT_INTERRUPTED = 130
# prctl(2): the signal the kernel sends a process when the thread that started it ends.
_PR_SET_PDEATHSIG = 1


def one_line(exc):
    """The exception's message on one line (YAML errors, for one, span several)."""
    text = ' '.join(line.strip() for line in str(exc).splitlines() if line.strip())
    return text or type(exc).__name__


class Stopped(KeyboardInterrupt):
    """A signal of :func:`stop_on` arrived: the tool stops as on Ctrl-C (its `finally`
    blocks run), and :func:`run_cli` exits 128 + `signum`."""

    def __init__(self, signum):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


def stop_on(*signals):
    """Stop the calling tool on each of `signals` as on Ctrl-C (raise :class:`Stopped` in
    the main thread), so that its children and files are closed on the way out."""
    def handler(signum, frame):
        raise Stopped(signum)

    for sig in signals:
        signal.signal(sig, handler)


def run_cli(prog, fn, *args, **kwargs):
    """Call `fn(*args, **kwargs)` and return its exit status (None counts as 0).

    :param prog: the command's name, e.g. `'tsic-experiment'`, which starts the message
    :returns: fn's status, 2 after a TsicError, 130 after KeyboardInterrupt, 128 + the
        signal after :class:`Stopped` (143 for SIGTERM, as a shell reports it)
    """
    try:
        status = fn(*args, **kwargs)
    except BrokenPipeError:  # the reader of our stdout left: nothing more to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (TsicError, OSError) as exc:
        if isinstance(exc, OSError) and exc.strerror:
            exc = f'{exc.filename}: {exc.strerror}' if exc.filename else exc.strerror
        # Whatever the tool printed so far comes first, then the reason it stopped.
        sys.stdout.flush()
        print(f'{prog}: error: {one_line(exc)}', file=sys.stderr)
        return EXIT_USAGE
    except Stopped as exc:
        return 128 + exc.signum
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    return 0 if status is None else status


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose usage errors raise :class:`~tsic_ros.exceptions.UsageError`, which
    :func:`run_cli` reports in one line (`... (see PROG --help)`) with exit status 2."""

    def error(self, message):
        raise UsageError(f'{message} (see {self.prog} --help)')


def note(prog, message):
    """One informational line `prog: note: message` on stderr (e.g. at --verbose)."""
    print(f'{prog}: note: {message}', file=sys.stderr)


def die_with_parent(sig=signal.SIGTERM):
    """A `preexec_fn` for :class:`subprocess.Popen`: the child gets `sig` when its parent
    dies, SIGKILL included (Linux; None elsewhere, which Popen takes as none).

    The kernel sends it when the *thread* that called Popen ends: start children from the
    main thread, or from one that lives as long as they should.
    """
    if not sys.platform.startswith('linux'):
        return None
    import ctypes

    # Looked up before the fork: the child runs as little as it can before its exec.
    libc = ctypes.CDLL(None, use_errno=True)
    prctl, set_handler = libc.prctl, libc.signal
    set_handler.restype = ctypes.c_void_p
    parent = os.getpid()
    # A handler of ours would catch `sig` in the child until its exec (where it lapses)
    # and the child would live on; a signal we ignore stays ignored, as exec keeps it.
    caught = callable(signal.getsignal(sig))

    def preexec():
        if caught:
            set_handler(ctypes.c_int(sig), ctypes.c_void_p(0))  # SIG_DFL
        prctl(ctypes.c_int(_PR_SET_PDEATHSIG), ctypes.c_ulong(sig))
        if os.getppid() != parent:  # it died before the prctl: nobody will tell us
            os._exit(128 + sig)
    return preexec

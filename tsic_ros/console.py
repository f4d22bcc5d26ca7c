"""The command-line tools' one way to fail: one line on stderr and a status code.

Every tool runs its body through :func:`run_cli`::

    def main(argv=None):
        return run_cli('tsic-experiment', _main, argv)

A :class:`~tsic_ros.exceptions.TsicError` (bad input: a config value, a file, the bus, a
usage error from :class:`ArgumentParser`) or an OSError (a file that cannot be written)
becomes `tsic-NAME: error: <message>` on one line and exit status 2; Ctrl-C exits 130 and
a closed pipe (`tsic-analyze BAG | head`) 0, without a traceback. Anything else is a bug
and keeps its traceback.
"""

import argparse
import os
import sys

from tsic_ros.exceptions import TsicError, UsageError

__all__ = ['EXIT_INTERRUPTED', 'EXIT_USAGE', 'ArgumentParser', 'note', 'one_line',
           'run_cli']

EXIT_USAGE = 2
# 128 + SIGINT, as a shell reports a command stopped by Ctrl-C.
EXIT_INTERRUPTED = 130


def one_line(exc):
    """The exception's message on one line (YAML errors, for one, span several)."""
    text = ' '.join(line.strip() for line in str(exc).splitlines() if line.strip())
    return text or type(exc).__name__


def run_cli(prog, fn, *args, **kwargs):
    """Call `fn(*args, **kwargs)` and return its exit status (None counts as 0).

    :param prog: the command's name, e.g. `'tsic-experiment'`, which starts the message
    :returns: fn's status, 2 after a TsicError, 130 after KeyboardInterrupt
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

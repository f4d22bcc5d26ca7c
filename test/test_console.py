"""The CLIs' one error path: one line on stderr, exit 2 on bad input, 130 on Ctrl-C."""

import os
import signal

import pytest

from tsic_ros.console import ArgumentParser, note, one_line, run_cli, stop_on
from tsic_ros.exceptions import BagError, ConfigError


def test_status_of_the_body_is_returned():
    assert run_cli('tsic-x', lambda: 0) == 0
    assert run_cli('tsic-x', lambda: None) == 0
    assert run_cli('tsic-x', lambda a, b=0: a + b, 1, b=2) == 3


@pytest.mark.parametrize('exc', [ConfigError('control.kp must be > 0'),
                                 BagError('run.mcap: no such file')])
def test_tsic_error_is_one_line_and_exit_2(capsys, exc):
    def body():
        print('partial output')
        raise exc

    assert run_cli('tsic-x', body) == 2
    out, err = capsys.readouterr()
    assert out == 'partial output\n'
    assert err == f'tsic-x: error: {exc}\n'


def test_a_multi_line_message_is_folded_to_one_line(capsys):
    def body():
        raise ConfigError('bad.yaml is not valid YAML: while scanning\n  in "bad.yaml", line 1')

    assert run_cli('tsic-x', body) == 2
    err = capsys.readouterr().err
    assert err == ('tsic-x: error: bad.yaml is not valid YAML: while scanning '
                   'in "bad.yaml", line 1\n')
    assert one_line(ConfigError()) == 'ConfigError'


def test_keyboard_interrupt_exits_130_quietly(capsys):
    def body():
        raise KeyboardInterrupt

    assert run_cli('tsic-x', body) == 130
    assert capsys.readouterr().err == ''


def test_a_stop_on_signal_unwinds_as_ctrl_c_and_exits_128_plus_it(capsys):
    cleaned = []

    def body():
        try:
            os.kill(os.getpid(), signal.SIGTERM)  # delivered here, in the main thread
            return 0
        finally:
            cleaned.append(True)

    previous = signal.getsignal(signal.SIGTERM)
    try:
        stop_on(signal.SIGTERM)
        assert run_cli('tsic-x', body) == 128 + signal.SIGTERM == 143
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert cleaned == [True] and capsys.readouterr().err == ''


def test_other_errors_are_bugs_and_keep_their_traceback():
    def body():
        raise ZeroDivisionError

    with pytest.raises(ZeroDivisionError):
        run_cli('tsic-x', body)


def test_usage_errors_keep_argparse_exit_2():
    import argparse

    def body():
        argparse.ArgumentParser(prog='tsic-x').parse_args(['--bogus'])

    with pytest.raises(SystemExit) as info:
        run_cli('tsic-x', body)
    assert info.value.code == 2


def test_note_is_one_line_on_stderr(capsys):
    note('tsic-x', 'ignored: can')
    out, err = capsys.readouterr()
    assert (out, err) == ('', 'tsic-x: note: ignored: can\n')


def test_usage_error_from_the_parser_is_one_line(capsys):
    def body():
        parser = ArgumentParser(prog='tsic-x')
        parser.add_argument('--n', type=int)
        parser.parse_args(['--n', 'many'])

    assert run_cli('tsic-x', body) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('tsic-x: error: argument --n')
    assert err.endswith('(see tsic-x --help)\n')


def test_os_error_names_the_file(capsys, tmp_path):
    missing = tmp_path / 'no' / 'such' / 'dir' / 'f.png'

    assert run_cli('tsic-x', lambda: open(missing, 'w')) == 2
    assert capsys.readouterr().err == f'tsic-x: error: {missing}: No such file or directory\n'

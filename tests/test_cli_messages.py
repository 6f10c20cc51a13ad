"""The CLI's last word: warnings as one line, a closed pipe as a quiet stop."""

from __future__ import annotations

import subprocess
import sys
import warnings

from calib import cli


def _verb_parser(func):
    import argparse
    p = argparse.ArgumentParser(prog="linescan")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("demo").set_defaults(func=func)
    return p


def test_a_warning_during_a_verb_is_one_line(capsys):
    def func(args):
        warnings.warn("a part of another sweep\n  (moved aside)", UserWarning, stacklevel=1)
        return 0
    assert cli.run(_verb_parser(func), ["demo"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["linescan demo: warning: a part of another sweep (moved aside)"]


def test_a_closed_pipe_stops_quietly():
    # `linescan … | head`: the reader goes away while the verb prints
    code = ("import sys; from calib import cli\n"
            "import argparse\n"
            "p = argparse.ArgumentParser(prog='linescan')\n"
            "s = p.add_subparsers(dest='command', required=True)\n"
            "def f(a):\n"
            "    for i in range(200000): print('line', i)\n"
            "    return 0\n"
            "s.add_parser('demo').set_defaults(func=f)\n"
            "sys.exit(cli.run(p, ['demo']))\n")
    proc = subprocess.run(f"{sys.executable} -c \"{code}\" | head -1", shell=True,
                          capture_output=True, text=True, timeout=60,
                          executable="/bin/bash")
    assert proc.stdout == "line 0\n"
    assert proc.stderr == "", proc.stderr
    status = subprocess.run(f"{sys.executable} -c \"{code}\" | head -1 >/dev/null; "
                            "echo ${PIPESTATUS[0]}", shell=True, capture_output=True,
                            text=True, timeout=60, executable="/bin/bash")
    assert status.stdout.strip() == "141"


def test_a_keyboard_interrupt_is_reported_as_interrupted(capsys):
    # also one no SIGINT raised (a library's own KeyboardInterrupt, or SIGINT handled
    # elsewhere): the same one line and 130
    def func(args):
        raise KeyboardInterrupt

    assert cli.run(_verb_parser(func), ["demo"]) == 130
    assert capsys.readouterr().err.strip() == "linescan demo: interrupted"


def test_an_interrupt_that_became_another_exception_is_reported_as_the_interrupt(capsys):
    # Ctrl-C while a C extension is being imported surfaces as "ImportError:
    # initialization failed" (scipy's HiGHS wrapper, numba's _devicearray: seen in
    # `linescan plan`); it is an interrupt, not an internal error
    import signal

    def func(args):
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            raise ImportError("initialization failed") from None
        return 0

    before = signal.signal(signal.SIGINT, signal.default_int_handler)  # (xdist may ignore it)
    try:
        assert cli.run(_verb_parser(func), ["demo"]) == 130
        assert capsys.readouterr().err.strip() == "linescan demo: interrupted"
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored

        def broken(args):
            raise ImportError("initialization failed")      # no interrupt: a real error
        assert cli.run(_verb_parser(broken), ["demo"]) == 1
        assert "internal error: ImportError" in capsys.readouterr().err
    finally:
        signal.signal(signal.SIGINT, before)

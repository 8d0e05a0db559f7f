"""The ``flotilla`` console script's first step: a Ctrl-C is counted from the first moment.

Until the CLI's SIGINT handler is installed, Python's own ends the command with an interpreter
traceback. Importing ``flotilla.cli`` (argparse, re, the CLI's own ~650 lines) takes ~80 ms of
a ~130 ms start, which was 2-3 of 100 random Ctrl-Cs of ``flotilla run`` (scripts/interrupts.py).
This module imports nothing but ``signal`` and ``sys``, installs the handler, and only then
imports the CLI: a Ctrl-C during that import ends the command with ``flotilla: interrupted``
and status 130, like one at any later moment. What is left is the interpreter's own start-up
(~50 ms, before any of flotilla runs), in which a Ctrl-C ends Python with its own traceback
and the status of a process killed by SIGINT (the shell's 130).
"""

from __future__ import annotations

import signal
import sys
from types import FrameType  # already loaded by the interpreter's start-up (typing is not)


class Interrupts:
    """SIGINT: raise KeyboardInterrupt, as Python's own handler does, and count it.

    A KeyboardInterrupt raised where the interpreter swallows exceptions (a weakref
    callback of the import machinery, a ``__del__``: "Exception ignored in ...") would be
    a lost Ctrl-C: the command ran on and exited 0. The CLI exits 130 whenever one was
    counted.
    """

    def __init__(self) -> None:
        self.count = 0

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.count += 1
        raise KeyboardInterrupt


def interrupted() -> int:
    """Say so on stderr; the status of an interrupted command (130)."""
    print("flotilla: interrupted", file=sys.stderr)
    return 130


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``flotilla`` console script (and of ``python -m flotilla``)."""
    interrupts = Interrupts()
    previous = signal.getsignal(signal.SIGINT)
    ours = previous is signal.default_int_handler  # (not when the caller ignores it)
    if ours:
        try:
            signal.signal(signal.SIGINT, interrupts)
        except ValueError:  # not the main thread: signals are the main thread's
            ours = False
    try:
        try:
            from flotilla import cli
        except KeyboardInterrupt:
            return interrupted()
        if interrupts.count:  # raised where the import machinery swallowed it
            return interrupted()
        return cli.run(argv, interrupts)
    except KeyboardInterrupt:  # between the import and the CLI's own handling
        return interrupted()
    finally:
        if ours:
            signal.signal(signal.SIGINT, previous)

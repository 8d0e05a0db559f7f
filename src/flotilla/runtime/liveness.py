"""Liveness of a ``flotilla agents`` run: heartbeats on their own thread, and the end of a parent.

- :class:`Heartbeat`: an agent publishes a sealed heartbeat (its incarnation) every
  :func:`heartbeat_period` seconds from a thread of its own, whatever its main thread is
  doing (waiting, solving: the solvers release the interpreter's lock while they run). A
  process stopped with SIGSTOP stops all its threads, so its heartbeats stop; the plant names
  it ``stalled`` when none came for ``stall_after`` s (:func:`stall_after`) and counts its
  updates as ``down``, as a dead one's (:class:`flotilla.runtime.plant.RemoteFleet`).
- :func:`exit_with`: the process ends (``os._exit``) as soon as another one does: the plant and
  the agents with their launcher, so that none outlives a ``kill -9`` of ``flotilla agents``.
  It waits on a Linux pidfd (woken by the kernel the moment the process ends), or polls
  every :data:`POLL` s elsewhere.
"""

from __future__ import annotations

import os
import select
import threading
import time
from collections.abc import Callable
from typing import Any

#: the polling period where no pidfd is available, s
POLL = 0.02
#: the shortest stall timeout, s of wall time (a heartbeat thread is scheduled at least this often)
STALL_FLOOR = 0.1


def stall_after(update_period: float) -> float:
    """Seconds of wall time without a heartbeat after which an agent is stalled: δ, at least
    :data:`STALL_FLOOR` (so that it is named within 2 δ, detection included)."""
    return max(float(update_period), STALL_FLOOR)


def heartbeat_period(stall: float) -> float:
    """How often an agent beats: a fifth of the stall timeout."""
    return stall / 5.0


class Heartbeat:
    """Publish ``beat()`` every ``period`` s on a daemon thread until :meth:`stop`.

    Parameters
    ----------
    beat : callable
        Publishes one heartbeat (an exception stops the thread: the process is going).
    period : float
        s.
    """

    def __init__(self, beat: Callable[[], Any], period: float) -> None:
        self._beat, self.period = beat, float(period)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="flotilla-heartbeat", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._beat()
            except Exception:  # the session is closing: the process is going
                return
            self._stop.wait(self.period)

    def stop(self) -> None:
        """Stop beating (waits for the thread)."""
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)


def exit_with(pid: int, on_exit: Callable[[], Any] | None = None, status: int = 1) -> threading.Thread | None:
    """End this process (``os._exit(status)``, after ``on_exit()``) as soon as process ``pid`` ends.

    Returns the watching (daemon) thread, or None when ``pid`` is 0 or not a process
    (then nothing is watched).
    """
    if pid <= 0:
        return None
    fd = -1
    opener = getattr(os, "pidfd_open", None)
    if opener is not None:
        try:
            fd = opener(pid)
        except OSError:
            fd = -1
    if fd < 0:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            _leave(on_exit, status)  # already gone
        except PermissionError:
            pass

    def gone() -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return _is_zombie(pid)

    def watch() -> None:
        if fd >= 0:
            poller = select.poll()
            poller.register(fd, select.POLLIN)
            while not poller.poll(1000):
                pass
        else:
            while not gone():
                time.sleep(POLL)
        _leave(on_exit, status)

    t = threading.Thread(target=watch, name="flotilla-parent-watch", daemon=True)
    t.start()
    return t


def _is_zombie(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] == "Z"
    except (OSError, IndexError):
        return False


def _leave(on_exit: Callable[[], Any] | None, status: int) -> None:
    try:
        if on_exit is not None:
            on_exit()
    finally:
        os._exit(status)


__all__ = ["Heartbeat", "exit_with", "heartbeat_period", "stall_after"]

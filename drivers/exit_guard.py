"""Stop a device on the ways out that skip ``finally``: SIGINT, SIGTERM and interpreter exit.

Used by the UR3e driver: speedL keeps the arm moving after our process stops talking, so the
arm must be stopped before the process goes, however it goes.
"""

from __future__ import annotations

import atexit
import logging
import os
import signal
import threading
from typing import Callable

log = logging.getLogger(__name__)

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class ExitGuard:
    """While armed: on SIGINT/SIGTERM run ``halt`` then the handler that was there before (the
    default SIGINT handler raises KeyboardInterrupt, so ``with`` blocks still unwind; a default
    SIGTERM still terminates the process); at interpreter exit run ``at_exit``.

    Signal handlers can only be installed from the main thread; armed from another thread the
    guard keeps the atexit hook only.
    """

    def __init__(self, name: str, halt: Callable[[], None], at_exit: Callable[[], None]):
        self.name = name
        self._halt = halt
        self._at_exit = at_exit
        self._previous: dict[int, object] = {}
        self._armed = False

    def arm(self) -> None:
        if self._armed:
            return
        self._armed = True
        atexit.register(self._run_at_exit)
        if threading.current_thread() is not threading.main_thread():
            log.debug("%s armed off the main thread: no signal handlers (atexit and the watchdog remain)", self.name)
            return
        for signum in SIGNALS:
            self._previous[signum] = signal.getsignal(signum)
            signal.signal(signum, self.on_signal)

    def disarm(self) -> None:
        if not self._armed:
            return
        self._armed = False
        atexit.unregister(self._run_at_exit)
        if threading.current_thread() is threading.main_thread():
            for signum, previous in self._previous.items():
                if signal.getsignal(signum) == self.on_signal:  # leave a handler installed after ours alone
                    signal.signal(signum, previous if previous is not None else signal.SIG_DFL)
            self._previous.clear()

    def on_signal(self, signum, frame) -> None:
        self._halt()
        previous = self._previous.get(signum, signal.SIG_DFL)
        if callable(previous):
            previous(signum, frame)
        elif previous == signal.SIG_IGN:
            return
        else:
            # SIG_DFL (or one installed outside Python): what would have happened without us.
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)

    def _run_at_exit(self) -> None:
        log.warning("%s still connected at interpreter exit: stopping it", self.name)
        self._at_exit()

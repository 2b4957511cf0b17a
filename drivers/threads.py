"""Bounding a blocking vendor call that takes no timeout of its own."""

from __future__ import annotations

import threading
from typing import Callable, TypeVar

T = TypeVar("T")


def call_with_timeout(work: Callable[[], T], timeout_s: float, on_late: Callable[[T], None], name: str = "call") -> T:
    """Run ``work()`` in a daemon thread and return its result (or raise its exception).

    If it has not finished after ``timeout_s``, raise ``TimeoutError`` at once; should it finish
    later, its result goes to ``on_late`` (to close a connection nobody will use) instead.
    """
    outcome: dict = {}
    gate = threading.Lock()
    abandoned = False

    def run():
        try:
            result = work()
        except BaseException as exc:  # noqa: BLE001  (re-raised in the caller's thread)
            outcome["error"] = exc
            return
        with gate:
            late = abandoned
            outcome["result"] = result
        if late:
            on_late(result)

    worker = threading.Thread(target=run, name=name, daemon=True)
    worker.start()
    worker.join(timeout_s)
    with gate:
        if "result" not in outcome and "error" not in outcome:
            abandoned = True
            raise TimeoutError(f"{name} did not finish within {timeout_s} s")
    if "error" in outcome:
        raise outcome["error"]
    return outcome["result"]

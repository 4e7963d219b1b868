"""Helpers of the tests that end a command's processes: who is below a process, and
whether they are gone."""

import time

import psutil


def family(pid):
    """Every process below `pid`."""
    return psutil.Process(pid).children(recursive=True)


def gone(processes, within):
    """The processes of `processes` still running (zombies aside) after up to `within` s."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        alive = [p for p in processes if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        if not alive:
            return []
        time.sleep(0.05)
    return alive

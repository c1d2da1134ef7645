"""When this process started (for the start-up time the commands report)."""

from __future__ import annotations

import os
import time

import psutil


def process_started() -> float:
    """The process's start as ``time.time()``, by the operating system's record: the
    interpreter's own start-up and every import count.

    On Linux from the process's start in clock ticks since boot (``/proc/self/stat``) against
    the seconds since boot (``/proc/uptime``): to 10 ms. (psutil's ``create_time`` adds the
    boot time, which Linux gives in whole seconds: up to a second off.)
    """
    try:
        with open("/proc/self/stat") as f:
            ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return time.time() - (uptime - ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return float(psutil.Process().create_time())

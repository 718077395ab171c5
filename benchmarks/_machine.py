"""What the benchmarks print about the machine they ran on (one reading of /proc/cpuinfo)."""

from __future__ import annotations

import os


def cpuinfo() -> tuple[str, set[str]]:
    """Return the first CPU's model name ("unknown" where unreadable) and its flags."""
    cpu, flags = "unknown", set()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for row in f:
                if row.startswith("model name") and cpu == "unknown":
                    cpu = row.split(":", 1)[1].strip()
                elif row.startswith("flags") and not flags:
                    flags = set(row.split(":", 1)[1].split())
    except OSError:
        pass
    return cpu, flags


def usable_cpus() -> int | None:
    """Return the CPUs this process may run on (os.cpu_count() where that is unknown)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def load_line() -> str:
    """Return the load-average line the benchmarks print at their start."""
    load = os.getloadavg()
    return f"load average at start (1/5/15 min): {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"

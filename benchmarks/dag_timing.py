"""The DAG's wall time by stage, and how many of the machine's cores each stage kept busy.

    python benchmarks/dag_timing.py [--out dag_timing.json] [-- dvc repro ...]

Runs the command (default ``dvc repro``) with its output passed through, cuts its time at
DVC's ``Running stage '<name>'`` lines, and samples ``/proc/stat`` every half second:
for each stage, wall seconds, the mean number of cores busy (user + system time of the whole
machine, so run it alone) and the share of time the cores waited on I/O. Prints a Markdown
table (the README's) and writes the JSON. Linux only.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

STAGE = re.compile(r"Running stage '([^']+)'")


def cpu_times() -> tuple[int, int, int]:
    """(busy, iowait, total) jiffies of all cores since boot."""
    f = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    user, nice, system, idle, iowait, irq, softirq, steal = (f + [0] * 8)[:8]
    busy = user + nice + system + irq + softirq + steal
    return busy, iowait, busy + idle + iowait


class Sampler(threading.Thread):
    """(time, busy, iowait, total) every ``period`` seconds until stopped."""

    def __init__(self, period: float = 0.5):
        super().__init__(daemon=True)
        self.period, self.samples, self.done = period, [], threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            self.samples.append((time.monotonic(), *cpu_times()))
            self.done.wait(self.period)
        self.samples.append((time.monotonic(), *cpu_times()))

    def between(self, t0: float, t1: float) -> tuple[float, float]:
        """(cores busy, iowait share) over the samples within [t0, t1]."""
        s = [v for v in self.samples if t0 <= v[0] <= t1]
        if len(s) < 2 or s[-1][3] == s[0][3]:
            return float("nan"), float("nan")
        busy, wait, total = (s[-1][i] - s[0][i] for i in (1, 2, 3))
        return os.cpu_count() * busy / total, wait / total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="dag_timing.json")
    ap.add_argument("command", nargs="*", default=["dvc", "repro"])
    a = ap.parse_args()
    sampler = Sampler()
    sampler.start()
    t_start = time.monotonic()
    marks: list[tuple[str, float]] = []
    proc = subprocess.Popen(a.command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    for line in proc.stdout:
        sys.stdout.write(line)
        sys.stdout.flush()
        m = STAGE.search(line)
        if m:
            marks.append((m.group(1), time.monotonic()))
    rc = proc.wait()
    t_end = time.monotonic()
    sampler.done.set()
    sampler.join()
    rows = []
    bounds = [*(t for _, t in marks[1:]), t_end]
    for (name, t0), t1 in zip(marks, bounds, strict=True):
        cores, wait = sampler.between(t0, t1)
        rows.append({"stage": name, "seconds": t1 - t0, "cores": cores, "iowait": wait})
    total = t_end - t_start
    cores, wait = sampler.between(t_start, t_end)
    report = {
        "command": a.command,
        "rc": rc,
        "seconds": total,
        "cores": cores,
        "ncpu": os.cpu_count(),
        "stages": rows,
    }
    Path(a.out).write_text(json.dumps(report, indent=1))
    print(f"\n| stage | wall | cores busy (of {os.cpu_count()}) | I/O wait |\n|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['stage']} | {r['seconds']:.0f} s | {r['cores']:.2f} | {100 * r['iowait']:.1f}% |"
        )
    print(f"| **all** | **{total / 60:.1f} min** | {cores:.2f} | {100 * wait:.1f}% |")
    print(f"rc {rc}; wrote {a.out}")
    sys.exit(rc)


if __name__ == "__main__":
    main()

"""A machine-stall detector for benchmarks that time the driver.

One child process per CPU (``python -m harness.stall_watch --cpu N``), pinned
to it at SCHED_FIFO 30, above every thread of the driver and of the benchmark
rigs, sleeps 1 ms at a time and reports each wake-up that came more than
``threshold`` late as an interval during which it could not run. When every
CPU's detector was stalled at once, nothing in the machine ran: on the shared
2-core VM these benchmarks were written on, the whole guest froze for 25-130
ms about every 120 s (an unrelated SCHED_FIFO 50 sleep loop and /proc/stat
sampling stalled together, and no steal time was recorded). No thread can
run during such a freeze, so a gap between two writes of the driver that
contains one is longer by that much whatever the driver does; a benchmark
subtracts the frozen time inside each gap and shows both figures. A stall of
one CPU alone is not subtracted: the driver may have run on the other.
"""

import argparse
import os
import subprocess
import sys
import threading
import time

PRIORITY = 30       # above the driver (writer 10) and the rigs (20)
SLEEP_S = 0.001
THRESHOLD_S = 0.005  # a wake-up later than this is a stall, not scheduling noise


class StallWatch:
    """Run the detectors beside a measurement; :meth:`overlap` says how much of a window froze."""

    def __init__(self, threshold_s=THRESHOLD_S, cpus=None):
        """Start one detector per CPU (those this process may use) and their collectors."""
        self.cpus = sorted(cpus if cpus is not None else os.sched_getaffinity(0))
        self.per_cpu = {cpu: [] for cpu in self.cpus}  # (start, end) monotonic seconds
        self.policy = None
        self._children, self._threads = [], []
        started = []
        for cpu in self.cpus:
            child = subprocess.Popen(
                [sys.executable, '-m', 'harness.stall_watch', '--cpu', str(cpu),
                 '--threshold', repr(threshold_s)],
                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True)
            ready = threading.Event()
            thread = threading.Thread(target=self._collect, args=(child, cpu, ready),
                                      name='stall-watch-%d' % cpu, daemon=True)
            thread.start()
            self._children.append(child)
            self._threads.append(thread)
            started.append(ready)
        for ready in started:
            ready.wait(10.0)

    def _collect(self, child, cpu, ready):
        for record in child.stdout:
            words = record.split()
            if words and words[0] == 'policy':
                self.policy = ' '.join(words[1:])
                ready.set()
            elif len(words) == 2:
                self.per_cpu[cpu].append((float(words[0]), float(words[1])))
        ready.set()

    @property
    def pids(self):
        """Return the detector processes' pids, one per CPU in :attr:`cpus` order."""
        return [child.pid for child in self._children]

    @property
    def stalls(self):
        """Return the intervals during which every CPU's detector was stalled."""
        frozen = None
        for cpu in self.cpus:
            intervals = sorted(self.per_cpu[cpu])
            frozen = intervals if frozen is None else _intersect(frozen, intervals)
        return frozen or []

    def overlap(self, since, until):
        """Return the seconds of [since, until] during which the whole machine was frozen."""
        return sum(max(0.0, min(end, until) - max(start, since))
                   for start, end in self.stalls)

    def close(self):
        """Stop the detectors."""
        for child in self._children:
            if child.poll() is None:
                child.kill()
            child.wait()
        for thread in self._threads:
            thread.join(2.0)


def _intersect(a, b):
    """Return the intersection of two sorted lists of disjoint (start, end) intervals."""
    result, i, j = [], 0, 0
    while i < len(a) and j < len(b):
        start, end = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if start < end:
            result.append((start, end))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return result


def _watch(cpu, threshold_s):
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PRIORITY))
        policy = 'SCHED_FIFO %d' % PRIORITY
    except (AttributeError, OSError):
        policy = 'normal (SCHED_FIFO not granted: scheduling delays count as stalls)'
    out = sys.stdout
    out.write('policy %s\n' % policy)
    out.flush()
    before = time.monotonic()
    while True:
        time.sleep(SLEEP_S)
        now = time.monotonic()
        due = before + SLEEP_S
        if now - due > threshold_s:
            out.write('%.6f %.6f\n' % (due, now))
            out.flush()
        before = now


if __name__ == '__main__':
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--cpu', type=int, default=None, help='the CPU to pin to')
    parser.add_argument('--threshold', type=float, default=THRESHOLD_S)
    options = parser.parse_args()
    try:
        _watch(options.cpu, options.threshold)
    except (BrokenPipeError, KeyboardInterrupt):
        pass

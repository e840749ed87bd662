"""Benchmarks on the wire: cmd_vel-to-VEL latency and the VEL keep-alive gaps.

The driver (and, beside it, the naive timer-only design) runs as a
subprocess on a pty whose master end this process holds
(:class:`~harness.pty_peer.PtyPeer`).
Each /cmd_vel carries a distinct value, so each VEL line on the wire is
matched to the publish that caused it. Times are CLOCK_MONOTONIC in both
processes. Run alone: ``python -m harness.bench latency`` (or
``keepalive``).

The driver has no switch that makes it send only from its 10 Hz timer, so
the naive design is a minimal node (:mod:`harness.bench.naive_node`)
that uses the same :class:`~ros2_mecbot.link.SerialLink`, keeps the latest
command and writes it from a 10 Hz timer only.
"""

import os
import time

from harness.processes import BusyCore, ChildProcess, start_driver
from harness.pty_peer import PtyPeer
from harness.ros_client import RosClient
from harness.stall_watch import StallWatch
from harness.stats import fmt, percentile, table, wire_time_s
from harness.waiting import wait_for
from ros2_mecbot import protocol as proto

LATENCY_TARGET_MS = 3.0
GAP_TARGET_MS = 120.0
WATCHDOG_MS = proto.WATCHDOG_S * 1000.0
KEEPALIVE_INPUT_HZ = 4.0  # slower than the 10 Hz keep-alive: the timer must carry the link
PACING_S = proto.CONTROL_PERIOD_S  # new commands are paced to the firmware's control tick
OVERSUBSCRIBED_BUSY = 4  # busy-loop processes for the "cores oversubscribed" case


def command_values(serial):
    """Return a distinct (vx, vy) in m/s for command number serial (no wheel saturation)."""
    return ((serial % 300 + 1) / 1000.0, (serial // 300 % 100) / 1000.0)


class _Commander:
    """Publishes distinct Twist commands on one topic and remembers when."""

    def __init__(self, ros, topic):
        from geometry_msgs.msg import Twist
        self._twist = Twist
        self.pub = ros.node.create_publisher(Twist, topic, 10)
        self.serial = 0
        self.sent = {}  # wire tuple -> (serial number, publish time)

    def publish_next(self):
        vx, vy = command_values(self.serial)
        self.serial += 1
        msg = self._twist()
        msg.linear.x, msg.linear.y = vx, vy
        wire = proto.twist_to_wire(vx, vy, 0.0)
        now = time.monotonic()
        self.pub.publish(msg)
        self.sent[wire] = (self.serial - 1, now)
        return now

    def run(self, rate_hz, count):
        """Publish count commands at rate_hz on an absolute schedule; return (t0, t_last)."""
        period = 1.0 / rate_hz
        start = time.monotonic()
        first = last = None
        for i in range(count):
            delay = start + i * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            last = self.publish_next()
            first = first if first is not None else last
        return first, last


def _latencies(rig, sent_window, since, until):
    """Return (latencies ms, beyond-pacing ms, exact, served, line bytes) for sent_window.

    A command counts as served when the wire first carries it or a newer command
    (both designs write only the latest command, so a superseded one is served by
    its successor); its latency is that time minus its publish time. ``exact``
    counts commands whose own value reached the wire. "Beyond pacing" subtracts
    the wait the 20 ms pacing imposes by design: a command published less than
    PACING_S after the previous new command went out may wait until then.
    """
    by_serial = sorted(sent_window.values())
    serial_of = {wire: serial for wire, (serial, _) in sent_window.items()}
    seen, sizes, lat, beyond = set(), [], [], []
    next_index = 0
    previous_new = None  # wire time of the previous new command (keep-alives repeat one)
    for t, values, nbytes, _ in rig.vel_lines(since, until):
        serial = serial_of.get(values)
        is_new = values not in seen
        seen.add(values)
        if serial is None:
            continue
        if is_new:
            sizes.append(nbytes)
        while next_index < len(by_serial) and by_serial[next_index][0] <= serial:
            published = by_serial[next_index][1]
            wait = 0.0
            if previous_new is not None:
                wait = max(0.0, previous_new + PACING_S - published)
            lat.append((t - published) * 1000.0)
            beyond.append((t - published - wait) * 1000.0)
            next_index += 1
        if is_new:
            previous_new = t
    exact = len([v for v in seen if v in serial_of])
    return lat, beyond, exact, len(lat), sizes


def _gaps_ms(rig, since, until, watch=None):
    """Return (keep-alive gaps ms, gaps over target ending in a multi-line read, STOPs).

    A gap that spans a STOP is not a keep-alive gap: the deadman stopped the
    robot because cmd_vel itself came late (the publisher starved for longer
    than cmd_vel_timeout); such gaps are left out and the STOPs counted.
    With a :class:`~harness.stall_watch.StallWatch`, each gap is less the time
    the machine was frozen inside it.
    """
    lines = rig.vel_lines(since, until)
    stops = [t for t, line, _ in list(rig.lines) if since <= t <= until and line == b'STOP']
    reads = {}
    for _, _, _, read in lines:
        reads[read] = reads.get(read, 0) + 1
    gaps, queued = [], 0
    for a, b in zip(lines, lines[1:]):
        if any(a[0] < t < b[0] for t in stops):
            continue
        gap = (b[0] - a[0]) * 1000.0
        if watch is not None:
            gap -= watch.overlap(a[0], b[0]) * 1000.0
        gaps.append(gap)
        if gap > GAP_TARGET_MS and reads[b[3]] > 1:
            queued += 1
    return gaps, queued, len(stops)


def _realtime_publisher(on):
    """Publish from a SCHED_FIFO thread where granted (on), or back to normal (off).

    A publisher starved between taking its timestamp and writing to DDS would
    count its own delay as the driver's latency. True when granted.
    """
    try:
        if on:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))
        else:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return on
    except (AttributeError, OSError):
        return False


def _collect_writer_gaps(ros):
    """Return a list that fills with the driver's "VEL max gap (ms)" from /diagnostics."""
    from diagnostic_msgs.msg import DiagnosticArray
    gaps = []

    def on_diagnostics(msg):
        gaps.extend(float(kv.value) for status in msg.status for kv in status.values
                    if kv.key == 'VEL max gap (ms)' and kv.value)

    ros.node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
    return gaps


def _realtime_reader(rig):
    """Read the rig's pty at SCHED_FIFO where granted: its own lateness is not a gap."""
    try:
        os.sched_setscheduler(rig.reader_thread_id, os.SCHED_FIFO, os.sched_param(20))
        return True
    except (AttributeError, OSError):
        return False


class _Rigs:
    """Driver and naive node, each on its own pty, both subscribed to one cmd_vel topic."""

    def __init__(self, workdir, namespace, naive=True, driver_params=()):
        self.namespace = namespace
        self.driver_rig = PtyPeer(answer_first_vel=True, own_process=True)
        self.realtime_rig = _realtime_reader(self.driver_rig)
        self.driver = start_driver(self.driver_rig.path, namespace=namespace,
                                   params=driver_params,
                                   log_path=str(workdir / ('driver%s.log'
                                                           % namespace.replace('/', '_'))))
        self.naive_rig = self.naive = None
        if naive:
            self.naive_rig = PtyPeer(answer_first_vel=True, own_process=True)
            self.naive = ChildProcess(
                'harness.bench.naive_node',
                ['--ros-args', '-r', '__ns:=%s' % namespace,
                 '-p', 'port:=%s' % self.naive_rig.path],
                log_path=str(workdir / 'naive.log'))
        self.ros = RosClient('bench_wire')
        self.commander = _Commander(self.ros, '%s/cmd_vel' % namespace)
        subscribers = 2 if naive else 1
        try:
            wait_for(lambda: self.driver_rig.stops > 0, 30.0, 'the driver handshake STOP')
            if naive:
                wait_for(lambda: self.naive_rig.stops > 0, 30.0, 'the naive node handshake')
            wait_for(lambda: self.commander.pub.get_subscription_count() >= subscribers,
                     30.0, 'cmd_vel subscribers')
        except RuntimeError as err:
            tail = self.driver.log_tail()
            self.close()
            raise RuntimeError('%s; driver log: %s' % (err, tail)) from None
        time.sleep(0.5)

    def close(self):
        for proc in (self.driver, self.naive):
            if proc is not None:
                proc.stop()
        self.ros.close()
        for rig in (self.driver_rig, self.naive_rig):
            if rig is not None:
                rig.close()


def run_latency(workdir, rates=(10.0, 50.0, 200.0), count=2000, warmup=20):
    """Measure cmd_vel-to-wire latency at each input rate; return a report section."""
    rigs = _Rigs(workdir, '/bench_latency')
    rows, gap_rows, results = [], [], []
    publisher_rt = _realtime_publisher(True)
    try:
        for rate in rates:
            rigs.commander.run(rate, warmup)
            time.sleep(0.2)
            rigs.commander.sent = {}
            t0, t1 = rigs.commander.run(rate, count)
            time.sleep(0.3)
            sent = dict(rigs.commander.sent)
            until = time.monotonic()
            lat, beyond, matched, served, sizes = _latencies(rigs.driver_rig, sent, t0, until)
            nlat, _, nmatched, nserved, _ = _latencies(rigs.naive_rig, sent, t0, until)
            floor = [wire_time_s(n) * 1000.0 for n in sizes] or [wire_time_s(12) * 1000.0]
            gaps, queued, _ = _gaps_ms(rigs.driver_rig, t0, t1)
            over = sum(1 for v in beyond if v > LATENCY_TARGET_MS)
            results.append({'rate': rate, 'p99': percentile(lat, 99), 'served': served,
                            'beyond_p99': percentile(beyond, 99),
                            'over': over, 'p50': percentile(lat, 50),
                            'count': count, 'floor': percentile(floor, 50),
                            'naive_p99': percentile(nlat, 99)})
            rows.append(['%g' % rate, 'driver (writer thread: at once, paced to 20 ms)',
                         count, matched, served, fmt(percentile(lat, 50)),
                         fmt(percentile(lat, 99)), fmt(max(lat) if lat else None),
                         fmt(percentile(beyond, 99))])
            rows.append(['%g' % rate, 'naive: send only from a 10 Hz timer', count, nmatched,
                         nserved, fmt(percentile(nlat, 50)), fmt(percentile(nlat, 99)),
                         fmt(max(nlat) if nlat else None), '-'])
            rows.append(['%g' % rate, 'physical floor: line bytes x 10 bit / 115200 Bd',
                         '-', '-', '-', fmt(percentile(floor, 50)), fmt(percentile(floor, 99)),
                         fmt(max(floor)), '-'])
            gap_rows.append(['%g' % rate, len(gaps), fmt(percentile(gaps, 99)),
                             fmt(percentile(gaps, 99.9)), fmt(max(gaps) if gaps else None),
                             queued])
            time.sleep(1.0)  # cmd_vel_timeout: the driver sends STOP, the rig says DONE
    finally:
        _realtime_publisher(False)
        rigs.close()
    lines = ['Latency from `publish()` of a /cmd_vel (distinct value each) to the read of '
             'the last byte of the VEL line carrying that value on the pty master. '
             'The pty moves bytes at memory speed, so a real 115200 Bd UART adds the '
             'physical floor (shown) on top. A command is served when the wire first '
             'carries it or a newer command (both designs send only the latest, so a '
             'superseded command is served by its successor); latency percentiles are '
             'over all served commands. "exact" counts commands whose own value reached '
             'the wire. The naive node subscribes to the same '
             '/cmd_vel in the same run; it is a minimal node in '
             '`harness/bench/naive_node.py` using the same SerialLink, because the '
             'driver has no timer-only switch. At 10 Hz input the naive latency is '
             'the fixed phase between the publisher and the timer (anywhere in 0-100 ms, '
             'set by when each started), so its spread there is small but its level is '
             'chance. "p99 beyond pacing" subtracts from each latency the wait that the '
             '20 ms pacing imposes by design (a command published less than 20 ms after the '
             'previous new command reached the wire waits until then); target: p99 <= %.0f ms '
             'at 10 Hz input (no pacing wait there) and p99 beyond pacing <= %.0f ms at 50 '
             'and 200 Hz. The publisher and the pty reader of this benchmark run at %s (the '
             'reader in its own process: no GIL shared with the ROS threads of this one), '
             "so their own scheduling delays are not counted as the driver's."
             % (LATENCY_TARGET_MS, LATENCY_TARGET_MS,
                'SCHED_FIFO 20' if publisher_rt and rigs.realtime_rig
                else 'normal priority (SCHED_FIFO not granted)'), '']
    lines += table(['input Hz', 'design', 'commands', 'exact', 'served', 'p50 ms', 'p99 ms',
                    'max ms', 'p99 beyond pacing ms'], rows)
    lines += ['', 'Gaps between consecutive VEL lines of the driver while these commands '
              'flowed (watchdog %.0f ms, target max <= %.0f ms). "queued" counts gaps '
              'over target that end in a read holding several VEL lines: those lines '
              'waited in the pty for the reader of this benchmark, so that gap is at least '
              'partly the rig being late, not the driver:'
              % (WATCHDOG_MS, GAP_TARGET_MS), '']
    lines += table(['input Hz', 'gaps', 'p99 ms', 'p99.9 ms', 'max ms', 'queued'], gap_rows)
    misses = []
    for r in results:
        if not r['beyond_p99'] <= LATENCY_TARGET_MS:
            misses.append(
                'cmd_vel-to-wire p99 at %g Hz input is %s ms, %s ms beyond the pacing wait '
                '(target <= %.1f ms; p50 %s ms; %d of %d served commands over %.0f ms beyond '
                'pacing; naive design p99 %s ms, wire floor %s ms).'
                % (r['rate'], fmt(r['p99']), fmt(r['beyond_p99']), LATENCY_TARGET_MS,
                   fmt(r['p50']), r['over'], r['served'], LATENCY_TARGET_MS,
                   fmt(r['naive_p99']), fmt(r['floor'])))
    return {'title': 'Command latency (cmd_vel to wire)', 'lines': lines, 'misses': misses,
            'results': results}


def run_keepalive(workdir, seconds=60.0, rate=KEEPALIVE_INPUT_HZ):
    """Measure VEL gaps on the wire with commands at rate, idle and with one core busy."""
    rows, misses = [], []
    realtime_rig = False
    cases = (('idle machine', 0), ('one core busy (one busy-loop process)', 1),
             ('cores oversubscribed (%d busy-loop processes on %d cores)'
              % (OVERSUBSCRIBED_BUSY, os.cpu_count() or 0), OVERSUBSCRIBED_BUSY))
    watch_policy = None
    for label, n_busy in cases:
        busy = [BusyCore() for _ in range(n_busy)]
        rigs = watch = None
        writer_gaps = []
        try:
            watch = StallWatch()
            watch_policy = watch.policy
            rigs = _Rigs(workdir, '/bench_keepalive', naive=False)
            realtime_rig = rigs.realtime_rig
            writer_gaps = _collect_writer_gaps(rigs.ros)
            t0, t1 = rigs.commander.run(rate, max(2, int(seconds * rate)))
            time.sleep(0.05)
            raw, queued, stops = _gaps_ms(rigs.driver_rig, t0, t1 + 0.001)
            gaps, _, _ = _gaps_ms(rigs.driver_rig, t0, t1 + 0.001, watch)
            frozen = [(a, b) for a, b in list(watch.stalls) if b > t0 and a < t1]
        finally:
            if rigs is not None:
                rigs.close()
            if watch is not None:
                watch.close()
            for loop in busy:
                loop.stop()
        raw_worst = max(raw) if raw else None
        worst = max(gaps) if gaps else None
        over_watchdog = sum(1 for g in raw if g >= WATCHDOG_MS)
        largest_freeze = max((b - a for a, b in frozen), default=0.0) * 1000.0
        rows.append([label, '%g' % rate, len(gaps), fmt(percentile(raw, 50)),
                     fmt(percentile(raw, 99)), fmt(percentile(raw, 99.9)), fmt(raw_worst),
                     '%d / %s' % (len(frozen), fmt(largest_freeze)), fmt(worst),
                     fmt(max(writer_gaps) if writer_gaps else None, 0), over_watchdog,
                     queued, stops])
        if worst is None or worst > GAP_TARGET_MS:
            misses.append('VEL keep-alive max gap (%s) is %s ms less machine stalls, %s ms '
                          'in all (target <= %.0f ms, watchdog %.0f ms; %d gaps reached the '
                          'watchdog).' % (label, fmt(worst), fmt(raw_worst), GAP_TARGET_MS,
                                          WATCHDOG_MS, over_watchdog))
    lines = ['Gaps between consecutive VEL lines read on the pty master while /cmd_vel '
             'flows at %g Hz, i.e. slower than the 10 Hz keep-alive of the driver, so the '
             'keep-alive of its writer thread carries the link (%.0f s per case). Target: '
             'max <= %.0f ms; the firmware watchdog fires at %.0f ms. The pty reader of this '
             'benchmark runs at %s in its own process (in this one it would share the GIL '
             'with ROS threads, and one preempted while holding it would make it late). '
             'A gap that spans a deadman STOP is not a keep-alive gap (cmd_vel itself came '
             'more than cmd_vel_timeout late: the publisher in this process starved); '
             'those are left '
             'out and the STOPs counted. "writer max" is '
             "the driver's own largest gap between the starts of its VEL writes (its "
             '/diagnostics "VEL max gap"), so a wire gap well above it is the pty or this '
             'reader being late, not the driver. "machine stalls" are the times when '
             "every CPU's detector process (one pinned to each CPU at %s, above every "
             'thread of the driver and the rig, `harness/stall_watch.py`) was more than '
             '5 ms late at once: the whole machine froze (on the VM these figures come '
             'from, for 25-130 ms about every 120 s, with no steal time recorded), and no '
             'thread inside it could run meanwhile. "max less stalls" is the largest gap '
             'less the frozen time inside it; the target applies to it, and "max ms" is '
             'the gap as read.'
             % (rate, seconds, GAP_TARGET_MS, WATCHDOG_MS,
                'SCHED_FIFO 20' if realtime_rig else 'normal priority (SCHED_FIFO not granted)',
                watch_policy or 'SCHED_FIFO 30'),
             '']
    lines += table(['machine', 'input Hz', 'gaps', 'p50 ms', 'p99 ms', 'p99.9 ms', 'max ms',
                    'machine stalls (n / max ms)', 'max less stalls ms', 'writer max ms',
                    '>= watchdog', 'queued', 'deadman STOPs'], rows)
    return {'title': 'VEL keep-alive', 'lines': lines, 'misses': misses}

"""Odometry accuracy on the simulated robot against its ground truth.

Two simulated robots, each with the real driver as a subprocess: one with
``odom_source:=odom`` (firmware ODOM lines), one with
``odom_source:=encoders`` (ENC ticks). Both get the same open-loop /cmd_vel
stream at 20 Hz, so they drive the same scenarios side by side: a 1 m square
(drive and turn in place), a strafe square (no rotation), a 2 m diameter
circle while rotating, and a random walk. Before each scenario the robot
rests, the driver's pose is reset (service ``reset_odometry``) and the true
pose is taken from the simulator; errors are in that start frame.

Beside each, the limit of the ODOM source: the true motion of every 50 ms
period (from the 100 Hz truth log: the constant twist that moves the true
start pose to the true end pose), rounded to integer mm/s and mrad/s as the
firmware rounds, integrated and compared with the truth. It is the error of
the ODOM wire format alone.

Run alone: ``python -m harness.bench odometry``.
"""

import bisect
import collections
import json
import math
import random
import threading
import time

from harness.cmd_vel import Teleop
from harness.processes import realtime_simulator, start_driver
from harness.ros_client import RosClient
from harness.simulator import SimulatedRobot
from harness.stats import table
from harness.waiting import poll_until, wait_for
from ros2_mecbot import protocol as proto
from ros2_mecbot.arbiter import Owner
from ros2_mecbot.clock_sync import line_time_s
from ros2_mecbot.odometry import (enc_line_bytes, integrate_displacement, integrate_twist,
                                  normalize_angle, odom_line_bytes, Pose2D)
from ros2_mecbot.protocol import KINEMATIC_K_M, mecanum_forward, ODOM_PERIOD_S, TICKS_PER_METER

ODOM_ERROR_TARGET_PCT = 1.0
COMMAND_HZ = 20.0
SOURCES = ('odom', 'encoders')
_WALL_MINUS_MONOTONIC = time.time() - time.monotonic()
# An /odom message is compared with the true poses from TIME_LATE_S before its stamp
# to TIME_EARLY_S after it: a pose that the driver publishes late (it read the lines
# late, or its fill timer re-sent a held pose) is late, not wrong.
TIME_LATE_S = 0.5
TIME_EARLY_S = 0.1


# ---- scenarios: t -> body twist (vx, vy m/s, wz rad/s), open loop -------------------

def _segments_fn(segments):
    """Return (f, duration) for a list of (seconds, (vx, vy, wz)) pieces."""
    ends, t = [], 0.0
    for seconds, _ in segments:
        t += seconds
        ends.append(t)

    def f(now):
        i = bisect.bisect_right(ends, now)
        return segments[i][1] if i < len(segments) else (0.0, 0.0, 0.0)
    return f, t


def square(scale=1.0, speed=0.25, turn_rate=1.0):
    """Drive 1 m (x scale), stop, turn 90 deg in place, stop; four times."""
    pieces = []
    for _ in range(4):
        pieces += [(scale / speed, (speed, 0.0, 0.0)), (0.5, (0.0, 0.0, 0.0)),
                   (math.pi / 2 / turn_rate, (0.0, 0.0, turn_rate)), (0.5, (0.0, 0.0, 0.0))]
    return _segments_fn(pieces)


def strafe_square(scale=1.0, speed=0.25):
    """Forward, left, back, right 1 m each (x scale), heading kept."""
    pieces = []
    for vx, vy in ((1, 0), (0, 1), (-1, 0), (0, -1)):
        pieces += [(scale / speed, (vx * speed, vy * speed, 0.0)), (0.5, (0.0, 0.0, 0.0))]
    return _segments_fn(pieces)


def circle(scale=1.0, diameter=2.0, speed=0.25, spin=0.3):
    """Translate around a circle of the given diameter while rotating at spin rad/s."""
    radius = diameter / 2.0
    duration = 2 * math.pi * radius / speed * scale

    def f(now):
        if now >= duration:
            return (0.0, 0.0, 0.0)
        track = speed * now / radius   # world direction of travel
        heading = spin * now           # commanded body heading (open loop)
        return (speed * math.cos(track - heading), speed * math.sin(track - heading), spin)
    return f, duration


def random_walk(seconds=60.0, seed=7, hold=1.5):
    """Piecewise-constant random twists, a new one every hold s (seeded)."""
    rng = random.Random(seed)
    pieces = []
    t = 0.0
    while t < seconds:
        step = min(hold, seconds - t)
        pieces.append((step, (rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25),
                              rng.uniform(-1.0, 1.0))))
        t += step
    return _segments_fn(pieces)


def scenarios(scale=1.0, walk_s=60.0):
    """Return [(name, nominal description, (f, duration))]."""
    return [('square 1 m', 'drive 1 m, turn 90 deg in place, x4', square(scale)),
            ('strafe square 1 m', 'fwd, left, back, right 1 m, no rotation',
             strafe_square(scale)),
            ('circle 2 m while rotating', 'diameter 2 m at 0.25 m/s, spinning 0.3 rad/s',
             circle(scale)),
            ('random walk %.0f s' % walk_s, 'new random twist every 1.5 s',
             random_walk(walk_s))]


# ---- pose arithmetic -----------------------------------------------------------

def relative(origin, pose):
    """Return pose expressed in the frame of origin (both Pose2D)."""
    dx, dy = pose.x - origin.x, pose.y - origin.y
    c, s = math.cos(origin.theta), math.sin(origin.theta)
    return Pose2D(c * dx + s * dy, -s * dx + c * dy, normalize_angle(pose.theta - origin.theta))


def twist_between(a, b, dt):
    """Return the constant body twist that moves pose a to pose b in dt (SE(2) log)."""
    rel = relative(a, b)
    dth = rel.theta
    if abs(dth) < 1e-9:
        s, c = 1.0, dth / 2.0
    else:
        s, c = math.sin(dth) / dth, (1.0 - math.cos(dth)) / dth
    det = s * s + c * c
    ux = (s * rel.x + c * rel.y) / det
    uy = (-c * rel.x + s * rel.y) / det
    return ux / dt, uy / dt, dth / dt


def round_half_away(value):
    """Round to an int, halves away from zero (the firmware's ODOM rounding)."""
    return int(math.copysign(math.floor(abs(value) + 0.5), value))


def _pose_of(record):
    return Pose2D(record['x'], record['y'], record['theta'])


class TruthTrack:
    """The truth log of one simulator in a window of sim time, with interpolation."""

    def __init__(self, records):
        self.records = records
        self.times = [r['t'] for r in records]

    def at(self, t):
        i = bisect.bisect_left(self.times, t)
        if i <= 0:
            return _pose_of(self.records[0])
        if i >= len(self.records):
            return _pose_of(self.records[-1])
        a, b = self.records[i - 1], self.records[i]
        f = (t - a['t']) / (b['t'] - a['t']) if b['t'] > a['t'] else 0.0
        dth = normalize_angle(b['theta'] - a['theta'])
        return Pose2D(a['x'] + f * (b['x'] - a['x']), a['y'] + f * (b['y'] - a['y']),
                      normalize_angle(a['theta'] + f * dth))

    def window(self, t0, t1):
        return [r for r in self.records if t0 <= r['t'] <= t1]


def path_length(records):
    """Return the distance travelled along the truth records (m)."""
    return sum(math.hypot(b['x'] - a['x'], b['y'] - a['y'])
               for a, b in zip(records, records[1:]))


def rounding_limit(records, period_s=0.05):
    """Integrate the true 50 ms motion rounded to firmware units; return the error track.

    Returns [(pose error m, heading error rad)] at each period end.
    """
    if len(records) < 2:
        return []
    step = max(1, int(round(period_s / (records[1]['t'] - records[0]['t']))))
    marks = records[::step]
    origin = _pose_of(marks[0])
    pose = Pose2D()
    errors = []
    for a, b in zip(marks, marks[1:]):
        vx, vy, wz = twist_between(_pose_of(a), _pose_of(b), b['t'] - a['t'])
        wire = (round_half_away(vx * 1000.0), round_half_away(vy * 1000.0),
                round_half_away(wz * 1000.0))
        pose = integrate_twist(pose, wire[0] / 1000.0, wire[1] / 1000.0, wire[2] / 1000.0,
                               period_s)
        true = relative(origin, _pose_of(b))
        errors.append((math.hypot(pose.x - true.x, pose.y - true.y),
                       abs(normalize_angle(pose.theta - true.theta))))
    return errors


# ---- the run -----------------------------------------------------------------------

class _Robot:
    """One simulator, its driver (one odometry source), its clock map and odom samples."""

    def __init__(self, workdir, source, ros):
        from nav_msgs.msg import Odometry
        self.source = source
        self.ns = '/bench_odom_%s' % source
        self.sim = SimulatedRobot(workdir=workdir / ('sim-odom-%s' % source), speed=1.0)
        self.sim.start()
        self.driver = start_driver(self.sim.link, namespace=self.ns,
                                   params=[('odom_source', source)],
                                   log_path=str(workdir / ('driver-odom-%s.log' % source)))
        self.samples = []  # (driver stamp as monotonic, Pose2D, our receipt monotonic)
        self.clock = []    # (monotonic, sim t)
        ros.node.create_subscription(Odometry, self.ns + '/odom', self._on_odom, 50)

    def _on_odom(self, msg):
        # Timed by the driver's stamp (taken when it published), not by our receipt:
        # that leaves this process's own delivery delays out of the comparison.
        p = msg.pose.pose
        theta = 2.0 * math.atan2(p.orientation.z, p.orientation.w)
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        now = time.monotonic()
        self.samples.append((stamp - _WALL_MINUS_MONOTONIC, Pose2D(
            p.position.x, p.position.y, normalize_angle(theta)), now))

    def sample_clock(self):
        before = time.monotonic()
        t = self.sim.truth()['t']
        after = time.monotonic()
        if after - before < 0.005 or not self.clock:  # a slow round trip is a poor mark
            self.clock.append(((before + after) / 2.0, t))

    def to_sim(self, wall):
        """Map a monotonic time to sim time (piecewise linear through the clock samples)."""
        walls = [w for w, _ in self.clock]
        i = min(max(bisect.bisect_left(walls, wall), 1), len(walls) - 1)
        (w0, s0), (w1, s1) = self.clock[i - 1], self.clock[i]
        rate = (s1 - s0) / (w1 - w0) if w1 > w0 else 1.0
        return s0 + (wall - w0) * rate

    def dump(self, path):
        """Write the raw odom samples and clock map as JSON (for checking the analysis)."""
        with open(path, 'w') as f:
            json.dump({'samples': [(w, p.x, p.y, p.theta, r) for w, p, r in self.samples],
                       'clock': self.clock, 'truth': self.sim.truth_log()}, f)

    def close(self):
        self.driver.stop()
        self.sim.cleanup()


def _evaluate(robot, start_wall, end_wall):
    track = TruthTrack(robot.sim.truth_log())
    s0, s1 = robot.to_sim(start_wall), robot.to_sim(end_wall)
    origin = track.at(s0)
    window = track.window(s0, s1)
    distance = path_length(window)
    samples = [(w, p) for w, p, _ in robot.samples if start_wall < w <= end_wall]
    pos_err, head_err, strict_err = [], [], []
    steps = int(round(TIME_LATE_S / 0.01))
    offsets = [0.01 * k for k in range(-steps, int(round(TIME_EARLY_S / 0.01)) + 1)]
    for w, pose in samples:
        s = robot.to_sim(w)
        trues = [relative(origin, track.at(s + off)) for off in offsets]
        errors = [math.hypot(pose.x - t.x, pose.y - t.y) for t in trues]
        strict_err.append(errors[steps])
        pos_err.append(min(errors))
        head_err.append(min(abs(normalize_angle(pose.theta - t.theta)) for t in trues))
    limit = rounding_limit(window)
    result = {'distance': distance, 'samples': len(samples)}
    if samples:
        true_end = relative(origin, track.at(s1))
        last = samples[-1][1]
        result.update(final=math.hypot(last.x - true_end.x, last.y - true_end.y),
                      final_heading=abs(normalize_angle(last.theta - true_end.theta)),
                      max=max(pos_err), max_heading=max(head_err), strict=max(strict_err))
    if limit:
        result.update(limit_final=limit[-1][0], limit_final_heading=limit[-1][1],
                      limit_max=max(e for e, _ in limit),
                      limit_max_heading=max(h for _, h in limit))
    return result


def run_odometry(workdir, scale=1.0, walk_s=60.0, settle=1.0, quick=False):
    """Drive every scenario on two simulated robots (one per source); return a section.

    Then the issue-13 scenarios (stops, a move, calibration, TMOTOR, a reset, a
    reconnect) for each source. quick: the strafe square and the walk, then only a short
    deadman stop.
    """
    from std_srvs.srv import Trigger

    ros = RosClient('bench_odometry')
    robots = []
    teleop = None
    results = []
    try:
        for source in SOURCES:
            robots.append(_Robot(workdir, source, ros))

        def sample_clocks(tick):
            if tick % 4 == 0:
                for robot in robots:
                    robot.sample_clock()
        # Both robots get the same open-loop command at the same moment.
        teleop = Teleop(ros, topic=[r.ns + '/cmd_vel' for r in robots], rate=COMMAND_HZ,
                        on_tick=sample_clocks)
        wait_for(lambda: teleop.subscribers() >= 1, 30.0, 'both drivers')
        teleop.start()
        wait_for(lambda: all(r.samples for r in robots), 30.0, 'odom from both drivers')
        chosen = scenarios(scale, walk_s)
        if quick:  # the machinery: the strafe square and the walk (every loop is the same)
            chosen = chosen[1::2]
        for name, description, (f, duration) in chosen:
            teleop.command(0.0, 0.0, 0.0)
            time.sleep(settle)
            for robot in robots:
                if ros.call(Trigger, robot.ns + '/reset_odometry') is None:
                    raise RuntimeError('reset_odometry of %s did not answer' % robot.ns)
            time.sleep(0.2)
            start = time.monotonic()
            teleop.follow(f)
            time.sleep(duration + settle + 0.5)  # the scenario, then rest
            end = time.monotonic()
            for robot in robots:
                robot.sample_clock()
            for robot in robots:
                results.append((name, description, robot.source,
                                _evaluate(robot, start, end)))
    finally:
        if teleop is not None:
            teleop.stop()
        for robot in robots:
            try:
                robot.dump(workdir / ('odometry-%s.json' % robot.source))
            except OSError:
                pass
            robot.close()
        ros.close()
    section = _section(results, scale, walk_s)
    stop_lines, stop_results = run_stop_scenarios(workdir, quick=quick)
    section['lines'] += [''] + stop_lines
    section['misses'] += _stop_misses(stop_results)
    return section


def _stop_misses(results):
    misses = []
    for r in results:
        bound = 0.0015 + 0.0005 * r['path'] + r['lost']
        if r['final_wheel'] > bound:
            misses.append('%s (%s): final %.2f mm off the wheel reference (target %.2f mm)'
                          % (r['name'], r['source'], r['final_wheel'] * 1e3, bound * 1e3))
        if r['sim_wander'] > 0.005 or r['read_late'] > READ_LATE_LIMIT_S:
            continue  # a clock strayed or the reads were late: stamps not judged (see table)
        if r.get('strict_drive', 0.0) > 0.005:
            misses.append('%s (%s): error at the stamp %.2f mm at 0.3 m/s (target 5 mm)'
                          % (r['name'], r['source'], r['strict_drive'] * 1e3))
        if r.get('twist_zero_after', -1.0) > 0.1:
            misses.append('%s (%s): /odom twist not zero until %.3f s after the true rest '
                          '(target 0.1 s)' % (r['name'], r['source'], r['twist_zero_after']))
    return misses


def _pct(err, distance):
    return '%.2f' % (100.0 * err / distance) if distance > 0 else '-'


def _mm(value):
    return '%.1f' % (value * 1000.0) if value is not None else '-'


def _deg(value):
    return '%.2f' % math.degrees(value) if value is not None else '-'


def _section(results, scale, walk_s):
    rows, misses = [], []
    for name, description, source, r in results:
        d = r['distance']
        rows.append([name, 'driver, odom_source=%s' % source, '%.3f' % d, r['samples'],
                     _mm(r.get('final')), _pct(r.get('final', 0.0), d), _mm(r.get('max')),
                     _pct(r.get('max', 0.0), d), _mm(r.get('strict')),
                     _deg(r.get('final_heading')), _deg(r.get('max_heading'))])
        if source == SOURCES[0]:
            rows.append([name, 'limit: true motion rounded to ODOM units', '%.3f' % d, '-',
                         _mm(r.get('limit_final')), _pct(r.get('limit_final', 0.0), d),
                         _mm(r.get('limit_max')), _pct(r.get('limit_max', 0.0), d), '-',
                         _deg(r.get('limit_final_heading')),
                         _deg(r.get('limit_max_heading'))])
        if name.startswith('square') and d > 0 and 'max' in r:
            worst = max(r['final'], r['max'])
            if 100.0 * worst / d > ODOM_ERROR_TARGET_PCT:
                misses.append('Odometry on the 1 m square, %s source: max position error '
                              '%.1f mm = %.2f %% of %.2f m (target <= %.0f %%); the '
                              'rounding limit alone is %s mm.'
                              % (source, worst * 1000.0, 100.0 * worst / d, d,
                                 ODOM_ERROR_TARGET_PCT, _mm(r.get('limit_max'))))
    lines = ['Two simulated robots (`mecbot-sim --speed 1`, real firmware), each with the '
             'real driver as a subprocess, one per `odom_source`, driven side by side by '
             'the same open-loop /cmd_vel at 20 Hz (scale %.2f, random walk %.0f s). '
             'Errors are against the ground truth of the simulator in the pose at the start '
             'of each scenario (the pose of the driver is reset there). "max" is over every '
             '/odom message, each compared with the nearest true pose from %.0f ms before '
             'to %.0f ms after its header stamp (mapped to sim time), because on a loaded '
             'host the driver reads lines late and in bursts (and its fill timer re-sends '
             'the held pose meanwhile); "max strict" compares at the stamp itself and so '
             'also contains those delays. "final" is after the robot rests. '
             'Distance is the true path length. The limit '
             'row integrates the true motion of each 50 ms period rounded to integer '
             'mm/s and mrad/s like the ODOM of the firmware.'
             % (scale, walk_s, TIME_LATE_S * 1000.0, TIME_EARLY_S * 1000.0), '']
    lines += table(['scenario', 'source', 'path m', 'odom msgs', 'final mm', 'final %',
                    'max mm', 'max %', 'max strict mm', 'final heading deg',
                    'max heading deg'], rows)
    return {'title': 'Odometry accuracy against ground truth', 'lines': lines,
            'misses': misses, 'results': results}


# ---- issue 13: every motion accounted for, stamped when it happened --------------------
#
# Stops, moves, calibration, TMOTOR, a reconnect and a firmware reset, each on an
# in-process driver (so the scenario can send a move or TMOTOR through its arbiter and
# see the lines it read). The simulator's truth is physics, not the kinematics of its
# counts, so two references come from its truth log: the *wheel reference* (the true
# wheel travel through the ideal kinematics: what perfect wheel odometry gives) and the
# true pose; their distance is the *slip* of the run, which no wheel odometry can see.

STOP_SCENARIO_SPEED = 0.3
# Rest: every true wheel slower than one tick per 50 ms telemetry period.
REST_WHEEL_TICKS_S = 1.0 / ODOM_PERIOD_S
# One tick per period, the smallest motion a 50 ms sample shows (1.16 mm/s, 1.45 mrad/s).
ONE_TICK_SPEED = 1.0 / TICKS_PER_METER / ODOM_PERIOD_S
ONE_TICK_RATE = ONE_TICK_SPEED / (4 * KINEMATIC_K_M)
# After the rest, how long the newest /odom may take to show it: the firmware sends ENC
# until the first telemetry tick at rest (protocol.md 9.3), so a period, plus two.
SETTLE_S = 3 * ODOM_PERIOD_S + 0.15
# The driver stamps a sample at the firmware's t_us on the lower envelope of its clock
# filter: late by how late the quickest line in the filter's window was read (msg_docs/
# odometry.md 4). A driver whose reader ran late on every line (a loaded process, or a
# fresh epoch with one or two lines) stamps that late. The stamps are judged only while
# that floor stays within this (1.5 mm at 0.3 m/s), like the simulator's wander.
READ_LATE_LIMIT_S = 0.005
# How long a scenario's start waits for such a line: five 1 Hz idle ENCs.
QUICK_READ_WAIT_S = 5.0


class SimClock:
    """Samples (monotonic, sim time) by control-socket round trips every 50 ms.

    A sample errs by at most half its round trip; only round trips under
    QUICK_S are used (<= 1.5 ms, 0.45 mm at 0.3 m/s), the quickest ten if none.
    """

    QUICK_S = 0.003

    def __init__(self, sim):
        self.sim = sim
        self.samples = []  # (monotonic, sim t, round trip)
        self._cache_n, self._cache = -1, None  # quick samples of the first _cache_n
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.wait(0.05):
            try:
                before = time.monotonic()
                t = self.sim.truth()['t']
                after = time.monotonic()
            except Exception:  # the simulator is going away
                return
            self.samples.append(((before + after) / 2.0, t, after - before))

    def close(self):
        self._stop.set()
        self._thread.join(2.0)

    def _quick_samples(self):
        """Return ([(monotonic, sim t)] of the quick samples, their monotonic times), cached."""
        n = len(self.samples)
        if self._cache_n != n:
            samples = self.samples[:n]
            good = [(m, t) for m, t, rtt in samples if rtt < self.QUICK_S]
            if len(good) < 2:
                good = sorted((m, t) for m, t, _ in sorted(samples, key=lambda s: s[2])[:10])
            self._cache = (good, [m for m, _ in good])
            self._cache_n = n
        return self._cache

    def wander(self, t0, t1):
        """Return how far the simulator's clock wandered against ours in sim [t0, t1] (s).

        A simulator on a loaded host falls behind and catches up (up to 250 ms); the
        firmware's clock then is not a steady clock, and no stamp can be judged finer
        than this. max - min of (sim - monotonic) over the quick samples. A stall
        that was caught up between two of them leaves no trace here (round trips
        during it are slow, so left out): TruthReference.behind has it.
        """
        lags = [t - m for m, t, rtt in self.samples if rtt < self.QUICK_S and t0 <= t <= t1]
        return max(lags) - min(lags) if len(lags) >= 2 else math.inf

    def to_sim(self, monotonic_s):
        """Map a monotonic time to sim time (linear between the nearest quick samples)."""
        good, times = self._quick_samples()
        i = min(max(bisect.bisect_left(times, monotonic_s), 1), len(good) - 1)
        (m0, t0), (m1, t1) = good[i - 1], good[i]
        rate = (t1 - t0) / (m1 - m0) if m1 > m0 else 1.0
        return t0 + (monotonic_s - m0) * rate


def distance(a, b):
    """Return the planar distance of two poses (m)."""
    return math.hypot(a.x - b.x, a.y - b.y)


class TruthReference:
    """The truth log from t0 on: true poses and the wheel reference, both in t0's frame."""

    def __init__(self, records, t0):
        records = [r for r in records if r['t'] >= t0 - 0.011]
        self.records = records
        self.times = [r['t'] for r in records]
        origin = _pose_of(records[0])
        self.true = [relative(origin, _pose_of(r)) for r in records]
        self.wheel = [Pose2D()]
        for a, b in zip(records, records[1:]):
            travel = [(tb - ta) / TICKS_PER_METER
                      for ta, tb in zip(a['wheel_ticks'], b['wheel_ticks'])]
            self.wheel.append(integrate_displacement(
                self.wheel[-1], *mecanum_forward(*travel, k=KINEMATIC_K_M)))

    def _at(self, track, t):
        i = bisect.bisect_left(self.times, t)
        if i <= 0:
            return track[0]
        if i >= len(self.times):
            return track[-1]
        ta, tb = self.times[i - 1], self.times[i]
        f = (t - ta) / (tb - ta) if tb > ta else 0.0
        a, b = track[i - 1], track[i]
        return Pose2D(a.x + f * (b.x - a.x), a.y + f * (b.y - a.y),
                      normalize_angle(a.theta + f * normalize_angle(b.theta - a.theta)))

    def true_at(self, t):
        return self._at(self.true, t)

    def wheel_at(self, t):
        return self._at(self.wheel, t)

    def ticks_at(self, t, wheel):
        i = min(max(bisect.bisect_left(self.times, t), 1), len(self.times) - 1)
        a, b = self.records[i - 1], self.records[i]
        f = (t - a['t']) / (b['t'] - a['t']) if b['t'] > a['t'] else 0.0
        return a['wheel_ticks'][wheel] + f * (b['wheel_ticks'][wheel] - a['wheel_ticks'][wheel])

    def behind(self, t1=None):
        """Return the most the simulator fell behind its real-time pace up to t1 (s).

        From its own pacing (the truth's ``behind_s``): a stall it caught up shows
        here even when no control round trip saw it.
        """
        return max((r.get('behind_s', 0.0) for r in self.records
                    if t1 is None or r['t'] <= t1), default=0.0)

    def path(self, t1=None):
        poses = [p for p, t in zip(self.true, self.times) if t1 is None or t <= t1]
        return sum(distance(a, b) for a, b in zip(poses, poses[1:]))

    def rest_time(self, after):
        """Return the sim time from which every wheel stays slower than a tick per period."""
        rest = None
        for r in self.records:
            if r['t'] < after:
                continue
            if all(abs(w) < REST_WHEEL_TICKS_S for w in r['wheel_rate']):
                rest = r['t'] if rest is None else rest
            else:
                rest = None
        return rest

    def zeroed_at(self, t_enc, counts):
        """Return when the firmware zeroed the counts that an ENC at sim time t_enc shows."""
        wheel = max(range(4), key=lambda w: abs(counts[w]))
        goal = self.ticks_at(t_enc, wheel) - counts[wheel]
        for ra, rb in zip(self.records, self.records[1:]):
            if ra['t'] > t_enc:
                break
            lo, hi = sorted((ra['wheel_ticks'][wheel], rb['wheel_ticks'][wheel]))
            if lo <= goal <= hi and hi > lo:
                return ra['t'] + (rb['t'] - ra['t']) * abs(goal - ra['wheel_ticks'][wheel]) \
                    / (hi - lo)
        return t_enc


class StopRig:
    """A simulated robot, an in-process driver on it, its /odom and the lines it read."""

    _count = 0

    def __init__(self, workdir, odom_source='odom', reset_on_open=True):
        """Start a real-time simulator and the driver on it.

        Real time: the driver expects a firmware clock within 20 % of the host's
        (its clock filter's max_drift), as a real board's is.
        """
        from nav_msgs.msg import Odometry
        from rclpy.parameter import Parameter
        from ros2_mecbot.driver_node import MecbotDriver
        self.source = odom_source
        StopRig._count += 1  # a namespace of its own: several rigs may run in one domain
        self.ns = '/odometry_stops_%d' % StopRig._count
        self.sim = SimulatedRobot(workdir=workdir, speed=1.0, reset_on_open=reset_on_open)
        self.sim.start()
        realtime_simulator(self.sim)  # keeps real time on a loaded host, where granted
        self.ros = RosClient('odometry_stops_%s' % odom_source)
        self.clock = SimClock(self.sim)
        self.driver = MecbotDriver(context=self.ros.context, namespace=self.ns,
                                   parameter_overrides=[
                                       Parameter('port', value=self.sim.link),
                                       Parameter('odom_source', value=odom_source)])
        self.ros.add_node(self.driver)
        self.events = []  # (event, read monotonic) as the driver's odometry got them
        self.poses = []   # (event, the driver's pose once it took that event)
        feed = self.driver._feed_odometry

        def spy(event, stamp):
            self.events.append((event, stamp.monotonic))
            feed(event, stamp)
            self.poses.append((event, self.driver._odometry.pose))
        self.driver._feed_odometry = spy
        self.odom = self.ros.collect(Odometry, self.ns + '/odom', qos=200)
        self.teleop = Teleop(self.ros, self.ns + '/cmd_vel', rate=COMMAND_HZ)
        wait_for(lambda: self.driver.link_state == 'connected', 10.0, 'driver connected')
        wait_for(lambda: len(self.odom) > 2, 5.0, 'odom flowing')

    def read_delays(self):
        """Return [(sim time the firmware read the counts, how late the driver read that ENC)].

        Late: from the line's last byte leaving the firmware (the counts' t_us plus
        the wire time of the ENC and of an ODOM sent before it in that tick) to the
        driver's read, on the simulator's clock. This is the delay the driver's clock
        filter sees in each sample. Only the current boot (from the last READY read).
        """
        boot = self.sim.stats()['mcu']['last_reset_at_s']
        events = list(self.events)
        first = 1 + max((i for i, (e, _) in enumerate(events) if isinstance(e, proto.Ready)),
                        default=-1)
        delays, odom_bytes = [], 0
        for event, read in events[first:]:
            if isinstance(event, proto.Odom):
                odom_bytes = odom_line_bytes(event)
            elif isinstance(event, proto.Enc):
                fw = boot + event.t_us * 1e-6
                wire = line_time_s(enc_line_bytes(event) + odom_bytes)
                delays.append((fw, self.clock.to_sim(read) - wire - fw))
                odom_bytes = 0
        return delays

    def read_late(self, t0, t1):
        """Return how late the stamps of sim [t0, t1] may be from the reads alone (s).

        For each ENC there, the quickest read in the filter's window up to it (the
        floor its stamp rests on); the largest of those. inf: no ENC there.
        """
        window = self.driver._odometry.clock.window_s
        floors, quickest = [], collections.deque()  # (fw, delay), delays increasing
        for fw, delay in self.read_delays():  # in firmware-time order
            while quickest and quickest[-1][1] >= delay:
                quickest.pop()
            quickest.append((fw, delay))
            while quickest[0][0] < fw - window:
                quickest.popleft()
            if t0 <= fw <= t1:
                floors.append(quickest[0][1])
        return max(floors, default=math.inf)

    def _quick_read_lately(self):
        now = self.sim.truth()['t']
        window = self.driver._odometry.clock.window_s
        return any(d <= READ_LATE_LIMIT_S for f, d in self.read_delays() if f >= now - window)

    def close(self):
        self.teleop.stop()
        self.driver.shutdown()
        self.clock.close()
        self.ros.close()
        self.sim.cleanup()

    def call(self, name):
        from std_srvs.srv import Trigger
        return self.ros.call(Trigger, self.ns + '/' + name, timeout=90.0)

    def wait_rest(self, timeout=10.0):
        wait_for(lambda: all(abs(w) < REST_WHEEL_TICKS_S for w in self.sim.truth()['wheel_rate']),
                 timeout, 'wheels at rest (truth)')

    def start(self):
        """Reset the driver's pose at rest; return the sim time the scenario starts.

        First, up to QUICK_READ_WAIT_S for a line the driver read promptly: a fresh
        rig has read one or two idle ENCs (1 Hz), and the first stamps rest on them.
        Without one the scenario runs; its stamps are then reported, not judged.
        """
        self.wait_rest()
        poll_until(self._quick_read_lately, QUICK_READ_WAIT_S, interval=0.1)
        reply = self.call('reset_odometry')
        if reply is None or not reply.success:
            raise RuntimeError('reset_odometry failed')
        time.sleep(0.1)
        return self.sim.truth()['t']

    def clock_figures(self):
        """Return how well both clocks were known (for a figure that looks off)."""
        fw = self.driver._odometry.clock
        rtts = sorted(rtt for _, _, rtt in self.clock.samples)
        return {'driver clock drift ppm': round(fw.drift * 1e6, 1), 'driver clock steps': fw.steps,
                'driver clock restarts': fw.restarts,
                'control round trips': len(rtts),
                'quick round trips': sum(1 for r in rtts if r < SimClock.QUICK_S),
                'round trip p90 ms': round(rtts[int(0.9 * len(rtts))] * 1e3, 2) if rtts else None,
                'sim speed': self.sim.stats().get('speed_achieved')}

    def messages(self, t0):
        """Return [(sim time of the stamp, Pose2D, (vx, vy, wz))] of /odom stamped after t0."""
        out = []
        for _, msg in list(self.odom):
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            t = self.clock.to_sim(stamp - _WALL_MINUS_MONOTONIC)
            if t >= t0:
                p, q, v = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
                out.append((t, Pose2D(p.x, p.y, 2.0 * math.atan2(q.z, q.w)),
                            (v.linear.x, v.linear.y, v.angular.z)))
        return out

    @staticmethod
    def _at_the_stamp(truth, messages, stopped_after):
        """Return the largest |/odom - wheel ref| at the stamps, and a line on that /odom."""
        errors = [(distance(p, truth.wheel_at(t)), t, twist) for t, p, twist in messages]
        err, t_worst, twist = max(errors, key=lambda e: e[0])
        near = ', '.join('%+.3f s %.2f mm' % (t - t_worst, e * 1e3)
                         for e, t, _ in errors if 0 < abs(t - t_worst) <= 0.1)
        return err, ('worst %.2f mm at %+.3f s (sim) from the stop, twist (%.3f, %.3f, %.3f); '
                     'neighbours: %s' % (err * 1e3, t_worst - stopped_after, *twist,
                                         near or 'none'))

    def finish(self, name, t0, stopped_after, **extra):
        """Wait for rest and the settle time; return the scenario's figures (a dict)."""
        self.wait_rest()
        # In sim time: a loaded host slows the simulator down, and the 1 Hz ENC with it.
        settled = self.sim.truth()['t'] + SETTLE_S
        wait_for(lambda: self.sim.truth()['t'] >= settled, 30.0, 'the settle time (sim)',
                 interval=0.05)
        # The last /odom must come from the rest, not be one still on its way: wait
        # until the driver took a line the firmware sent after the settle time (on the
        # firmware's clock: ENC at 1 Hz at rest), then for an /odom received after that.
        boot = self.sim.stats()['mcu']['last_reset_at_s']
        wait_for(lambda: any(isinstance(e, proto.Enc) and boot + e.t_us * 1e-6 >= settled
                             for e, _ in self.poses[-8:]), 30.0,
                 'a line from after the settle time, taken by the driver', interval=0.02)
        n_odom = len(self.odom)
        wait_for(lambda: len(self.odom) > n_odom, 10.0, '/odom after that line')
        truth = TruthReference(self.sim.truth_log(), t0)
        messages = self.messages(t0)
        t_end, pose, _ = messages[-1]
        wheel, true = truth.wheel_at(t_end), truth.true_at(t_end)
        rest = truth.rest_time(stopped_after)
        strict_all, strict_worst = self._at_the_stamp(truth, messages, stopped_after)
        round_trip_wander = self.clock.wander(t0, truth.times[-1])
        read_late = self.read_late(t0, truth.times[-1])
        result = {'name': name, 'source': self.source, 'path': truth.path(),
                  'wheel_path': sum(distance(a, b) for a, b in zip(truth.wheel, truth.wheel[1:])),
                  'final_wheel': distance(pose, wheel), 'final_true': distance(pose, true),
                  'slip': distance(wheel, true), 'lost': 0.0, 'rest': rest,
                  'strict_all': strict_all,
                  'truth': truth, 'messages': messages, 'clock': self.clock_figures(),
                  'sim_wander': max(round_trip_wander, truth.behind()),
                  'read_late': read_late,
                  'strict_worst': '%s; wander: round trips %.1f ms, pacing %.1f ms; driver '
                                  'reads late by %.1f ms' % (
                                      strict_worst, round_trip_wander * 1e3,
                                      truth.behind() * 1e3, read_late * 1e3)}
        if rest is not None:
            late = [(t - rest, twist) for t, _, twist in messages if t >= rest - 1.0]
            moving = [dt for dt, (vx, vy, wz) in late
                      if math.hypot(vx, vy) > ONE_TICK_SPEED or abs(wz) > ONE_TICK_RATE]
            # How long after the true rest /odom still showed motion (<= 0: never).
            result['twist_zero_after'] = max(moving) if moving else -1.0
        result.update(extra)
        return result


def stop_deadman(rig, speed=STOP_SCENARIO_SPEED, drive_s=2.0):
    """Drive straight at speed, let the teleop die: the driver's deadman stops the robot."""
    t0 = rig.start()
    rig.teleop.start(speed)
    time.sleep(drive_s)
    t_last = rig.sim.truth()['t']
    rig.teleop.stop()
    result = rig.finish('deadman stop at %.1f m/s' % speed, t0, t_last)
    truth = result['truth']
    result['strict_drive'] = max([distance(p, truth.wheel_at(t)) for t, p, _ in
                                  result['messages'] if t0 + 0.7 <= t <= t_last],
                                 default=math.nan)
    return result


def stop_service_mid_strafe(rig, speed=0.2, drive_s=1.5):
    """Strafe left, call /stop while the teleop still publishes."""
    t0 = rig.start()
    rig.teleop.start(0.0, speed)
    time.sleep(drive_s)
    t_stop = rig.sim.truth()['t']
    reply = rig.call('stop')
    rig.teleop.stop()
    if reply is None or not reply.success:
        raise RuntimeError('/stop failed')
    return rig.finish('/stop mid-strafe at %.1f m/s' % speed, t0, t_stop)


def run_command(rig, line, wait_done=True, timeout=40.0, token=None):
    """Send a command through the driver's arbiter (or a token of it); wait for its DONE."""
    done = rig.driver.replies.expect(lambda e, _stop: isinstance(
        e, (proto.Done, proto.FirmwareError, proto.Busy)), timeout)
    (token or rig.driver.arbiter).submit(line)
    if wait_done and not isinstance(done.result(timeout), proto.Done):
        raise RuntimeError('%r did not end with DONE' % line)


def position_move(rig, ticks=8595, speed=150):
    """FWD,speed,ticks (8595 ticks: 500 mm): ENC only, then braking after DONE."""
    t0 = rig.start()
    run_command(rig, proto.move('FWD', speed, ticks))
    return rig.finish('position move FWD,%d,%d' % (speed, ticks), t0,
                      rig.sim.truth()['t'] - 0.5)


def move_preempting_velocity(rig, speed=STOP_SCENARIO_SPEED, drive_s=1.5, ticks=1719):
    """Drive at speed under VEL; a position move (LEFT) takes over without a stop.

    The firmware zeroes the counts for the move while the wheels turn fast: its
    ENC of the old counts right before ENC_RESET is what keeps that motion.
    """
    t0 = rig.start()
    rig.teleop.start(speed)
    time.sleep(drive_s)
    token = rig.driver.arbiter.acquire(Owner.MOVE, 'bench')  # as the move action does
    rig.teleop.stop()
    try:
        run_command(rig, proto.move('LEFT', 100, ticks), token=token)
    finally:
        token.release()
    return rig.finish('move preempting VEL at %.1f m/s' % speed, t0,
                      rig.sim.truth()['t'] - 0.5)


def tmotor_run(rig, pwm=150, seconds=2.0):
    """TMOTOR,FL,pwm: one wheel drives the robot (TEST lines instead of ENC), then STOP."""
    t0 = rig.start()
    rig.driver.arbiter.submit(proto.tmotor('FL', pwm))
    time.sleep(seconds)
    t_stop = rig.sim.truth()['t']
    rig.driver.arbiter.stop()
    return rig.finish('TMOTOR,FL,%d for %.0f s' % (pwm, seconds), t0, t_stop)


def whole_calibration(rig):
    """Run the calibrate service (~38 s, ~4 m out and back); figures at its farthest point too.

    The farthest point is judged on the firmware's own clock, which is the
    simulator's: the ENC line nearest it in firmware time (sim time = the MCU's
    last reset + t_us) and the driver's pose once it took that line, against the
    wheel reference at that time. No wall clock and no stamp mapping is involved,
    so a loaded host (or a simulator at another speed) cannot blur it.
    """
    t0 = rig.start()
    n_poses = len(rig.poses)
    reply = rig.call('calibrate')
    if reply is None or not reply.success:
        raise RuntimeError('calibration failed: %s' % (reply and reply.message))
    result = rig.finish('whole calibration', t0, rig.sim.truth()['t'] - 0.5)
    truth = result['truth']
    far = max(range(len(truth.true)), key=lambda i: math.hypot(truth.true[i].x,
                                                               truth.true[i].y))
    boot = rig.sim.stats()['mcu']['last_reset_at_s']
    encs = [(boot + e.t_us * 1e-6, pose) for e, pose in rig.poses[n_poses:]
            if isinstance(e, proto.Enc)]
    t_enc, pose = min(encs, key=lambda item: abs(item[0] - truth.times[far]))
    wheel, true = truth.wheel_at(t_enc), truth.true_at(t_enc)
    result.update(far_out=math.hypot(true.x, true.y), far_gap=t_enc - truth.times[far],
                  far_path=truth.path(t_enc), far_wheel=distance(pose, wheel),
                  far_true=distance(pose, true), far_slip=distance(wheel, true))
    return result


def firmware_reset_while_driving(rig, speed=STOP_SCENARIO_SPEED):
    """Power-cycle the MCU while driving; the teleop goes on, then dies (deadman)."""
    t0 = rig.start()
    boot = rig.sim.stats()['mcu']['last_reset_at_s']
    rig.teleop.start(speed)
    time.sleep(1.5)
    n_events = len(rig.events)
    rig.sim.control('reset')
    wait_for(lambda: any(isinstance(e, proto.Ready) for e, _ in rig.events[n_events:]),
             5.0, 'READY after the reset')
    time.sleep(1.0)
    t_last = rig.sim.truth()['t']
    rig.teleop.stop()
    result = rig.finish('firmware reset while driving at %.1f m/s' % speed, t0, t_last)
    # Never reported: from the last ENC before the reset to the boot's ENC_RESET (the
    # wheels turned on while the MCU was down and booting).
    start = max(0, n_events - 200)
    events = rig.events[start:]
    ready = next(i for i, (e, _) in enumerate(events)
                 if i >= n_events - start and isinstance(e, proto.Ready))
    last_enc = [e for e, _ in events[:ready] if isinstance(e, proto.Enc)][-1]
    first_enc = next(e for e, _ in events[ready:] if isinstance(e, proto.Enc))
    truth = result['truth']
    t_a = boot + last_enc.t_us * 1e-6
    t_b = truth.zeroed_at(rig.sim.stats()['mcu']['last_reset_at_s'] + first_enc.t_us * 1e-6,
                          first_enc.counts)
    result.update(lost=distance(truth.wheel_at(t_a), truth.wheel_at(t_b)), lost_s=t_b - t_a)
    return result


def reconnect_during_move(workdir, source, ticks=8595, speed=100, outage_s=1.0):
    """Unplug during a move on a board without auto-reset: the counts go on meanwhile."""
    rig = StopRig(workdir, source, reset_on_open=False)
    try:
        t0 = rig.start()
        rig.driver.arbiter.submit(proto.move('FWD', speed, ticks))
        time.sleep(1.0)
        rig.sim.control('unplug %g' % outage_s)
        wait_for(lambda: rig.driver.link_state != 'connected', 3.0, 'link lost')
        wait_for(lambda: rig.driver.link_state == 'connected', 10.0, 'reconnected')
        result = rig.finish('reconnect during a move (%.0f s unplugged)' % outage_s, t0,
                            rig.sim.truth()['t'] - 0.5)
        result['rebaselines'] = rig.driver._stats['rebaselines']
        return result
    finally:
        rig.close()


STOP_SCENARIOS = (stop_deadman, stop_service_mid_strafe, position_move,
                  move_preempting_velocity, tmotor_run, whole_calibration,
                  firmware_reset_while_driving)


def run_stop_scenarios(workdir, sources=SOURCES, quick=False):
    """Run the issue-13 scenarios for each source; return (table lines, results)."""
    results = []
    for source in sources[:1] if quick else sources:  # quick: the machinery, once
        rig = StopRig(workdir / ('stops-%s' % source), source)
        try:
            for scenario in STOP_SCENARIOS[:1] if quick else STOP_SCENARIOS:
                kwargs = {'drive_s': 0.6} if quick else {}
                results.append(scenario(rig, **kwargs))
        finally:
            rig.close()
        if not quick:
            results.append(reconnect_during_move(workdir / ('reconnect-%s' % source), source))
    rows = []
    for r in results:
        rows.append([r['name'], r['source'], '%.3f' % r['path'], _mm(r['final_wheel']),
                     _mm(r['final_true']), _mm(r['slip']), _mm(r['lost']),
                     '%.2f' % (1.5 + 0.05 * r['path']),
                     _mm(r['strict_drive']) if 'strict_drive' in r else '-',
                     _mm(r['strict_all']),
                     '%.3f' % r['twist_zero_after'] if 'twist_zero_after' in r else '-',
                     '%.1f' % (r['sim_wander'] * 1e3), '%.1f' % (r['read_late'] * 1e3)])
        if 'far_out' in r:
            rows.append(['  calibration at its farthest point (%.2f m out)' % r['far_out'],
                         r['source'], '%.3f' % r['far_path'], _mm(r['far_wheel']),
                         _mm(r['far_true']), _mm(r['far_slip']), '-',
                         '%.2f' % (1.5 + 0.05 * r['far_path']), '-', '-', '-', '-', '-'])
    lines = ['Issue-13 scenarios: one simulated robot per source, the driver in-process '
             '(moves and TMOTOR go through its arbiter). Each starts at rest with '
             '`reset_odometry`; "final" is the last /odom after the robot rests. "wheel ref" '
             'is the true wheel travel through the ideal kinematics (what perfect wheel '
             'odometry gives), "truth" the simulated body, "slip" their distance (physics '
             'no wheel odometry sees), "lost" motion the firmware never reported (counts '
             'zeroed by a reset before a line showed them). Target: 1.5 mm + 0.05 % of '
             'the path. "strict" compares each /odom at its own stamp with the wheel '
             'reference (stamps mapped to sim time by control-socket round trips under '
             '3 ms): "at 0.3 m/s" from 0.7 s into the drive to the last command, "all" over '
             'the whole scenario including the stop. "twist 0 after" is how long after '
             'the true rest (every wheel under one tick per 50 ms) /odom still showed '
             'motion (negative: never; target <= 0.1 s). "sim clock wander" is how far the '
             "simulator's clock strayed from real time meanwhile (a loaded host makes it fall "
             'behind and catch up), "driver reads late" how late the quickest line its '
             'clock filter rested on was read (a stamp is late by that): the timing figures '
             'are no finer than either, and are judged only while both stay under 5 ms.', '']
    lines += table(['scenario', 'source', 'path m', 'final vs wheel ref mm',
                    'final vs truth mm', 'slip mm', 'lost mm', 'target mm',
                    'strict at 0.3 m/s mm', 'strict all mm', 'twist 0 after s',
                    'sim clock wander ms', 'driver reads late ms'], rows)
    return lines, results

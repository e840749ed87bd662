"""Tests for ros2_mecbot.odometry: closed-form motions and fake firmware streams."""

import bisect
import math

import pytest

from ros2_mecbot import odometry as o
from ros2_mecbot import protocol as p

TPM = p.TICKS_PER_METER
K = p.KINEMATIC_K_M


def approx_pose(pose, x, y, theta, abs_tol=1e-9):
    assert pose.x == pytest.approx(x, abs=abs_tol)
    assert pose.y == pytest.approx(y, abs=abs_tol)
    assert math.remainder(pose.theta - theta, 2 * math.pi) == pytest.approx(0, abs=abs_tol)


# ---- integrate_twist ----------------------------------------------------------

def test_straight_line():
    pose = o.Pose2D()
    for _ in range(100):
        pose = o.integrate_twist(pose, 0.2, 0.0, 0.0, 0.05)
    approx_pose(pose, 1.0, 0.0, 0.0)


def test_straight_line_in_rotated_frame():
    pose = o.integrate_twist(o.Pose2D(1.0, 2.0, math.pi / 2), 0.5, 0.1, 0.0, 2.0)
    approx_pose(pose, 1.0 - 0.2, 3.0, math.pi / 2)


def test_pure_rotation_stays_in_place():
    pose = o.Pose2D(0.3, -0.4, 0.0)
    for _ in range(40):
        pose = o.integrate_twist(pose, 0.0, 0.0, 1.0, 0.05)
    approx_pose(pose, 0.3, -0.4, 2.0)


@pytest.mark.parametrize('steps', [1, 7, 200])
def test_circle_arc_end_point_is_exact(steps):
    # constant vx + wz: circle of radius vx / wz about (0, r)
    vx, wz, duration = 0.3, 0.75, 3.3
    pose = o.Pose2D()
    for _ in range(steps):
        pose = o.integrate_twist(pose, vx, 0.0, wz, duration / steps)
    r = vx / wz
    angle = wz * duration
    approx_pose(pose, r * math.sin(angle), r * (1 - math.cos(angle)), angle)


def test_full_circle_returns_home():
    pose = o.integrate_twist(o.Pose2D(), 0.2, 0.0, 2 * math.pi / 5, 5.0)
    approx_pose(pose, 0.0, 0.0, 0.0)


def test_euler_would_fail_this():
    # One coarse step over a quarter circle: exact gives (r, r); Euler (r*pi/2, 0).
    pose = o.integrate_twist(o.Pose2D(), math.pi / 2, 0.0, math.pi / 2, 1.0)
    approx_pose(pose, 1.0, 1.0, math.pi / 2)


def test_strafe_while_rotating():
    # Body-frame (0, vy) with wz: a circle too; its centre is at (-vy/wz, 0).
    vy, wz, t = 0.2, 0.5, 2.0
    pose = o.Pose2D()
    for _ in range(13):
        pose = o.integrate_twist(pose, 0.0, vy, wz, t / 13)
    r = vy / wz
    angle = wz * t
    approx_pose(pose, -r * (1 - math.cos(angle)), r * math.sin(angle), angle)


def test_tiny_rotation_uses_series_without_loss():
    pose = o.integrate_twist(o.Pose2D(), 1.0, 0.0, 1e-9, 1.0)
    approx_pose(pose, 1.0, 0.5e-9, 1e-9, abs_tol=1e-15)


def test_angle_normalisation():
    assert o.normalize_angle(3 * math.pi) == pytest.approx(math.pi)
    assert o.normalize_angle(-math.pi) == pytest.approx(math.pi)
    assert o.normalize_angle(-0.5) == -0.5


# ---- OdometryFusion on raw count streams ---------------------------------------------------

def wheel_ticks(vx, vy, wz, t):
    """Cumulative ticks per wheel after moving with a body twist for t seconds."""
    return [w * t * TPM for w in p.mecanum_inverse(vx, vy, wz, k=K)]


def feed_counts(fusion, vx, vy, wz, duration, period=0.05, t0_us=0, base=(0, 0, 0, 0),
                host0=100.0):
    """Feed ENC samples of a constant twist (source 'encoders' semantics); return the pose."""
    steps = round(duration / period)
    for i in range(steps + 1):
        t = i * period
        counts = [round(b + c) for b, c in zip(base, wheel_ticks(vx, vy, wz, t))]
        fusion.enc(p.Enc(*counts, (t0_us + round(t * 1e6)) % 2 ** 32), host0 + t + 0.005)
    return fusion.pose


@pytest.mark.parametrize('motion', [(0.2, 0.0, 0.0), (0.0, 0.0, 1.0), (0.25, 0.0, 0.5),
                                    (0.0, 0.2, 0.5)])
def test_counts_follow_closed_form_arcs(motion):
    # Straight line, rotation in place, a circle, a strafe while rotating: a circle of
    # radius v / wz. Counts are rounded to whole ticks: 1 tick = 58 um of wheel travel.
    vx, vy, wz = motion
    t = 2.0
    pose = feed_counts(o.OdometryFusion('encoders'), vx, vy, wz, t)
    angle = wz * t
    if wz == 0:
        x, y = vx * t, vy * t
    else:
        x = (vx * math.sin(angle) - vy * (1 - math.cos(angle))) / wz
        y = (vx * (1 - math.cos(angle)) + vy * math.sin(angle)) / wz
    approx_pose(pose, x, y, angle, abs_tol=2e-4)


def test_counts_int32_wrap():
    fusion = o.OdometryFusion('encoders')
    top = 2 ** 31 - 100
    fusion.enc(p.Enc(top, top, top, top, 0), 1.0)
    bottom = -(2 ** 31) + 100  # +200 ticks across the wrap
    fusion.enc(p.Enc(bottom, bottom, bottom, bottom, 50_000), 1.05)
    approx_pose(fusion.pose, 200 / TPM, 0.0, 0.0)
    assert fusion.counters['rebaselines'] == 0


def test_counts_garbled_line_is_dropped_and_the_next_covers_it():
    fusion = o.OdometryFusion('encoders')
    fusion.enc(p.Enc(7000, 7000, 7000, 7000, 0), 1.0)
    # "7100" with a digit lost: a jump of -6290 ticks in 50 ms, which no wheel makes.
    assert fusion.enc(p.Enc(710, 7100, 7100, 7100, 50_000), 1.05) is None
    fusion.enc(p.Enc(7200, 7200, 7200, 7200, 100_000), 1.10)
    approx_pose(fusion.pose, 200 / TPM, 0.0, 0.0)  # nothing lost
    assert fusion.counters['rejected_lines'] == 1 and fusion.counters['rebaselines'] == 0
    # A t_us with a digit lost is dropped the same way.
    assert fusion.enc(p.Enc(7300, 7300, 7300, 7300, 15_000), 1.15) is None
    fusion.enc(p.Enc(7400, 7400, 7400, 7400, 200_000), 1.20)
    approx_pose(fusion.pose, 400 / TPM, 0.0, 0.0)
    assert fusion.counters['rejected_lines'] == 2 and fusion.clock.restarts == 0


def test_counts_reset_behind_our_back_rebaselines_without_motion():
    fusion = o.OdometryFusion('encoders')
    fusion.enc(p.Enc(20000, 20000, 20000, 20000, 0), 1.0)
    fusion.enc(p.Enc(500, 500, 500, 500, 50_000), 1.05)    # -19500 ticks: held back
    fusion.enc(p.Enc(600, 600, 600, 600, 100_000), 1.10)   # follows it: a new baseline
    approx_pose(fusion.pose, 0.0, 0.0, 0.0)
    fusion.enc(p.Enc(700, 700, 700, 700, 150_000), 1.15)
    approx_pose(fusion.pose, 100 / TPM, 0.0, 0.0)
    fusion.enc(p.Enc(0, 0, 0, 0, 200_000), 1.20)           # zero without ENC_RESET
    fusion.enc(p.Enc(0, 0, 0, 0, 250_000), 1.25)
    approx_pose(fusion.pose, 100 / TPM, 0.0, 0.0)
    assert fusion.counters['rebaselines'] == 2 and fusion.counters['rejected_lines'] == 0
    # Joint angles do not jump at a re-baseline either: 20000 ticks, then +100.
    step = 2 * math.pi / 4320
    assert fusion.wheel_positions == pytest.approx((20100 * step,) * 4)


def test_counts_from_parsed_lines_and_wheel_rates():
    fusion = o.OdometryFusion('encoders')
    fusion.on_event(p.parse_line('ENC,FL:0,FR:0,RL:0,RR:0,t_us:0'), 1.0)
    sample = fusion.on_event(p.parse_line('ENC,FL:216,FR:-108,RL:54,RR:0,t_us:50000'), 1.05)
    step = 2 * math.pi / 4320
    assert sample.wheel_positions == pytest.approx((216 * step, -108 * step, 54 * step, 0.0))
    assert sample.wheel_velocities == pytest.approx(
        (216 * step / 0.05, -108 * step / 0.05, 54 * step / 0.05, 0.0))
    assert fusion.on_event(p.parse_line('DONE'), 1.06) is None


# ---- OdometryFusion on fake firmware streams ----------------------------------------------
#
# FakeFirmware moves four wheels (first-order lag towards a target, a faster decay when
# braked), integrates the true pose from the true wheel speeds every 1 ms, and prints
# the lines the firmware prints, on its 50 ms telemetry grid, read by the host after the
# line's wire time plus a delay. Odometry from integer counts can be off the truth only
# by the encoder quantisation (under one tick per wheel: 1/17.19 mm) and, for ODOM, by
# its rounding (0.5 mm/s, 0.5 mrad/s per period).

QUANT_M = 1.0 / TPM            # one tick of wheel travel
ODOM_ROUND_M_S = 0.5e-3        # ODOM rounding per component


class FakeFirmware:
    """Model a robot's wheels, its true pose and its firmware's lines (host read times)."""

    def __init__(self, host_offset=1000.0, t0_us=0, delay=0.001, rest_stream=True,
                 enc_before_reset=True, drive_tau=0.06, brake_tau=0.015):
        self.host_offset = host_offset    # host time of micros() == 0 of this boot
        self.t0_us = t0_us                # micros() at t = 0
        self.t = 0.0                      # firmware seconds since boot
        self.delay = delay
        self.rest_stream = rest_stream    # F1: ENC at 20 Hz in IDLE/ERROR while wheels turn
        self.enc_before_reset = enc_before_reset  # F2: ENC before a command's ENC_RESET
        self.drive_tau, self.brake_tau = drive_tau, brake_tau
        self.wheels = [0.0] * 4           # true travel, ticks (never reset)
        self.speeds = [0.0] * 4           # ticks/s
        self.target = [0.0] * 4
        self.braked = True
        self.zero = [0] * 4
        self.state = 'idle'
        self.truth = o.Pose2D()
        self.truth_log = []               # (host time, Pose2D)
        self.events = []                  # (read_at, event)
        self.next_tick = 0.05
        self.slow_due = 0.0               # the boot's ENC comes at once
        self.prev_tick_counts = None
        self.wire_free = -math.inf        # host time the TX line is free again
        self.streaming_rest = False
        self.odom_base, self.odom_t = None, None
        self.test_wheel = None
        self.mute = False                 # link down: lines are lost

    # -- host side
    def host(self, t=None):
        return self.host_offset + (self.t if t is None else t)

    def t_us(self):
        return (self.t0_us + round(self.t * 1e6)) % 2 ** 32

    def counts(self):
        return tuple(math.floor(w + 1e-9) - z for w, z in zip(self.wheels, self.zero))

    def emit(self, event, text_len):
        # Lines leave one after another at 115200 baud; the host reads each one
        # after its last byte plus a delay.
        start = max(self.host(), self.wire_free)
        self.wire_free = start + text_len * 10 / 115200
        if not self.mute:
            self.events.append((self.wire_free + self.delay, event))

    def enc_line(self):
        c = self.counts()
        event = p.Enc(*c, self.t_us())
        self.emit(event, len('ENC,FL:%d,FR:%d,RL:%d,RR:%d,t_us:%d' % (*c, event.t_us)) + 2)

    def reply(self, event, text):
        self.emit(event, len(text) + 2)

    # -- commands
    def _wheel_target(self, vx, vy, wz):
        return [w * TPM for w in p.mecanum_inverse(vx, vy, wz, k=K)]

    def vel(self, vx, vy=0.0, wz=0.0):
        if self.state in ('idle', 'moving'):
            if self.state == 'moving':
                self.reply(p.Done(), 'DONE')
            self.reply(p.Ok(), 'OK')
            self.odom_base, self.odom_t = self.counts(), self.t
        self.state = 'velocity'
        self.target, self.braked = self._wheel_target(vx, vy, wz), False

    def stop(self):
        self.reply(p.Done(), 'DONE')
        self._brake('idle')

    def fault(self):
        self.reply(p.FirmwareError('Watchdog', 'Watchdog'), 'ERROR: Watchdog')
        self._brake('error')

    def _brake(self, state):
        self.state = state
        self.target, self.braked = [0.0] * 4, True
        self.slow_due = self.t + 1.0

    def move(self, vx, vy=0.0, wz=0.0):
        if self.state in ('moving', 'velocity'):
            self.reply(p.Done(), 'DONE')
        self._zero_with_reply()
        self.reply(p.Ok(), 'OK')
        self.state = 'moving'
        self.target, self.braked = self._wheel_target(vx, vy, wz), False

    def tmotor(self, wheel, ticks_per_s):
        self._zero_with_reply()
        self.state, self.test_wheel = 'testing', wheel
        self.target = [ticks_per_s if i == wheel else 0.0 for i in range(4)]
        self.braked = False

    def _zero_with_reply(self):
        if self.enc_before_reset:
            self.enc_line()
        self.zero = [math.floor(w + 1e-9) for w in self.wheels]
        self.reply(p.EncReset(), 'ENC_RESET')

    def reset(self, boot_s=0.05):
        """Reset the MCU: boot_s later micros() restarts at 0; the wheels coast meanwhile."""
        self.target, self.braked = [0.0] * 4, False
        self.run(boot_s, lines=False)
        self.host_offset += self.t
        self.t, self.t0_us = 0.0, 0
        self.zero = [math.floor(w + 1e-9) for w in self.wheels]
        for event, text in ((p.Ready(), 'READY'), (p.EncReset(), 'ENC_RESET')):
            self.reply(event, text)
        self.state = 'idle'
        self.braked = True
        self.next_tick, self.slow_due = 0.05, 0.0
        self.prev_tick_counts = None

    # -- time
    def run(self, seconds, lines=True):
        steps = int(round(seconds / 0.001))
        for _ in range(steps):
            self.t += 0.001
            for i in range(4):
                tau = self.drive_tau if not self.braked else self.brake_tau
                self.speeds[i] += (self.target[i] - self.speeds[i]) * (0.001 / tau)
                if self.braked and abs(self.speeds[i]) < 1.0:
                    self.speeds[i] = 0.0
                self.wheels[i] += self.speeds[i] * 0.001
            vx, vy, wz = p.mecanum_forward(*[s / TPM for s in self.speeds], k=K)
            self.truth = o.integrate_twist(self.truth, vx, vy, wz, 0.001)
            self.truth_log.append((self.host(), self.truth))
            if lines and self.t >= self.next_tick - 1e-9:
                self.next_tick += 0.05
                self._telemetry()

    def _telemetry(self):
        counts = self.counts()
        if self.state == 'velocity':
            deltas = [c - b for c, b in zip(counts, self.odom_base)]
            dt = self.t - self.odom_t
            vx, vy, wz = p.mecanum_forward(*[d / TPM / dt for d in deltas], k=K)
            wire = (p._round_half_away(vx * 1000), p._round_half_away(vy * 1000),
                    p._round_half_away(wz * 1000))
            self.reply(p.Odom(*wire), 'ODOM,%d,%d,%d' % wire)
            self.odom_base, self.odom_t = counts, self.t
        if self.state == 'testing':
            event = p.TestTelemetry(p.WHEELS[self.test_wheel], 100, *counts)
            self.reply(event, 'TEST,%s,pwm:100,FL:%d,FR:%d,RL:%d,RR:%d'
                       % (event.wheel, *counts))
        elif self.state in ('idle', 'error'):
            moved = self.prev_tick_counts is not None and counts != self.prev_tick_counts
            if self.rest_stream and (moved or self.streaming_rest):
                self.enc_line()
                self.streaming_rest = moved  # one more: the first sample at rest
                self.slow_due = self.t + 1.0
            elif self.t >= self.slow_due - 1e-9:
                self.enc_line()
                self.slow_due = self.t + 1.0
        else:
            self.enc_line()
        self.prev_tick_counts = counts

    def truth_at(self, host_t):
        times = [h for h, _ in self.truth_log]
        i = min(max(bisect.bisect_left(times, host_t), 0), len(times) - 1)
        return self.truth_log[i][1]


def run_fusion(fw, source='odom', fusion=None):
    fusion = fusion or o.OdometryFusion(source)
    samples = []
    for read_at, event in sorted(fw.events, key=lambda item: item[0]):
        sample = fusion.on_event(event, read_at)
        if sample is not None:
            samples.append(sample)
    fw.events = []
    return fusion, samples


def position_error(pose, truth):
    return math.hypot(pose.x - truth.x, pose.y - truth.y)


def vel_then_stop(fw, seconds=2.0, vx=0.3, vy=0.0, wz=0.0):
    fw.run(0.5)
    fw.vel(vx, vy, wz)
    fw.run(seconds)
    fw.stop()
    fw.run(1.5)


@pytest.mark.parametrize('source', ['odom', 'encoders'])
def test_fusion_velocity_then_stop_counts_the_braking(source):
    fw = FakeFirmware()
    vel_then_stop(fw, seconds=2.0, vx=0.3)
    fusion, samples = run_fusion(fw, source)
    final = samples[-1].pose
    # Braking after STOP (~0.3 m/s x 15 ms = 4.5 mm here) is in: the error left is one
    # tick of quantisation plus, for ODOM, its rounding over the 2 s in VELOCITY.
    bound = 2 * QUANT_M + (ODOM_ROUND_M_S * 2.0 if source == 'odom' else 0.0)
    assert position_error(final, fw.truth) < bound
    assert fw.truth.x > 0.55
    assert fusion.counters['rebaselines'] == 0
    if source == 'odom':
        assert fusion.counters['odom_periods'] >= 38  # 2 s of 20 Hz ODOM, minus the first
        assert fusion.counters['uncovered'] == 0


def test_fusion_odom_is_primary_in_velocity():
    # Within VELOCITY the pose is the integral of the ODOM twists over the firmware's
    # intervals: the same as integrating the lines by hand.
    fw = FakeFirmware()
    fw.run(0.2)
    fw.vel(0.2, 0.1, 0.5)
    fw.run(1.0)
    events = sorted(fw.events, key=lambda item: item[0])
    fusion, samples = run_fusion(fw, 'odom')
    kinds = [s.kind for s in samples]
    first = kinds.index('odom')
    assert first >= 2 and kinds[first:] == ['odom'] * (len(kinds) - first)
    # Replay by hand from the sample before the first covered ODOM: each ODOM twist
    # over the interval between its ENC's t_us and the previous one.
    encs = [e for _, e in events if isinstance(e, p.Enc)]
    odoms = [e for _, e in events if isinstance(e, p.Odom)]
    pose = samples[first - 1].pose
    pairs = list(zip(odoms[-(len(kinds) - first):], zip(encs[first - 1:], encs[first:])))
    for odom, (a, b) in pairs:
        pose = o.integrate_twist(pose, *odom.to_si(), (b.t_us - a.t_us) / 1e6)
    assert samples[-1].pose.x == pytest.approx(pose.x, abs=1e-12)
    assert samples[-1].pose.y == pytest.approx(pose.y, abs=1e-12)
    assert samples[-1].pose.theta == pytest.approx(pose.theta, abs=1e-12)
    assert samples[-1].twist == o.Twist2D(*odoms[-1].to_si())
    assert fusion.counters['uncovered'] == 0


@pytest.mark.parametrize('source', ['odom', 'encoders'])
def test_fusion_twist_zero_within_one_period_of_rest(source):
    fw = FakeFirmware()
    vel_then_stop(fw, seconds=1.0, vx=0.3)
    _, samples = run_fusion(fw, source)
    # First true rest: the last 1 ms step in which the truth moved.
    moving = [h for (h, a), (_, b) in zip(fw.truth_log, fw.truth_log[1:])
              if position_error(a, b) > 0]
    rest_host = moving[-1]
    first_zero = next(s for s in samples if s.stamp >= rest_host - 0.05
                      and s.twist == o.Twist2D() and s.kind != 'hold')
    # The zero-delta sample comes at the first telemetry tick after rest: <= 50 ms.
    assert first_zero.stamp - rest_host <= 0.05 + 0.002
    assert all(s.twist == o.Twist2D() for s in samples if s.stamp > first_zero.stamp)
    assert first_zero.wheel_velocities == (0.0, 0.0, 0.0, 0.0)


def test_fusion_without_rest_stream_catches_up_at_the_idle_enc():
    fw = FakeFirmware(rest_stream=False)
    vel_then_stop(fw, seconds=2.0, vx=0.3)
    _, samples = run_fusion(fw, 'odom')
    # The braking shows only at the 1 Hz ENC 1 s after STOP, but it is counted then.
    assert position_error(samples[-1].pose, fw.truth) < 2 * QUANT_M + ODOM_ROUND_M_S * 2.0


@pytest.mark.parametrize('source', ['odom', 'encoders'])
def test_fusion_position_move_and_strafe_from_counts(source):
    fw = FakeFirmware()
    fw.run(0.3)
    fw.move(0.0, 0.2, 0.0)          # strafe, ENC only
    fw.run(1.5)
    fw.stop()
    fw.run(1.2)
    fusion, samples = run_fusion(fw, source)
    assert fw.truth.y > 0.25
    assert position_error(samples[-1].pose, fw.truth) < 2 * QUANT_M
    assert fusion.counters['count_fills'] > 25


@pytest.mark.parametrize('with_enc_before_reset', [True, False])
def test_fusion_move_preempting_velocity(with_enc_before_reset):
    fw = FakeFirmware(enc_before_reset=with_enc_before_reset)
    fw.run(0.2)
    fw.vel(0.3)
    fw.run(1.0)                     # ends on a telemetry tick
    at_tick = fw.truth
    fw.run(0.03)                    # 30 ms later, between two ticks ...
    lost = position_error(fw.truth, at_tick)
    fw.move(0.3)                    # ... a move preempts VEL: DONE, (ENC), ENC_RESET, OK
    fw.run(1.0)
    fw.stop()
    fw.run(1.2)
    fusion, samples = run_fusion(fw, 'odom')
    error = position_error(samples[-1].pose, fw.truth)
    resolution = 2 * QUANT_M + ODOM_ROUND_M_S * 1.0
    if with_enc_before_reset:
        assert error < resolution
    else:
        # Without the ENC before ENC_RESET the motion since the last tick is lost, and
        # only that (30 ms at 0.3 m/s: about 9 mm).
        assert lost > 0.008
        assert error == pytest.approx(lost, abs=resolution)
    assert fusion.counters['count_resets'] == 1


def test_fusion_first_odom_after_ok_has_its_gap_filled():
    # VEL preempting a move: OK between two ticks; the first ODOM covers only from the
    # VEL on, the ENC before it covers the move's last part. Nothing is lost.
    fw = FakeFirmware()
    fw.run(0.2)
    fw.move(0.3)
    fw.run(1.02)
    fw.vel(0.3)
    fw.run(1.0)
    fw.stop()
    fw.run(1.2)
    fusion, samples = run_fusion(fw, 'odom')
    assert position_error(samples[-1].pose, fw.truth) < 2 * QUANT_M + ODOM_ROUND_M_S * 1.0
    assert fusion.counters['uncovered'] == 0


@pytest.mark.parametrize('lost', [p.Odom, p.Enc])
def test_fusion_lost_lines_in_velocity(lost):
    fw = FakeFirmware()
    fw.run(0.2)
    fw.vel(0.25, 0.0, 0.4)
    fw.run(2.0)
    fw.stop()
    fw.run(1.2)
    # Lose every 7th line of the kind in VELOCITY (telemetry dropped or garbled).
    kept, n = [], 0
    for read_at, event in fw.events:
        if isinstance(event, lost) and (lost is p.Odom or read_at < fw.host_offset + 2.2):
            n += 1
            if n % 7 == 0:
                continue
        kept.append((read_at, event))
    fw.events = kept
    fusion, samples = run_fusion(fw, 'odom')
    # A lost ENC: its ODOM is integrated over the nominal 50 ms, then corrected by the
    # next counts; a lost ODOM: the counts fill its period. Either way nothing is lost.
    assert position_error(samples[-1].pose, fw.truth) < 2 * QUANT_M + ODOM_ROUND_M_S * 2.0
    assert abs(o.normalize_angle(samples[-1].pose.theta - fw.truth.theta)) < 4 * QUANT_M / K
    if lost is p.Enc:
        assert fusion.counters['unpaired_odom'] >= 5
    else:
        assert fusion.counters['count_fills'] >= 5


@pytest.mark.parametrize('source', ['odom', 'encoders'])
def test_fusion_firmware_reset_while_driving(source):
    fw = FakeFirmware()
    fw.run(0.2)
    fw.vel(0.3)
    fw.run(1.02)                    # 20 ms after a tick
    at_reset = fw.truth
    fw.reset(boot_s=0.05)           # READY: counts and micros() restart
    during_boot = position_error(fw.truth, at_reset)
    fw.run(2.0)
    fusion, samples = run_fusion(fw, source)
    # Unobservable: the 20 ms since the last tick and the 50 ms boot (the wheels coast
    # uncounted). Everything after the boot's ENC_RESET is counted.
    unobservable = 0.3 * 0.02 + during_boot
    assert position_error(samples[-1].pose, fw.truth) < unobservable + 2 * QUANT_M + 0.5e-3
    assert position_error(samples[-1].pose, fw.truth) > 0.3 * 0.02 * 0.5
    assert fusion.clock.epochs == 2
    # Stamps in the new epoch: the reading instant, late by the 1 ms delay at most.
    true_time = fw.host_offset + fusion.clock.firmware_s
    assert true_time <= samples[-1].stamp <= true_time + fw.delay + 1e-6


@pytest.mark.parametrize('source', ['odom', 'encoders'])
def test_fusion_reconnect_during_a_move(source):
    fw = FakeFirmware()
    fw.run(0.2)
    fw.move(0.2)
    fw.run(0.5)
    fusion, _ = run_fusion(fw, source)
    fusion.link_lost()
    fw.mute = True                  # link down for 2 s; the move goes on
    fw.run(2.0)
    fw.mute = False                 # the board did not reset: the counts go on
    fw.run(0.5)
    fw.stop()
    fw.run(1.2)
    _, samples = run_fusion(fw, fusion=fusion)
    # The first ENC after the outage covers its 2 s (about 0.4 m) exactly.
    assert fw.truth.x > 0.5
    assert position_error(samples[-1].pose, fw.truth) < 2 * QUANT_M
    assert fusion.counters['rebaselines'] == 0


def test_fusion_micros_wrap_while_driving():
    fw = FakeFirmware(t0_us=2 ** 32 - 700_000)
    vel_then_stop(fw, seconds=2.0, vx=0.3)
    fusion, samples = run_fusion(fw, 'odom')
    assert position_error(samples[-1].pose, fw.truth) < 2 * QUANT_M + ODOM_ROUND_M_S * 2.0
    assert fusion.clock.restarts == 0 and fusion.counters['rebaselines'] == 0
    stamps = [s.stamp for s in samples]
    assert stamps == sorted(stamps)


@pytest.mark.parametrize('source', ['odom', 'encoders'])
def test_fusion_tmotor_from_test_lines(source):
    fw = FakeFirmware()
    fw.run(0.3)
    fw.tmotor(0, 3000.0)            # FL alone: the robot moves and turns
    fw.run(1.5)
    fw.stop()
    fw.run(1.2)
    fusion, samples = run_fusion(fw, source)
    assert any(s.kind == 'test' for s in samples)
    assert position_error(samples[-1].pose, fw.truth) < 2 * QUANT_M
    assert abs(o.normalize_angle(samples[-1].pose.theta - fw.truth.theta)) < 2 * QUANT_M / K
    assert samples[-1].wheel_positions[0] > 2 * math.pi


def test_fusion_stamps_are_the_sampling_time():
    fw = FakeFirmware(delay=0.004)
    fw.run(0.2)
    fw.vel(0.3)
    fw.run(3.0)
    _, samples = run_fusion(fw, 'odom')
    # Each sample's pose is the truth at its stamp: the stamp is the counts' reading
    # instant (not the read time, 4 ms + the line later). At 0.3 m/s a 1 ms stamp
    # error is 0.3 mm; the bound is the quantisation plus ODOM rounding.
    late = [s for s in samples if s.stamp > fw.host_offset + 1.0]
    worst = max(position_error(s.pose, fw.truth_at(s.stamp)) for s in late)
    assert worst < 2 * QUANT_M + ODOM_ROUND_M_S * 3.0 + 0.3 * 0.0005


def test_fusion_joint_positions_continuous_across_enc_reset_and_ready():
    fw = FakeFirmware()
    fw.run(0.2)
    fw.move(0.2)
    fw.run(1.0)
    fw.move(0.2)                    # ENC, ENC_RESET mid-motion
    fw.run(1.0)
    fw.stop()
    fw.run(1.2)
    fw.reset()
    fw.run(1.5)
    _, samples = run_fusion(fw, 'encoders')
    positions = [s.wheel_positions[0] for s in samples]
    steps = [b - a for a, b in zip(positions, positions[1:])]
    assert min(steps) >= 0.0        # forward all the time, no jump back at a reset
    travel = positions[-1] - positions[0]
    assert travel == pytest.approx(fw.wheels[0] * 2 * math.pi / 4320, abs=0.01)


def test_fusion_reset_pose_is_a_jump_and_counts_go_on():
    fw = FakeFirmware()
    fw.run(0.2)
    fw.vel(0.2)
    fw.run(1.0)
    fusion, _ = run_fusion(fw, 'odom')
    fusion.reset_pose(o.Pose2D(1.0, 2.0, 0.5))
    x_truth = fw.truth.x
    fw.run(1.0)
    fw.stop()
    fw.run(1.2)
    _, samples = run_fusion(fw, fusion=fusion)
    moved = fw.truth.x - x_truth
    pose = samples[-1].pose
    assert pose.x == pytest.approx(1.0 + moved * math.cos(0.5), abs=0.002)
    assert pose.y == pytest.approx(2.0 + moved * math.sin(0.5), abs=0.002)


def test_fusion_holds_only_a_pose_the_counts_showed_at_rest():
    fw = FakeFirmware()
    fw.run(0.2)
    fw.vel(0.3)
    fw.run(1.0)
    fusion, samples = run_fusion(fw, 'encoders')
    moving = samples[-1]
    assert moving.twist.vx > 0.25
    # The counts still moved: the next line is owed, however late. No guess.
    for quiet in (0.1, 0.3, 2.0):
        assert fusion.hold(moving.stamp + quiet) is None
    # Those lines, late: their own stamps, not ones pushed past a hold.
    fw.stop()
    fw.run(1.5)
    _, later = run_fusion(fw, fusion=fusion)
    assert later[0].stamp > moving.stamp and later[0].twist.vx > 0.0  # braking
    at_rest = later[-1]
    assert at_rest.twist == o.Twist2D()
    assert fusion.hold(at_rest.stamp + o.HOLD_AFTER_PERIODS * fusion.period_s / 2) is None
    held = fusion.hold(at_rest.stamp + 0.1)
    assert held.twist == o.Twist2D() and held.pose == at_rest.pose
    assert held.kind == 'hold' and held.stamp > at_rest.stamp


def test_fusion_unannounced_reset_rebaselines_from_zero():
    fw = FakeFirmware()
    fw.run(0.2)
    fw.move(0.2)
    fw.run(1.0)
    fw.reset()
    fw.events = [(r, e) for r, e in fw.events if not isinstance(e, (p.Ready, p.EncReset))]
    fw.move(0.2)
    fw.run(1.0)
    fusion, samples = run_fusion(fw, 'encoders')
    assert fusion.clock.restarts == 1
    assert position_error(samples[-1].pose, fw.truth) < 0.2 * 0.05 + 0.002


def test_fusion_rejects_bad_source():
    with pytest.raises(ValueError):
        o.OdometryFusion('wheels')


def test_fusion_reset_pose_at_a_time_keeps_earlier_motion_before_the_jump():
    # reset_odometry is called after a tick's counts were read but before its line was
    # processed: that tick's motion happened before the jump. The pose right
    # after it is the origin; later motion adds up from there.
    fw = FakeFirmware()
    vel_then_stop(fw, seconds=1.0, vx=0.3)
    events = sorted(fw.events, key=lambda item: item[0])
    plain = o.OdometryFusion('odom')
    plain_samples = [s for s in (plain.on_event(e, r) for r, e in events) if s is not None]
    driving = [s for s in plain_samples if s.stamp < fw.host_offset + 1.49]
    target_sample = driving[-1]           # the last tick before STOP
    fusion = o.OdometryFusion('odom')
    got = []
    for read_at, event in events:
        if read_at > target_sample.stamp and fusion._reset_at is None and not got:
            fusion.reset_pose(at=target_sample.stamp)  # sampled, not yet processed
        sample = fusion.on_event(event, read_at)
        if sample is not None and sample.stamp >= target_sample.stamp:
            got.append(sample)
    assert got[0].pose == o.Pose2D()
    after = plain_samples[-1].pose.x - target_sample.pose.x
    assert after > 0.004                  # the last period and the braking came after
    assert got[-1].pose.x == pytest.approx(after, abs=1e-12)


def test_fusion_reset_pose_then_a_move_counts_all_of_the_move():
    # At rest for a while (1 Hz ENC), reset_odometry, then a move: its motion is all
    # after the jump, although its first interval reaches back to the idle ENC.
    fw = FakeFirmware()
    fw.run(1.7)
    fusion, _ = run_fusion(fw, 'odom')
    fusion.reset_pose(at=fw.host())
    start = fw.truth
    fw.run(0.02)
    fw.move(0.2)
    fw.run(1.0)
    fw.stop()
    fw.run(0.5)
    _, samples = run_fusion(fw, fusion=fusion)
    moved = position_error(fw.truth, start)
    assert moved > 0.15
    assert samples[-1].pose.x == pytest.approx(moved, abs=2 * QUANT_M)


def test_fusion_figures_carry_the_clock_state():
    fusion = o.OdometryFusion('encoders')
    fusion.enc(p.Enc(0, 0, 0, 0, 0), 1.0)
    figures = fusion.figures()
    assert figures['clock_restarts'] == 0 and figures['clock_outliers'] == 0
    assert figures['rejected_lines'] == 0 and 'clock_drift_ppm' in figures

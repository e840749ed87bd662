"""Odometry for mecbot, ROS-free: pose arithmetic and one pose from ODOM and the counts.

* :func:`integrate_twist` / :func:`integrate_displacement` advance a planar
  pose by a body twist (or displacement) held constant over a step, using the
  exact SE(2) exponential (a circular arc, or a line when the rotation is 0),
  not an Euler step.
* :class:`OdometryFusion` turns the firmware's ODOM, ENC and TEST lines into
  the pose, twist and wheel states to publish, each stamped with the moment
  the firmware read the counts (:mod:`ros2_mecbot.clock_sync`). ODOM is
  integrated over the firmware's own interval in a running ODOM stream; the
  absolute counts fill every other interval, so nothing is counted twice or
  skipped. msg_docs/odometry.md describes the rules and their limits.
  Each count sample also grows the pose covariance
  (:mod:`ros2_mecbot.pose_covariance`) by the displacement it measured.
"""

from __future__ import annotations

import dataclasses
import math

from .clock_sync import FirmwareClock, line_time_s
from .pose_covariance import DEFAULT_GROWTH, PoseCovariance
from .protocol import (
    Enc, ENCODER_CPR, EncReset, KINEMATIC_K_M, mecanum_forward, Odom, ODOM_PERIOD_S, Ok, Ready,
    TestTelemetry, TICKS_PER_METER, wire_to_twist,
)

_INT32_MOD = 2 ** 32


@dataclasses.dataclass(frozen=True)
class Pose2D:
    """Planar pose in the odometry frame: x, y in metres, theta in rad (-pi, pi]."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0


@dataclasses.dataclass(frozen=True)
class Twist2D:
    """Body-frame velocity: vx, vy in m/s, wz in rad/s."""

    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0


def normalize_angle(angle: float) -> float:
    """Wrap an angle into (-pi, pi]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def body_displacement(dx: float, dy: float, dtheta: float) -> tuple[float, float]:
    """Return the body-frame end point of the SE(2) exponential of (dx, dy, dtheta).

    (dx, dy, dtheta) is a twist times its duration: the displacement the robot
    would make if it did not turn. The result is where it ends up when it
    turns uniformly by dtheta meanwhile, in the frame it started in.
    """
    if abs(dtheta) < 1e-6:
        # Series of sin(t)/t and (1 - cos t)/t; exact to double precision here.
        sin_term = 1.0 - dtheta * dtheta / 6.0
        cos_term = dtheta / 2.0 - dtheta ** 3 / 24.0
    else:
        sin_term = math.sin(dtheta) / dtheta
        cos_term = (1.0 - math.cos(dtheta)) / dtheta
    return (sin_term * dx - cos_term * dy, cos_term * dx + sin_term * dy)


def integrate_displacement(pose: Pose2D, dx: float, dy: float, dtheta: float) -> Pose2D:
    """Advance pose by a body displacement (dx, dy, dtheta) covered at a constant rate."""
    bx, by = body_displacement(dx, dy, dtheta)
    cos_t, sin_t = math.cos(pose.theta), math.sin(pose.theta)
    return Pose2D(pose.x + cos_t * bx - sin_t * by,
                  pose.y + sin_t * bx + cos_t * by,
                  normalize_angle(pose.theta + dtheta))


def integrate_twist(pose: Pose2D, vx: float, vy: float, wz: float, dt: float) -> Pose2D:
    """Advance pose by the body twist (vx, vy m/s; wz rad/s) held constant for dt s."""
    return integrate_displacement(pose, vx * dt, vy * dt, wz * dt)


def _signed32(value: int) -> int:
    return (value + 2 ** 31) % _INT32_MOD - 2 ** 31


# ---- one odometry from ODOM and the absolute counts ------------------------------------

ODOM_ROUNDING = 0.5e-3
"""Largest rounding error of an ODOM component: 0.5 mm/s, 0.5 mrad/s (in m/s, rad/s)."""
RATE_SPAN_PERIODS = 3.5
"""Longest count interval (in telemetry periods) whose mean rate is reported as the twist."""
ODOM_PAIR_WAIT_S = 0.02
"""How long an ODOM waits for the ENC of its telemetry tick (4 ms behind it on the wire)."""
HOLD_AFTER_PERIODS = 1.5
"""A pose at rest is held (republished, zero twist) this many telemetry periods after its
sample, so a line on time comes first."""


@dataclasses.dataclass(frozen=True)
class OdometrySample:
    """What to publish: the pose and twist at ``stamp`` and the wheels at that moment.

    ``stamp`` is host monotonic seconds of the moment the firmware read the
    counts (mapped from ``t_us``), not of the publishing. ``kind`` says what
    gave it: 'odom' (an ODOM and its ENC), 'enc' (ENC counts), 'test' (TEST
    counts, stamped from the read time: TEST has no t_us), 'odom-unpaired'
    (an ODOM whose ENC was lost) or 'hold' (nothing new: the pose held).
    ``pose_covariance``: the growth of the (x, y, yaw) covariance since the
    last pose reset (3x3, :class:`~.pose_covariance.PoseCovariance`).
    """

    stamp: float
    pose: Pose2D
    twist: Twist2D
    wheel_positions: tuple[float, ...]
    wheel_velocities: tuple[float, ...]
    kind: str
    pose_covariance: tuple = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


@dataclasses.dataclass
class _PendingOdom:
    twist: Twist2D
    read_at: float
    line_bytes: int
    fresh: bool       # first ODOM after a first VEL: its interval starts at an unknown point


def enc_line_bytes(enc: Enc) -> int:
    """Return the bytes of an ENC line on the wire, CR LF included (its wire time)."""
    return len('ENC,FL:%d,FR:%d,RL:%d,RR:%d,t_us:%d' % (*enc.counts, enc.t_us)) + 2


def odom_line_bytes(odom: Odom) -> int:
    """Return the bytes of an ODOM line on the wire, CR LF included."""
    return len('ODOM,%d,%d,%d' % (odom.vx_mm_s, odom.vy_mm_s, odom.wz_mrad_s)) + 2


class OdometryFusion:
    """One pose from the firmware's ODOM lines and its absolute ENC/TEST counts.

    The counts are the ground reference. The fusion keeps the last counts it
    consumed (``ref``) and, at every new count sample, the body displacement
    of the wheels since then, ``forward(counts - ref)``. It integrates:

    * ``source='odom'``, an ODOM followed by the ENC of the same telemetry
      tick (the firmware reads the counts once for both), in a running ODOM
      stream (the previous count sample is that tick's predecessor): the
      ODOM twist over the firmware's own interval (the two ``t_us``). The
      ENC only moves ``ref`` on: that motion is counted once. If the counts
      moved more than ODOM's rounding can explain (0.5 mm/s, 0.5 mrad/s over
      the interval), the rest is integrated too (``uncovered``).
    * everything else: the counts' displacement minus what was integrated
      since ``ref`` (an ODOM whose ENC was lost is integrated over the
      nominal period at once and corrected here). That covers the first ODOM
      after a first VEL (its interval starts between two ticks), lost lines,
      every state without ODOM (IDLE, MOVING, CALIBRATING, TESTING, ERROR)
      and ``source='encoders'`` altogether.

    ``ENC_RESET`` and ``READY`` set ``ref`` to zero counts (the firmware
    zeroed them); motion between the last sample and the zeroing, which the
    firmware does not report, is lost (``count_resets`` counts them). A line
    with a count jump no wheel could make (or all counts dropping to zero
    unannounced), or with a t_us no clock explains, is dropped
    (``rejected_lines``): the absolute counts of the next line cover its
    period. Two such jumps that agree with each other are counts reset behind
    our back: re-baseline without motion (``rebaselines``).

    Every method returns the :class:`OdometrySample` to publish, or None.
    """

    def __init__(self, source: str = 'odom', clock=None,
                 ticks_per_meter: float = TICKS_PER_METER, k: float = KINEMATIC_K_M,
                 ticks_per_rev: int = ENCODER_CPR, max_wheel_speed_m_s: float = 1.0,
                 slack_ticks: int = 100, period_s: float = ODOM_PERIOD_S,
                 baud: int = 115200, covariance_growth=DEFAULT_GROWTH):
        """Create a fusion at the origin; clock is a clock_sync.FirmwareClock (made if None).

        A count change faster than max_wheel_speed_m_s (twice the robot's top
        wheel speed) plus slack_ticks is a jump no wheel makes.
        covariance_growth: the pose covariance's rates (pose_covariance.DEFAULT_GROWTH).
        """
        if source not in ('odom', 'encoders'):
            raise ValueError("source must be 'odom' or 'encoders', got %r" % (source,))
        self.source = source
        self.clock = clock if clock is not None else FirmwareClock(baud=baud)
        self.baud = baud
        self.ticks_per_meter = ticks_per_meter
        self.k = k
        self.rad_per_tick = 2.0 * math.pi / ticks_per_rev
        self.max_ticks_per_s = max_wheel_speed_m_s * ticks_per_meter
        self.slack_ticks = slack_ticks
        self.period_s = period_s
        self.pose = Pose2D()
        self.twist = Twist2D()
        self.covariance = PoseCovariance(covariance_growth)
        self._pose_at_ref = self.pose  # where the pose was at ref (or set since)
        self.counters = {'odom_periods': 0, 'count_fills': 0, 'uncovered': 0,
                         'unpaired_odom': 0, 'rebaselines': 0, 'count_resets': 0,
                         'rejected_lines': 0}
        self._ref: tuple[int, ...] | None = None   # counts last consumed
        self._ref_fw: float | None = None          # their firmware time (s), this epoch
        self._ref_stamp: float | None = None       # their host stamp
        self._suspect: tuple[int, ...] | None = None  # counts of a rejected jump
        self._since_ref = (0.0, 0.0, 0.0)          # displacement integrated since ref
        self._provisional_s = 0.0                  # of it, unpaired ODOMs (nominal period)
        self._fresh_since_ref = False
        self._odom_fresh = True
        self._pending: _PendingOdom | None = None
        self._offsets = [0, 0, 0, 0]               # joint angles continuous across resets
        self._wheel_velocities = (0.0, 0.0, 0.0, 0.0)
        self._reset_at: float | None = None  # host time of a reset_pose not yet passed
        self._zeroed_read_at: float | None = None  # host time the last zeroing was read
        self._keep = 1.0                # share of the current step after that reset
        self.at_rest = True             # the last counts showed no motion
        self.last_stamp = -math.inf     # of the last sample returned
        self.last_measured = -math.inf  # of the last sample that was not a hold

    # ---- firmware events ---------------------------------------------------------------

    def velocity_started(self) -> None:
        """Note a first VEL accepted (OK): the next ODOM starts at an unknown baseline."""
        self._odom_fresh = True

    def enc_reset(self, read_at: float | None = None) -> None:
        """Note an ENC_RESET (read at host time read_at): the firmware zeroed the counts."""
        self._zero_counts()
        self._zeroed_read_at = read_at

    def firmware_reset(self, read_at: float | None = None) -> None:
        """Note a READY (read at host time read_at): counts and clock begin again."""
        self._zero_counts()
        self._zeroed_read_at = read_at
        self.clock.restart()
        self._ref_fw = None

    def link_lost(self) -> None:
        """Note a lost link: an unpaired ODOM is void, the next ODOM starts fresh.

        The counts stay the reference: a board that did not reset goes on
        counting, and the first ENC after the reconnect covers the motion of
        the outage (a reset says READY, or the clock sees micros() restart).
        """
        self._pending = None
        self._odom_fresh = True

    def reset_pose(self, pose: Pose2D | None = None, at: float | None = None) -> None:
        """Jump to pose (origin by default) at host monotonic time at; counts and stamps go on.

        Motion sampled before ``at`` but read after it happened before the
        jump: the next sample keeps only the share of its interval after ``at``.
        """
        self.pose = pose if pose is not None else Pose2D()
        self._pose_at_ref = self.pose
        self.covariance.reset()
        self._reset_at = at

    def on_event(self, event, read_at: float) -> OdometrySample | None:
        """Take any firmware event read at host monotonic read_at; return what to publish."""
        handler = self._HANDLERS.get(type(event))
        return handler(self, event, read_at) if handler is not None else None

    def odom(self, odom: Odom, read_at: float) -> OdometrySample | None:
        """Take an ODOM line (read at host monotonic read_at); it waits for its ENC."""
        if self.source != 'odom':
            return None
        sample = self._flush_pending() if self._pending is not None else None
        vx, vy, wz = wire_to_twist(odom.vx_mm_s, odom.vy_mm_s, odom.wz_mrad_s)
        self._pending = _PendingOdom(Twist2D(vx, vy, wz), read_at, odom_line_bytes(odom),
                                     self._odom_fresh)
        self._odom_fresh = False
        return sample

    def enc(self, enc: Enc, read_at: float) -> OdometrySample | None:
        """Take an ENC line read at host monotonic read_at; return the sample to publish."""
        line_bytes = enc_line_bytes(enc)
        if self._pending is not None:
            line_bytes += self._pending.line_bytes  # sent right before it, same tick
        restarts = self.clock.restarts
        stamp = self.clock.observe(enc.t_us, read_at, line_bytes)
        if stamp is None:  # a t_us no clock explains: a garbled line; its counts are suspect
            self.counters['rejected_lines'] += 1
            return None
        if self.clock.restarts != restarts:
            # micros() restarted without a READY we saw: the firmware rebooted and
            # zeroed its counts at boot.
            self._zero_counts()
            self._ref_fw = None
        fw_s = self.clock.firmware_s
        if self._ref_fw is not None:
            span = fw_s - self._ref_fw
        else:  # first sample of a clock epoch: the host's interval
            span = stamp - self._ref_stamp if self._ref_stamp is not None else None
        return self._counts(enc.counts, stamp, fw_s, span, 'enc')

    def test_counts(self, test, read_at: float) -> OdometrySample | None:
        """Take a TEST line (TMOTOR); stamped from its read time (it has no t_us)."""
        text = 'TEST,%s,pwm:%d,FL:%d,FR:%d,RL:%d,RR:%d' % (test.wheel, test.pwm, *test.counts)
        stamp = read_at - line_time_s(len(text) + 2, self.baud)
        span = None
        if self._ref_stamp is not None:
            # Lines leave on the 50 ms telemetry grid: snap the host interval to it.
            span = max(1, round((stamp - self._ref_stamp) / self.period_s)) * self.period_s
        return self._counts(test.counts, stamp, None, span, 'test')

    def flush(self, now: float) -> OdometrySample | None:
        """Integrate an ODOM whose ENC did not follow within ODOM_PAIR_WAIT_S (call often)."""
        if self._pending is not None and now - self._pending.read_at > ODOM_PAIR_WAIT_S:
            return self._flush_pending()
        return None

    def hold(self, now: float) -> OdometrySample | None:
        """Return the held pose at now with zero twist, or None: nothing to hold yet.

        Call it while nothing streams (IDLE, ERROR). Only a pose the counts showed at
        rest is held, HOLD_AFTER_PERIODS after its sample: the firmware sends ENC within a
        period of any wheel turning (protocol.md 9.3), so that pose is still right.
        After counts that moved, the next line is owed (braking, or the rest tick);
        a hold then would guess zero twist, and the late lines, stamped before it,
        would come out with moving twist stamped after it (stamps never go back).
        """
        if not self.at_rest or now - self.last_measured <= HOLD_AFTER_PERIODS * self.period_s:
            return None
        self.twist = Twist2D()
        self._wheel_velocities = (0.0, 0.0, 0.0, 0.0)
        return self._sample(now, 'hold')

    def figures(self) -> dict:
        """Return the counters and the clock filter's state (for diagnostics)."""
        figures = dict(self.counters)
        clock = self.clock
        figures.update(clock_restarts=clock.restarts, clock_steps=clock.steps,
                       clock_outliers=clock.outliers,
                       clock_drift_ppm=round(clock.drift * 1e6, 1))
        return figures

    # ---- internals -------------------------------------------------------------------

    @property
    def wheel_positions(self) -> tuple[float, ...]:
        """Return the wheel angles (rad), continuous across ENC_RESET and READY."""
        counts = self._ref if self._ref is not None else (0, 0, 0, 0)
        return tuple((o + c) * self.rad_per_tick for o, c in zip(self._offsets, counts))

    def _zero_counts(self) -> None:
        self.counters['count_resets'] += 1
        if self._ref is not None:
            self._offsets = [o + c for o, c in zip(self._offsets, self._ref)]
        self._ref = (0, 0, 0, 0)
        self._suspect = None
        self._since_ref = (0.0, 0.0, 0.0)
        self._provisional_s = 0.0
        self._pending = None
        self._odom_fresh = True

    def _sample(self, stamp: float, kind: str) -> OdometrySample:
        # Stamps never go backwards (the envelope may settle lower by a fraction of a ms).
        stamp = max(stamp, self.last_stamp)
        self.last_stamp = stamp
        if kind != 'hold':
            self.last_measured = stamp
        return OdometrySample(stamp, self.pose, self.twist, self.wheel_positions,
                              self._wheel_velocities, kind, self.covariance.matrix)

    def _integrate(self, displacement) -> None:
        # The pose takes the share after a reset_pose (_keep); ref accounting takes all.
        self.pose = integrate_displacement(self.pose, *(d * self._keep for d in displacement))
        self._since_ref = tuple(a + b for a, b in zip(self._since_ref, displacement))

    def _share_after_reset(self, stamp: float) -> float:
        at = self._reset_at
        if at is None:
            return 1.0
        if stamp <= at:
            return 0.0  # all of it before the jump; the next sample may still span it
        self._reset_at = None
        if self._zeroed_read_at is not None and self._zeroed_read_at > at:
            return 1.0  # counts zeroed after the jump (a move started): all of it is after
        if self._ref_stamp is None:
            return 1.0
        # Counts that changed after a rest changed within the last period: the firmware
        # streams ENC every period while a wheel turns (protocol.md 9.3).
        start = max(self._ref_stamp, stamp - RATE_SPAN_PERIODS * self.period_s)
        if start >= at:
            return 1.0
        return (stamp - at) / (stamp - start)

    def _flush_pending(self) -> OdometrySample:
        pending, self._pending = self._pending, None
        # Provisional: over the nominal period; the next count sample corrects it.
        t = pending.twist
        self._integrate((t.vx * self.period_s, t.vy * self.period_s, t.wz * self.period_s))
        self._provisional_s += self.period_s
        self._fresh_since_ref = self._fresh_since_ref or pending.fresh
        self.twist = t
        self.counters['unpaired_odom'] += 1
        stamp = (self._ref_stamp + self.period_s if self._ref_stamp is not None
                 else pending.read_at)
        return self._sample(stamp, 'odom-unpaired')

    def _plausible(self, counts, reference, span) -> bool:
        if not any(counts) and any(reference):
            return False  # counts zeroed without an ENC_RESET we saw
        seconds = span if span is not None else 2.0
        limit = self.max_ticks_per_s * max(seconds, self.period_s) + self.slack_ticks
        return all(abs(_signed32(c - r)) <= limit for c, r in zip(counts, reference))

    def _counts(self, counts, stamp, fw_s, span, kind) -> OdometrySample | None:
        counts = tuple(int(c) for c in counts)
        previous = self._ref
        deltas = None
        if previous is not None:
            if not self._plausible(counts, previous, span):
                # A jump no wheel makes: a garbled line (dropped: the next counts cover
                # its period), or counts reset behind our back, which the next line
                # confirms by following this one.
                candidate, self._suspect = self._suspect, counts
                if candidate is None or not self._plausible(counts, candidate, self.period_s):
                    self.counters['rejected_lines'] += 1
                    return None
                self.counters['rebaselines'] += 1
                self._offsets = [o + p - c for o, p, c in zip(self._offsets, previous, counts)]
                self.counters['rejected_lines'] -= 1  # the candidate was the first of them
            else:
                deltas = tuple(_signed32(c - p) for c, p in zip(counts, previous))
        self._suspect = None
        pending, self._pending = self._pending, None
        if deltas is None:
            self.twist = pending.twist if pending is not None else Twist2D()
            self._wheel_velocities = (0.0, 0.0, 0.0, 0.0)
        else:
            self._keep = self._share_after_reset(stamp)
            try:
                kind = self._consume(deltas, span, pending, kind)
            finally:
                self._keep = 1.0
        self._ref, self._ref_fw, self._ref_stamp = counts, fw_s, stamp
        self._pose_at_ref = self.pose
        self._since_ref = (0.0, 0.0, 0.0)
        self._provisional_s = 0.0
        self._fresh_since_ref = False
        return self._sample(stamp, kind)

    def _consume(self, deltas, span, pending, kind) -> str:
        meters = [d / self.ticks_per_meter for d in deltas]
        wheels = mecanum_forward(*meters, k=self.k)
        try:
            return self._integrate_interval(deltas, wheels, span, pending, kind)
        finally:
            # The uncertainty grows by what the counts measured, wherever the pose got it.
            start = self._pose_at_ref
            self.covariance.add_step(start.theta, wheels,
                                     (self.pose.x - start.x, self.pose.y - start.y),
                                     self._keep)

    def _integrate_interval(self, deltas, wheels, span, pending, kind) -> str:
        self.at_rest = not any(deltas)
        # A rate over a few periods (a line or two lost) is still the recent velocity; one
        # over longer (a 1 Hz idle ENC) is a mean over the past, not the velocity now.
        current = span is not None and 0 < span <= RATE_SPAN_PERIODS * self.period_s
        self._wheel_velocities = (tuple(d * self.rad_per_tick / span for d in deltas)
                                  if current else (0.0, 0.0, 0.0, 0.0))
        if pending is not None and kind == 'enc' and self._odom_covers(pending, span):
            t = pending.twist
            dt = span - self._provisional_s
            self._integrate((t.vx * dt, t.vy * dt, t.wz * dt))
            self.counters['odom_periods'] += 1
            residual = [w - s for w, s in zip(wheels, self._since_ref)]
            if any(abs(r) > ODOM_ROUNDING * span * 1.001 + 1e-9 for r in residual):
                # More motion than ODOM's rounding explains: fill it from the counts.
                self._integrate(residual)
                self.counters['uncovered'] += 1
            self.twist = t
            return 'odom'
        # The counts fill what no ODOM covered (minus what was integrated since ref).
        self._integrate([w - s for w, s in zip(wheels, self._since_ref)])
        self.counters['count_fills'] += 1
        if pending is not None:
            self.twist = pending.twist  # VELOCITY: the firmware's own measurement
        elif current:
            self.twist = Twist2D(wheels[0] / span, wheels[1] / span, wheels[2] / span)
        else:
            self.twist = Twist2D()
        return kind

    def _odom_covers(self, pending, span) -> bool:
        # The ODOM's interval starts at ref's sample only in a running stream: not
        # after a first VEL, a reset or a reconnect, and not across a lost tick.
        if pending.fresh or self._fresh_since_ref or span is None:
            return False
        return 0.5 * self.period_s <= span - self._provisional_s <= 1.5 * self.period_s

    _HANDLERS = {
        Odom: odom,
        Enc: enc,
        TestTelemetry: test_counts,
        EncReset: lambda self, _event, read_at: self.enc_reset(read_at),
        Ready: lambda self, _event, read_at: self.firmware_reset(read_at),
        Ok: lambda self, _event, _read_at: self.velocity_started(),
    }

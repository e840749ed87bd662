"""Pure odometry integrators for mecbot (no ROS, no I/O).

* :func:`integrate_twist` advances a planar pose by a body twist held
  constant over a step, using the exact SE(2) exponential (the robot follows
  a circular arc, or a line when wz = 0), not an Euler step.
* :class:`OdometryIntegrator` turns the firmware's ODOM lines into a pose.
* :class:`EncoderOdometry` does the same from ENC tick counts and ``t_us``.
* :class:`WheelStates` gives continuous wheel angles and rates for joint states.

Which twist applies over which interval (ODOM)
----------------------------------------------
The firmware prints ``ODOM`` every 50 ms of its own clock; each line is the
mean body velocity over the 50 ms period that just ended. So each ODOM's own
twist is integrated at once, over the period it describes:

* ``dt_mode='nominal'`` (default): over the firmware's 50 ms. Host-side
  jitter (USB, scheduling, a simulator that runs slower than real time) then
  does not distort distance; a lost line loses 50 ms of motion.
* ``dt_mode='host'``: over the host interval since the previous ODOM,
  clipped to ``max_gap_s``; an interval beyond it (stream paused: VEL mode
  ended, link lost) or the first ODOM after a reset uses the nominal period,
  because a line never describes more than its own 50 ms.

Integrating the *previous* twist until the next arrival would lag by one
period and apply each average to the wrong interval.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

from .protocol import (
    Enc, ENCODER_CPR, KINEMATIC_K_M, mecanum_forward, Odom, ODOM_PERIOD_S, TICKS_PER_METER,
    wire_to_twist,
)

_UINT32_MOD = 2 ** 32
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


class OdometryIntegrator:
    """Pose from the firmware's ODOM lines (see the module docstring for timing)."""

    def __init__(self, nominal_period_s: float = ODOM_PERIOD_S, max_gap_s: float = 0.2,
                 dt_mode: str = 'nominal'):
        """Create an integrator at the origin; dt_mode is 'nominal' or 'host'."""
        if dt_mode not in ('nominal', 'host'):
            raise ValueError("dt_mode must be 'nominal' or 'host', got %r" % (dt_mode,))
        if not nominal_period_s > 0 or not max_gap_s >= nominal_period_s:
            raise ValueError('need 0 < nominal_period_s <= max_gap_s')
        self.nominal_period_s = nominal_period_s
        self.max_gap_s = max_gap_s
        self.dt_mode = dt_mode
        self.reset()

    def reset(self, pose: Pose2D | None = None) -> None:
        """Set the pose (origin by default), zero the twist, forget the last stamp."""
        self.pose = pose if pose is not None else Pose2D()
        self.twist = Twist2D()
        self.last_stamp: float | None = None
        self.updates = 0
        self.gaps = 0

    def clear_twist(self) -> None:
        """Zero the reported twist (ODOM stopped: VEL mode ended) keeping the pose."""
        self.twist = Twist2D()

    def update_from_odom(self, odom, stamp_s: float) -> Pose2D:
        """Integrate one ODOM (an Odom event or (vx mm/s, vy mm/s, wz mrad/s)).

        stamp_s is the host time of arrival in seconds (any monotonic clock).
        Returns the new pose.
        """
        values = (odom.vx_mm_s, odom.vy_mm_s, odom.wz_mrad_s) if isinstance(odom, Odom) \
            else tuple(odom)
        vx, vy, wz = wire_to_twist(*values)
        dt = self._interval(stamp_s)
        self.twist = Twist2D(vx, vy, wz)
        self.pose = integrate_twist(self.pose, vx, vy, wz, dt)
        self.updates += 1
        return self.pose

    def _interval(self, stamp_s: float) -> float:
        previous, self.last_stamp = self.last_stamp, stamp_s
        if self.dt_mode == 'nominal' or previous is None:
            return self.nominal_period_s
        elapsed = stamp_s - previous
        if elapsed > self.max_gap_s:
            self.gaps += 1
            return self.nominal_period_s
        return max(0.0, elapsed)


def _signed32(value: int) -> int:
    return (value + 2 ** 31) % _INT32_MOD - 2 ** 31


class _CountTracker:
    """Turn successive ENC samples into per-wheel tick deltas and a time step.

    Handles the uint32 wrap of t_us, int32 wrap of counts, announced resets
    (``reset_counts``) and unannounced backward jumps (re-baseline, counted).
    """

    def __init__(self, max_ticks_per_s: float, slack_ticks: int):
        self.max_ticks_per_s = max_ticks_per_s
        self.slack_ticks = slack_ticks
        self.counts: tuple[int, ...] | None = None
        self.t_us: int | None = None
        self.rebaselines = 0
        self.samples = 0

    def reset_counts(self) -> None:
        # The firmware zeroed the counts; motion since the last sample is lost.
        if self.counts is not None:
            self.counts = (0, 0, 0, 0)

    def step(self, counts: Sequence[int], t_us: int):
        """Return (deltas or None when re-baselined/first, dt_s or None)."""
        counts = tuple(int(c) for c in counts)
        if len(counts) != 4:
            raise ValueError('need four counts, got %r' % (counts,))
        previous, previous_t = self.counts, self.t_us
        self.counts, self.t_us = counts, int(t_us) % _UINT32_MOD
        self.samples += 1
        if previous is None:
            return None, None
        dt_s = ((self.t_us - previous_t) % _UINT32_MOD) / 1e6
        deltas = tuple(_signed32(c - p) for c, p in zip(counts, previous))
        if self._implausible(previous, counts, deltas, dt_s):
            self.rebaselines += 1
            return None, dt_s
        return deltas, dt_s

    def _implausible(self, previous, counts, deltas, dt_s) -> bool:
        if not any(counts) and any(previous):
            return True  # an ENC_RESET we were not told about
        limit = self.max_ticks_per_s * min(dt_s, 2.0) + self.slack_ticks
        return any(abs(d) > limit for d in deltas)


class EncoderOdometry:
    """Pose from ENC tick counts: wheel deltas -> mecanum forward kinematics -> exact arc.

    Call :meth:`reset_counts` on every ``ENC_RESET``. A jump no wheel could
    make (faster than ``max_wheel_speed_m_s`` plus ``slack_ticks``), or all
    counts dropping to zero unannounced, re-baselines without motion and is
    counted in ``rebaselines``.
    """

    def __init__(self, ticks_per_meter: float = TICKS_PER_METER, k: float = KINEMATIC_K_M,
                 max_wheel_speed_m_s: float = 1.5, slack_ticks: int = 1000):
        """Create an encoder odometry at the origin."""
        if not ticks_per_meter > 0 or not k > 0:
            raise ValueError('ticks_per_meter and k must be positive')
        self.ticks_per_meter = ticks_per_meter
        self.k = k
        self._tracker = _CountTracker(max_wheel_speed_m_s * ticks_per_meter, slack_ticks)
        self.pose = Pose2D()
        self.twist = Twist2D()

    @property
    def rebaselines(self) -> int:
        """Return how many samples were discarded as implausible jumps."""
        return self._tracker.rebaselines

    def reset(self, pose: Pose2D | None = None) -> None:
        """Set the pose (origin by default); keeps the count baseline."""
        self.pose = pose if pose is not None else Pose2D()
        self.twist = Twist2D()

    def reset_counts(self) -> None:
        """Tell the integrator the firmware zeroed the counts (ENC_RESET)."""
        self._tracker.reset_counts()

    def update(self, enc, t_us: int | None = None) -> Pose2D:
        """Integrate one sample: an Enc event, or four counts (FL, FR, RL, RR) and t_us."""
        counts, t_us = _counts_and_time(enc, t_us)
        deltas, dt_s = self._tracker.step(counts, t_us)
        if deltas is None:
            return self.pose
        meters = [d / self.ticks_per_meter for d in deltas]
        dx, dy, dtheta = mecanum_forward(*meters, k=self.k)
        self.pose = integrate_displacement(self.pose, dx, dy, dtheta)
        if dt_s:
            self.twist = Twist2D(dx / dt_s, dy / dt_s, dtheta / dt_s)
        return self.pose


class WheelStates:
    """Continuous wheel angles (rad) across ENC_RESET and wheel rates (rad/s).

    Positions are kept continuous by an offset per wheel: on ``reset_counts``
    the last counts are folded into it. Rates come from tick deltas over the
    firmware's ``t_us`` (wrap-around handled); they keep their last value when
    a sample cannot give one (first sample, same t_us, re-baseline).
    """

    def __init__(self, ticks_per_rev: int = ENCODER_CPR, max_wheel_speed_m_s: float = 1.5,
                 slack_ticks: int = 1000):
        """Create wheel states at angle zero."""
        self.rad_per_tick = 2.0 * math.pi / ticks_per_rev
        self._tracker = _CountTracker(max_wheel_speed_m_s * TICKS_PER_METER, slack_ticks)
        self._offsets = [0, 0, 0, 0]
        self.positions: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        self.velocities: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)

    @property
    def rebaselines(self) -> int:
        """Return how many samples were treated as unannounced count jumps."""
        return self._tracker.rebaselines

    def reset_counts(self) -> None:
        """Tell the tracker the firmware zeroed the counts (ENC_RESET)."""
        if self._tracker.counts is not None:
            self._offsets = [o + c for o, c in zip(self._offsets, self._tracker.counts)]
        self._tracker.reset_counts()

    def update(self, enc, t_us: int | None = None):
        """Take one sample; return (positions rad, velocities rad/s), FL, FR, RL, RR."""
        counts, t_us = _counts_and_time(enc, t_us)
        previous = self._tracker.counts
        deltas, dt_s = self._tracker.step(counts, t_us)
        if previous is not None and deltas is None:
            # Re-baseline: shift the offsets so the positions do not jump.
            self._offsets = [o + p - c for o, p, c in zip(self._offsets, previous, counts)]
        elif deltas is not None and dt_s:
            self.velocities = tuple(d * self.rad_per_tick / dt_s for d in deltas)
        self.positions = tuple((o + c) * self.rad_per_tick
                               for o, c in zip(self._offsets, counts))
        return self.positions, self.velocities


def _counts_and_time(enc, t_us):
    if isinstance(enc, Enc):
        return enc.counts, enc.t_us
    if t_us is None:
        raise ValueError('t_us is required with raw counts')
    return tuple(enc), t_us

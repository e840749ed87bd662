"""Tests for ros2_mecbot.odometry against closed-form motions."""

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


# ---- OdometryIntegrator --------------------------------------------------------

def test_odom_integrator_nominal_period():
    integ = o.OdometryIntegrator()
    t = 100.0
    for i in range(40):  # 2 s of 20 Hz ODOM at 300 mm/s forward, 750 mrad/s
        t += 0.05 + (0.03 if i % 2 else -0.03)  # host jitter must not matter
        integ.update_from_odom(p.Odom(300, 0, 750), t)
    r, angle = 0.3 / 0.75, 0.75 * 2.0
    approx_pose(integ.pose, r * math.sin(angle), r * (1 - math.cos(angle)), angle)
    assert integ.twist == o.Twist2D(0.3, 0.0, 0.75)
    assert integ.updates == 40


def test_odom_integrator_host_mode_uses_measured_interval_and_clips_gaps():
    integ = o.OdometryIntegrator(dt_mode='host', max_gap_s=0.2)
    integ.update_from_odom((100, 0, 0), 10.0)     # first: nominal 0.05 s
    integ.update_from_odom((100, 0, 0), 10.1)     # 0.1 s measured
    integ.update_from_odom((100, 0, 0), 15.0)     # gap: nominal 0.05 s
    integ.update_from_odom((100, 0, 0), 14.0)     # clock went back: nothing
    approx_pose(integ.pose, 0.1 * (0.05 + 0.1 + 0.05), 0.0, 0.0)
    assert integ.gaps == 1


def test_odom_integrator_reset_and_clear_twist():
    integ = o.OdometryIntegrator()
    integ.update_from_odom(p.Odom(200, 100, 0), 1.0)
    assert integ.pose != o.Pose2D()
    integ.clear_twist()
    assert integ.twist == o.Twist2D()
    integ.reset(o.Pose2D(1.0, 2.0, 0.5))
    assert integ.pose == o.Pose2D(1.0, 2.0, 0.5)
    assert integ.last_stamp is None


def test_odom_integrator_rejects_bad_mode():
    with pytest.raises(ValueError):
        o.OdometryIntegrator(dt_mode='euler')


# ---- EncoderOdometry --------------------------------------------------------------

def wheel_ticks(vx, vy, wz, t):
    """Cumulative ticks per wheel after moving with a body twist for t seconds."""
    return [w * t * TPM for w in p.mecanum_inverse(vx, vy, wz, k=K)]


def feed_motion(odo, vx, vy, wz, duration, period=0.05, t0_us=0, base=(0, 0, 0, 0)):
    steps = round(duration / period)
    for i in range(steps + 1):
        t = i * period
        counts = [round(b + c) for b, c in zip(base, wheel_ticks(vx, vy, wz, t))]
        odo.update(counts, (t0_us + round(t * 1e6)) % 2 ** 32)
    return odo.pose


def test_encoder_straight_line():
    odo = o.EncoderOdometry()
    pose = feed_motion(odo, 0.2, 0.0, 0.0, 5.0)
    approx_pose(pose, 1.0, 0.0, 0.0, abs_tol=1e-4)  # 1 tick = 58 um
    assert odo.twist.vx == pytest.approx(0.2, abs=1e-3)


def test_encoder_pure_rotation():
    odo = o.EncoderOdometry()
    pose = feed_motion(odo, 0.0, 0.0, 1.0, 3.0)
    approx_pose(pose, 0.0, 0.0, 3.0, abs_tol=1e-3)


def test_encoder_circle_arc():
    odo = o.EncoderOdometry()
    vx, wz, t = 0.25, 0.5, 4.0
    pose = feed_motion(odo, vx, 0.0, wz, t)
    r, angle = vx / wz, wz * t
    approx_pose(pose, r * math.sin(angle), r * (1 - math.cos(angle)), angle, abs_tol=1e-3)


def test_encoder_strafe_while_rotating():
    odo = o.EncoderOdometry()
    vy, wz, t = 0.2, 0.5, 2.0
    pose = feed_motion(odo, 0.0, vy, wz, t)
    r, angle = vy / wz, wz * t
    approx_pose(pose, -r * (1 - math.cos(angle)), r * math.sin(angle), angle, abs_tol=1e-3)


def test_encoder_t_us_wrap_around():
    odo = o.EncoderOdometry()
    start = 2 ** 32 - 1_000_000  # wraps 1 s into a 2 s motion
    feed_motion(odo, 0.3, 0.0, 0.0, 2.0, t0_us=start)
    approx_pose(odo.pose, 0.6, 0.0, 0.0, abs_tol=1e-4)
    assert odo.twist.vx == pytest.approx(0.3, abs=2e-3)
    assert odo.rebaselines == 0


def test_encoder_count_int32_wrap():
    odo = o.EncoderOdometry()
    top = 2 ** 31 - 100
    odo.update([top] * 4, 0)
    odo.update([-(2 ** 31) + 100] * 4, 50_000)  # +200 ticks across the wrap
    approx_pose(odo.pose, 200 / TPM, 0.0, 0.0)


def test_encoder_enc_reset_announced_keeps_pose():
    odo = o.EncoderOdometry()
    feed_motion(odo, 0.2, 0.0, 0.0, 1.0)       # 0.2 m, counts ~3438
    odo.reset_counts()                          # firmware printed ENC_RESET
    feed_motion(odo, 0.2, 0.0, 0.0, 1.0, t0_us=1_050_000)  # counts restart at 0
    approx_pose(odo.pose, 0.4, 0.0, 0.0, abs_tol=1e-4)
    assert odo.rebaselines == 0


def test_encoder_unannounced_backward_jump_rebaselines():
    odo = o.EncoderOdometry()
    odo.update([20000, 20000, 20000, 20000], 0)
    odo.update([500, 500, 500, 500], 50_000)   # impossible -19500 ticks in 50 ms
    approx_pose(odo.pose, 0.0, 0.0, 0.0)
    odo.update([600, 600, 600, 600], 100_000)
    approx_pose(odo.pose, 100 / TPM, 0.0, 0.0)
    odo.update([0, 0, 0, 0], 150_000)          # drop to zero without ENC_RESET
    approx_pose(odo.pose, 100 / TPM, 0.0, 0.0)
    assert odo.rebaselines == 2


def test_encoder_accepts_enc_events():
    odo = o.EncoderOdometry()
    odo.update(p.parse_line('ENC,FL:0,FR:0,RL:0,RR:0,t_us:0'))
    odo.update(p.parse_line('ENC,FL:1719,FR:1719,RL:1719,RR:1719,t_us:500000'))
    approx_pose(odo.pose, 1719 / TPM, 0.0, 0.0)
    with pytest.raises(ValueError):
        odo.update([1, 2, 3, 4])


# ---- WheelStates ------------------------------------------------------------------

def test_wheel_states_positions_and_velocities():
    wheels = o.WheelStates()
    wheels.update([0, 0, 0, 0], 0)
    pos, vel = wheels.update([4320, -2160, 1080, 0], 1_000_000)
    assert pos == pytest.approx((2 * math.pi, -math.pi, math.pi / 2, 0.0))
    assert vel == pytest.approx((2 * math.pi, -math.pi, math.pi / 2, 0.0))


def test_wheel_states_continuous_across_enc_reset():
    wheels = o.WheelStates()
    wheels.update([0, 0, 0, 0], 0)
    wheels.update([1000, 1000, 1000, 1000], 50_000)
    before = wheels.positions
    wheels.reset_counts()
    pos, vel = wheels.update([100, 100, 100, 100], 100_000)
    step = 2 * math.pi / 4320
    assert pos == pytest.approx(tuple(b + 100 * step for b in before))
    assert vel == pytest.approx((100 * step / 0.05,) * 4)


def test_wheel_states_unannounced_reset_no_jump_and_wrap():
    wheels = o.WheelStates()
    wheels.update([3000, 3000, 3000, 3000], 2 ** 32 - 25_000)
    before = wheels.positions
    pos, _ = wheels.update([0, 0, 0, 0], 25_000)
    assert pos == pytest.approx(before)
    pos, vel = wheels.update([50, 50, 50, 50], 75_000)  # dt 50 ms
    step = 2 * math.pi / 4320
    assert pos == pytest.approx(tuple(b + 50 * step for b in before))
    assert vel == pytest.approx((50 * step / 0.05,) * 4)
    assert wheels.rebaselines == 1

"""Odometry against the simulated robot's ground truth: the scenarios of issue 13.

The scenarios and their figures come from ``harness.bench.odometry`` (the
benchmark prints the same ones for both sources); this file asserts them.

The simulator's truth is physics (a rigid body on mecanum rollers with
creep, DC motors), so its pose is *not* the kinematics of its encoder
counts. Each figure therefore has two references:

* the **wheel reference**, the true wheel travel through the ideal mecanum
  kinematics: no wheel odometry can do better, so the distance to it is the
  driver's own error (counts lost, counted twice, stamped wrong);
* the **true pose**; its distance to the wheel reference is the slip the
  physics produced in that run, which no wheel odometry can see.

The issue's target, |odom - truth| <= 1.5 mm + 0.05 % of the path, is
asserted against the wheel reference. Against the true pose with that run's
slip added it would follow from that by the triangle inequality (slip is
d(wheel reference, truth)), so it is printed, not asserted. 1.5 mm covers
the encoder quantisation (under one tick per wheel: 1/17.19 mm = 0.06 mm)
and ODOM's rounding (0.5 mm/s per axis and period: at most 0.5 mm per second
of VELOCITY). A firmware reset adds what
the firmware never reported (the counts it zeroed while the wheels turned),
measured from the truth log.
"""

import math

import pytest

from conftest import needs_sim, ODOM_LATENCY_S
from harness.bench import odometry as scenarios

pytestmark = needs_sim
# serial: stamps are judged against the simulator clock, which a loaded host makes
# wander (those checks then skip), and the scenarios start on wall-clock sleeps.
serial = pytest.mark.serial

TARGET_FIXED_M = 0.0015        # issue 13: 1.5 mm ...
TARGET_PATH_FRACTION = 0.0005  # ... + 0.05 % of the path
STRICT_TARGET_M = 0.005        # error at the stamp itself, at 0.3 m/s
TWIST_AT_REST_S = 0.1          # /odom twist zero within 0.1 s of the true rest
# The timing checks (at the stamp, twist at rest) compare stamps with the simulator's
# clock. A simulator on a loaded host falls behind real time and catches up (up to
# 250 ms), so its firmware clock is not steady and a stamp cannot be judged finer than
# that wander. Judged when the wander stays under 5 ms (1.5 mm at 0.3 m/s), seen both
# by control round trips and by the simulator's own pacing (a stall it caught up
# between two round trips shows only there: the truth's behind_s).
WANDER_LIMIT_S = 0.005
# The driver's stamps are also late by the floor of its clock filter: how late it read
# the quickest line in the filter's window (read_late; harness.bench.odometry). Judged
# while that stays within scenarios.READ_LATE_LIMIT_S (5 ms, 1.5 mm at 0.3 m/s). So the
# 5 mm at the stamp is 1.5 mm for counts and rounding (above) + 1.5 mm wander + 1.5 mm
# read floor + 0.45 mm for mapping stamps to sim time (half a 3 ms round trip).


def target(path_m):
    """Return the issue's bound for a path of path_m metres."""
    return TARGET_FIXED_M + TARGET_PATH_FRACTION * path_m


def report(r):
    print('%s (%s): path %.3f m, final |odom - wheel ref| %.2f mm, |odom - truth| %.2f mm '
          '(slip %.2f mm, lost %.2f mm), target %.2f mm; strict all %.2f mm%s%s'
          % (r['name'], r['source'], r['path'], r['final_wheel'] * 1e3, r['final_true'] * 1e3,
             r['slip'] * 1e3, r['lost'] * 1e3, target(r['path']) * 1e3, r['strict_all'] * 1e3,
             ', at 0.3 m/s %.2f mm' % (r['strict_drive'] * 1e3) if 'strict_drive' in r else '',
             ', twist 0 after %.3f s' % r['twist_zero_after'] if 'twist_zero_after' in r
             else ''))
    print('  clocks: %r; sim clock wander %.1f ms, driver reads late by %.1f ms'
          % (r['clock'], r['sim_wander'] * 1e3, r['read_late'] * 1e3))


def check_final(r):
    report(r)
    # Every tick once, none skipped (lost: what the firmware never reported). Against
    # the true pose: printed only (report), it follows from this one plus the slip.
    assert r['final_wheel'] <= target(r['path']) + r['lost']


def timing_judged(r):
    """Return True when both clocks were steady and the reads prompt enough to judge stamps."""
    return (r['sim_wander'] <= WANDER_LIMIT_S
            and r['read_late'] <= scenarios.READ_LATE_LIMIT_S)


def skip_unjudged_timing(r):
    if not timing_judged(r):
        pytest.skip('accounting checked; timing not judged: the simulator clock wandered '
                    '%.1f ms from real time, the driver read its quickest line %.1f ms '
                    'late (host load %s)' % (r['sim_wander'] * 1e3, r['read_late'] * 1e3,
                                             r['clock']))


def check_twist_at_rest(r, rig):
    """/odom twist zero after the true rest: at the stamp, or on the simulator's clock."""
    assert r['rest'] is not None, 'the robot never came to rest'
    if timing_judged(r):
        # Motion above one tick per 50 ms period (1.16 mm/s, 1.45 mrad/s) after the rest.
        assert r['twist_zero_after'] <= TWIST_AT_REST_S
        return
    # The simulator's clock wandered, so stamps cannot be mapped to sim time finely.
    # Bound each /odom's line on the simulator's own clock instead: the firmware sent
    # it no later than its receipt here and no earlier than ODOM_LATENCY_S before it,
    # and a control-socket round trip that ended before a wall time read a sim time
    # no later than the sim time then. So a message received at wall w whose line
    # surely came TWIST_AT_REST_S after the rest (sim time before w - ODOM_LATENCY_S
    # at least rest + TWIST_AT_REST_S) must show no motion.

    def sim_at_least(wall):
        return max((t for m, t, rtt in rig.clock.samples if m + rtt / 2.0 <= wall),
                   default=-math.inf)
    late_moving = [
        sim_at_least(w - ODOM_LATENCY_S) - r['rest'] for w, msg in list(rig.odom)
        if sim_at_least(w - ODOM_LATENCY_S) >= r['rest'] + TWIST_AT_REST_S
        and (math.hypot(msg.twist.twist.linear.x, msg.twist.twist.linear.y)
             > scenarios.ONE_TICK_SPEED
             or abs(msg.twist.twist.angular.z) > scenarios.ONE_TICK_RATE)]
    assert not late_moving, '/odom twist not zero %.3f s (sim) after the true rest' % (
        max(late_moving))


@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    rig = scenarios.StopRig(tmp_path_factory.mktemp('odometry-truth'), 'odom')
    yield rig
    rig.close()


def check_deadman(r, rig):
    check_final(r)
    check_twist_at_rest(r, rig)
    skip_unjudged_timing(r)
    # At the stamp itself, while driving at 0.3 m/s and through the stop: the pose is
    # where the wheels were when the firmware read the counts (1 mm here is 3.3 ms).
    assert r['strict_drive'] <= STRICT_TARGET_M, r['strict_worst']
    assert r['strict_all'] <= STRICT_TARGET_M, r['strict_worst']


@serial
def test_deadman_stop_at_0_3_m_s(rig):
    check_deadman(scenarios.stop_deadman(rig), rig)


@serial
def test_stop_service_mid_strafe(rig):
    r = scenarios.stop_service_mid_strafe(rig)
    check_final(r)
    check_twist_at_rest(r, rig)
    skip_unjudged_timing(r)


@serial
def test_position_move(rig):
    r = scenarios.position_move(rig)
    check_final(r)
    assert r['path'] > 0.45  # FWD 8595 ticks: 500 mm


@serial
def test_move_preempting_velocity(rig):
    # The counts zeroed under the turning wheels are reported first (ENC before
    # ENC_RESET): nothing is lost, so no allowance beyond the bound.
    r = scenarios.move_preempting_velocity(rig)
    assert r['lost'] == 0.0
    check_final(r)
    check_twist_at_rest(r, rig)


@serial
def test_tmotor_run(rig):
    r = scenarios.tmotor_run(rig, seconds=1.0)
    check_final(r)
    # One wheel driving a mecanum robot mostly slips; what must be counted is its travel.
    assert r['wheel_path'] > 0.05


@serial
def test_firmware_reset_while_driving(rig):
    r = scenarios.firmware_reset_while_driving(rig)
    # The lost part: the last ENC before the reset to the boot's ENC_RESET, which
    # at 0.3 m/s is up to 50 ms of driving plus the boot (about 5 ms).
    assert 0 < r['lost_s'] < 0.2
    check_final(r)
    check_twist_at_rest(r, rig)
    skip_unjudged_timing(r)


def test_whole_calibration_farthest_point_and_end(tmp_path):
    # Not serial: every check here is on the firmware's (the simulator's) clock, so it
    # runs on its own rig beside other tests. In real time: the driver's clock filter
    # takes a firmware clock within 20 % of the host's (a real board's is within 0.5 %);
    # at three times real time a clean-clone run put the final pose 20 mm off.
    rig = scenarios.StopRig(tmp_path, 'odom')
    try:
        r = scenarios.whole_calibration(rig)
    finally:
        rig.close()
    check_final(r)
    print('calibration at its farthest point (%.2f m out): |odom - wheel ref| %.2f mm, '
          '|odom - truth| %.2f mm (slip %.2f mm), target %.2f mm'
          % (r['far_out'], r['far_wheel'] * 1e3, r['far_true'] * 1e3, r['far_slip'] * 1e3,
             target(r['far_path']) * 1e3))
    assert r['far_out'] > 1.0
    # ENC streams at 20 Hz (firmware time) during calibration: the nearest line is
    # within half a period of the farthest point; the pose the driver had once it
    # took that line is compared with the wheel reference at the line's own time.
    assert abs(r['far_gap']) <= scenarios.ODOM_PERIOD_S / 2 + 0.001
    assert r['far_wheel'] <= target(r['far_path'])  # (vs truth: printed, see the top)


@serial
def test_reconnect_during_a_move(tmp_path):
    r = scenarios.reconnect_during_move(tmp_path, 'odom')
    assert r['rebaselines'] == 0
    check_final(r)
    assert r['path'] > 0.15  # 1 s of the move before the outage, then the outage


@serial
def test_deadman_stop_encoders_source(tmp_path):
    rig = scenarios.StopRig(tmp_path, 'encoders')
    try:
        check_deadman(scenarios.stop_deadman(rig), rig)
    finally:
        rig.close()


@serial
def test_set_odometry_pose_is_a_jump_and_motion_goes_on_from_it(rig):
    import math
    from mecbot_interfaces.srv import SetOdometryPose
    rig.wait_rest()
    request = SetOdometryPose.Request(x=1.0, y=2.0, yaw=math.pi / 2)
    reply = rig.ros.call(SetOdometryPose, rig.ns + '/set_odometry_pose', request=request)
    assert reply is not None and reply.success, reply
    bad = rig.ros.call(SetOdometryPose, rig.ns + '/set_odometry_pose',
                       request=SetOdometryPose.Request(x=math.nan))
    assert bad is not None and not bad.success and 'finite' in bad.message
    t0 = rig.sim.truth()['t']
    n = len(rig.odom)
    scenarios.run_command(rig, scenarios.proto.move('FWD', 150, 1719))  # 100 mm, to DONE
    r = rig.finish('FWD after set_odometry_pose', t0, t0)
    report(r)
    pose = r['messages'][-1][1]
    # Heading pi/2: forward is +y. The move's true wheel travel, from (1, 2).
    travel = math.hypot(r['truth'].wheel[-1].x, r['truth'].wheel[-1].y)
    assert travel > 0.09
    assert pose.x == pytest.approx(1.0, abs=0.002)
    assert pose.y == pytest.approx(2.0 + travel, abs=target(travel))
    assert len(rig.odom) > n

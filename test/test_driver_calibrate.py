"""The calibration on the simulated robot: it owns the robot, reports progress, and cancels.

One whole calibration (about 38 s of real time), with cmd_vel at 0.2 m/s
published throughout and a move goal sent at its start (issue 19's check):
the driver writes nothing to the firmware while it calibrates (the bytes
the simulated UART receives are counted), the move goal, a second
calibration (service and action) and the wiring check are refused at once
with the reason, /odom and /diagnostics go on, the feedback walks through
the phases, and the result holds the values the firmware saved. Then a
cancel: STOP, ``CALIB,aborted``, the EEPROM untouched. And a wheel turned by
hand: no ENC after the STOP shows the rest, so no CALIB goes out.
"""

import time

from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
import pytest
from std_srvs.srv import Trigger

from conftest import min_streamed_odom, needs_sim, Teleop, wait_until
from ros2_mecbot.calibration import REST_TIMEOUT_S, STOP_TIMEOUT_S

pytestmark = needs_sim

Calibrate = pytest.importorskip('mecbot_interfaces.action').Calibrate
Move = pytest.importorskip('mecbot_interfaces.action').Move
CheckWiring = pytest.importorskip('mecbot_interfaces.srv').CheckWiring
PHASES = ['dead zone', 'forward', 'reverse', 'checking']
REFUSED_WITHIN_S = 1.0


def driver_values(diags):
    for _, msg in reversed(diags):
        for status in msg.status:
            if 'serial link and firmware' in status.name:
                return status, {kv.key: kv.value for kv in status.values}
    return None, {}


def rx_bytes(sim):
    return sim.stats()['uart']['rx_bytes']


def eeprom(sim):
    try:
        with open(sim.eeprom, 'rb') as f:
            return f.read()
    except FileNotFoundError:
        return b'\xff' * 1024  # never written: blank


class Goals:
    """Action goals from the probe node, with plain waiting calls."""

    def __init__(self, ros):
        from rclpy.action import ActionClient
        self.calibrate = ActionClient(ros.node, Calibrate, 'calibrate')
        self.move = ActionClient(ros.node, Move, 'move')
        for client in (self.calibrate, self.move):
            assert client.wait_for_server(timeout_sec=10.0)

    @staticmethod
    def send(client, goal):
        feedback = []
        sent = client.send_goal_async(goal, feedback_callback=lambda m: feedback.append(
            (time.monotonic(), m.feedback)))
        wait_until(sent.done, 5.0, 'goal response')
        handle = sent.result()
        handle.feedback = feedback
        handle.answered_at = time.monotonic()
        handle.result_future = handle.get_result_async() if handle.accepted else None
        return handle


def test_calibration_owns_the_robot_cmd_vel_and_a_move_goal_get_nothing_on_the_wire(
        ros, sim, driver):
    from ros2_mecbot import protocol as proto
    odom = ros.collect(Odometry, 'odom')
    diags = ros.collect(DiagnosticArray, '/diagnostics')
    goals = Goals(ros)
    # The UART's byte count when the driver reads CALIB,start and CALIB,saved. Waiters
    # are offered each line in order, so these run before the calibration's own waiter
    # learns that it ended (and lets cmd_vel drive again).
    rx_at = {}

    def note(event, _stop_reply):
        for kind, name in ((proto.CalibStart, 'start'), (proto.CalibSaved, 'saved')):
            if isinstance(event, kind):
                rx_at[name] = rx_bytes(sim)
        return 'saved' in rx_at
    watcher = driver.replies.expect(note)
    teleop = Teleop(ros).start(0.2)  # the operator's cmd_vel, published throughout
    try:
        wait_until(lambda: driver.firmware_state == 'velocity', 5.0, 'cmd_vel driving')
        calibration = goals.send(goals.calibrate, Calibrate.Goal())
        assert calibration.accepted, 'calibration refused while only cmd_vel drove'
        t_move = time.monotonic()
        move = goals.send(goals.move, Move.Goal(direction='FWD', distance=0.5, speed=0.2))
        assert not move.accepted, 'a move goal was accepted during the calibration'
        assert move.answered_at - t_move < REFUSED_WITHIN_S
        wait_until(lambda: calibration.feedback and calibration.feedback[-1][1].phase
                   == 'dead zone', 5.0, 'CALIB,start')
        t_start = time.monotonic()
        # Everything else is refused at once, with the reason.
        again = ros.call(Trigger, 'calibrate', timeout=5.0)
        assert again is not None and not again.success and 'already' in again.message
        second = goals.send(goals.calibrate, Calibrate.Goal())
        assert not second.accepted
        check = ros.call(CheckWiring, 'check_wiring', timeout=5.0,
                         request=CheckWiring.Request(stage='motors', duration=0.5))
        assert check is not None and not check.success and 'calibration' in check.message
        assert time.monotonic() - t_start < 3 * REFUSED_WITHIN_S
        n_odom, n_diag = len(odom), len(diags)
        s0 = sim.truth()['t']
        time.sleep(5.0)
        sim_s = sim.truth()['t'] - s0
        # One /odom per 20 Hz ENC of the firmware's (simulated) time (conftest, derived).
        assert len(odom) - n_odom >= min_streamed_odom(sim_s), \
            'odom stopped during calibration: %d in %.2f s of sim time' % (
                len(odom) - n_odom, sim_s)
        assert len(diags) - n_diag >= 3, 'diagnostics stopped during calibration'
        status, values = driver_values(diags)
        print('diagnostics during calibration:', status.message, values['owner'],
              values['owner for (s)'], values['last refusal'])
        assert values['owner'].startswith('calibration')
        assert float(values['owner for (s)']) > 4.0
        assert 'refused' in values['last refusal']
        wait_until(calibration.result_future.done, 60.0, 'calibration result')
        assert watcher.done()
        rx_during = rx_at['saved'] - rx_at['start']
        answer = calibration.result_future.result()
    finally:
        teleop.stop()
    print('calibration: %s %r; bytes the UART received while it ran: %d'
          % (answer.status, answer.result.message, rx_during))
    assert rx_during == 0, 'the driver wrote %d bytes to a calibrating firmware' % rx_during
    assert answer.status == GoalStatus.STATUS_SUCCEEDED and answer.result.success
    for key in ('dz', 'fwd', 'rev', 'FL', 'RR'):
        assert key in answer.result.message
    saved = answer.result.saved
    assert all(v > 0 for v in list(saved.dead_zone) + list(saved.forward_rate)
               + list(saved.reverse_rate)), saved
    # Feedback: the phases in order, progress rising to the end, values filling in.
    feedback = [f for _, f in calibration.feedback]
    phases = [p for i, p in enumerate(f.phase for f in feedback)
              if i == 0 or p != feedback[i - 1].phase]
    assert phases == PHASES, phases
    progress = [f.progress for f in feedback]
    assert all(b >= a for a, b in zip(progress, progress[1:])), 'progress went back'
    assert progress[0] < 0.05 and progress[-1] > 0.95, progress[::20]
    assert list(feedback[-1].values.forward_rate) == list(saved.forward_rate)
    # Halfway through the timeline is about halfway through the run.
    times = [t for t, _ in calibration.feedback]
    half = next(t for t, f in calibration.feedback if f.progress >= 0.5)
    assert 0.35 < (half - times[0]) / (times[-1] - times[0]) < 0.65
    # The values in use are the saved ones now.
    wait_until(lambda: driver_values(diags)[1].get('calibration') == 'measured', 3.0,
               'diagnostics: calibration measured')
    values = driver_values(diags)[1]
    assert int(values['calibration fwd FL']) == saved.forward_rate[0]


def test_cancel_aborts_calibration_eeprom_untouched(ros, sim, driver):
    goals = Goals(ros)
    time.sleep(0.5)
    before = eeprom(sim)
    calibration = goals.send(goals.calibrate, Calibrate.Goal())
    assert calibration.accepted
    wait_until(lambda: any(f.values.dead_zone[0] for _, f in calibration.feedback), 10.0,
               'the first dead zone')
    cancel = calibration.cancel_goal_async()
    wait_until(cancel.done, 3.0, 'cancel response')
    wait_until(calibration.result_future.done, 3.0, 'canceled result')
    answer = calibration.result_future.result()
    print('cancel: %s %r' % (answer.status, answer.result.message))
    assert answer.status == GoalStatus.STATUS_CANCELED and not answer.result.success
    assert 'CALIB,aborted' in answer.result.message and 'nothing saved' in answer.result.message
    wait_until(lambda: driver.firmware_state == 'idle', 3.0, 'idle after the abort')
    assert driver.arbiter.owner()[0] == 'idle'
    time.sleep(0.5)  # the simulator writes its EEPROM file within 0.2 s of a change
    assert eeprom(sim) == before, 'a canceled calibration changed the EEPROM'
    # The stop service aborts one too (the Trigger service's run this time).
    client = ros.probe.create_client(Trigger, 'calibrate')
    assert client.wait_for_service(timeout_sec=5.0)
    call = client.call_async(Trigger.Request())
    wait_until(lambda: driver.firmware_state == 'calibrating', 5.0, 'calibration 2')
    stopped = ros.call(Trigger, 'stop')
    assert stopped is not None and stopped.success
    wait_until(call.done, 5.0, 'aborted calibration returns')
    assert not call.result().success and 'aborted' in call.result().message
    assert 'STOP' in call.result().message
    wait_until(lambda: driver.firmware_state == 'idle', 3.0, 'idle after abort')


def test_a_wheel_that_never_rests_aborts_before_calib(ros, sim, driver):
    # A wheel turned by hand (40 counts/s: a count every 25 ms, so every ENC after the
    # STOP shows motion): the dead-zone scan would read it as turning at PWM 0. The
    # calibration must end without CALIB, the EEPROM untouched.
    from ros2_mecbot import protocol as proto
    goals = Goals(ros)
    time.sleep(0.5)
    before = eeprom(sim)
    started = driver.replies.expect(lambda e, _s: isinstance(e, proto.CalibStart))
    assert sim.control('hand FL 40').startswith('ok')
    try:
        calibration = goals.send(goals.calibrate, Calibrate.Goal())
        assert calibration.accepted
        # The rest is given up STOP_TIMEOUT_S + REST_TIMEOUT_S after the STOP; 2 s to answer.
        wait_until(calibration.result_future.done,
                   STOP_TIMEOUT_S + REST_TIMEOUT_S + 2.0, 'calibration result')
    finally:
        sim.control('hand FL off')
    answer = calibration.result_future.result()
    print('turning wheel: %s %r' % (answer.status, answer.result.message))
    assert answer.status == GoalStatus.STATUS_ABORTED and not answer.result.success
    assert 'at rest' in answer.result.message
    assert not started.done(), 'CALIB was sent with a wheel turning'
    driver.replies.give_up(started)
    assert driver.arbiter.owner()[0] == 'idle'
    time.sleep(0.5)  # the simulator writes its EEPROM file within 0.2 s of a change
    assert eeprom(sim) == before

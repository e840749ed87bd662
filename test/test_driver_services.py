"""The services hold no executor thread: one SingleThreadedExecutor, a calibration pending.

The driver spins alone on a SingleThreadedExecutor (as `ros2 run` runs it)
against a scripted peer on a pty (no simulator): CALIB is answered only when
the test says so. While the calibrate call waits, a second calibrate is
refused at once, /diagnostics keeps its rate, and stop answers; STOP's DONE
ends the wait only when the test sends ``CALIB,aborted``. The same peer
answers a VEL late, to show that no held pose goes out while it awaits its OK.
"""

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import pytest
from std_srvs.srv import Trigger

from harness.pty_peer import PtyPeer
from harness.waiting import poll_until


@pytest.fixture
def lone_driver(monkeypatch):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from harness.processes import isolated_ros_env
    from ros2_mecbot.driver_node import MecbotDriver
    for key, value in isolated_ros_env().items():
        monkeypatch.setenv(key, value)
    peer = PtyPeer()
    peer.idle_enc = True  # at rest: the calibration's STOP is followed by a resting ENC
    context = rclpy.Context()
    rclpy.init(context=context)
    driver = MecbotDriver(context=context, parameter_overrides=[
        Parameter('port', value=peer.path), Parameter('calibrate_timeout', value=30.0)])
    client = rclpy.create_node('services_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(driver)
    executor.add_node(client)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    assert poll_until(lambda: driver.link_state == 'connected', 10.0)
    yield driver, client, peer
    driver.shutdown()
    executor.shutdown(timeout_sec=2.0)
    driver.destroy_node()
    client.destroy_node()
    rclpy.try_shutdown(context=context)
    peer.close()


def _call(client, name):
    cli = client.create_client(Trigger, name)
    assert cli.wait_for_service(timeout_sec=10.0)
    return cli.call_async(Trigger.Request())


def test_calibrate_waits_without_holding_the_executor(lone_driver):
    driver, client, peer = lone_driver
    diags = []
    client.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 10)
    first = _call(client, 'calibrate')
    assert poll_until(lambda: 'CALIB' in peer.received, 5.0), peer.received
    peer.write('CALIB,start,phase:deadzone')
    assert poll_until(lambda: driver.firmware_state == 'calibrating', 3.0)
    t0 = time.monotonic()
    second = _call(client, 'calibrate')
    assert poll_until(second.done, 3.0), 'second call not answered while the first waits'
    assert not second.result().success and 'already' in second.result().message
    assert time.monotonic() - t0 < 3.0
    n = len(diags)
    time.sleep(2.5)
    assert len(diags) - n >= 2, 'diagnostics stopped while calibrate waits'
    stop = _call(client, 'stop')
    assert poll_until(stop.done, 3.0), 'stop not answered while calibrate waits'
    assert stop.result().success, stop.result().message
    assert not first.done(), 'the DONE of STOP is not a calibration result'
    peer.write('CALIB,aborted')
    assert poll_until(first.done, 3.0)
    assert not first.result().success and 'aborted' in first.result().message
    assert driver.arbiter.owner()[0] == 'idle'  # cmd_vel drives again


def test_stop_without_an_answer_reports_failure_in_time(lone_driver):
    driver, client, peer = lone_driver
    peer.answer_stop = False
    t0 = time.monotonic()
    stop = _call(client, 'stop')
    assert poll_until(stop.done, 5.0)
    assert not stop.result().success and 'no DONE' in stop.result().message
    assert time.monotonic() - t0 < 3.0


def test_calibrate_with_the_link_down_is_refused_at_once(lone_driver):
    driver, client, peer = lone_driver
    peer.unplug()
    assert poll_until(lambda: driver.link_state == 'disconnected', 3.0)
    t0 = time.monotonic()
    call = _call(client, 'calibrate')
    assert poll_until(call.done, 5.0)
    answered_in = time.monotonic() - t0
    print('calibrate with the link down: %r in %.0f ms'
          % (call.result().message, answered_in * 1e3))
    assert not call.result().success and 'serial link disconnected' in call.result().message
    assert answered_in < 1.0  # not calibrate_timeout (90 s, here 30 s)


def test_no_held_pose_while_a_velocity_awaits_its_ok(lone_driver):
    # At rest the driver republishes the held pose at 20 Hz (stamped now). Once a VEL
    # is written the firmware may drive before its OK is read: a hold then would put
    # the rest pose at a moment the wheels already turned. The peer answers the VEL
    # 0.2 s late (under ACK_EXPIRY_S, so it still counts as the answer); no /odom may
    # be stamped in between. Without the rule, holds come every 50 ms: about four.
    from nav_msgs.msg import Odometry
    from harness.cmd_vel import Teleop
    driver, client, peer = lone_driver
    wall_minus_monotonic = time.time() - time.monotonic()
    stamps = []
    client.create_subscription(Odometry, '/odom', lambda m: stamps.append(
        m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 - wall_minus_monotonic), 50)
    assert poll_until(lambda: len(stamps) >= 10, 5.0), 'no held pose at rest'
    teleop = Teleop(client, '/cmd_vel').start(0.2)
    try:
        assert poll_until(lambda: peer.vel_lines(), 5.0), 'no VEL written'
        vel_read = peer.vel_lines()[0][0]
        time.sleep(0.2)
        ok_written = time.monotonic()
        peer.write('OK')
        assert poll_until(lambda: driver.firmware_state == 'velocity', 3.0)
    finally:
        teleop.stop()
    time.sleep(0.1)  # what was published meanwhile has arrived
    during = [s for s in stamps if vel_read + 0.001 < s < ok_written]
    assert not during, '%d /odom stamped while the VEL awaited its OK' % len(during)

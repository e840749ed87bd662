"""The driver on the simulated robot: cmd_vel in, odometry out, against the true pose."""

import time

from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry

from conftest import needs_sim, wait_until

pytestmark = needs_sim


def drive(ros, vx=0.0, vy=0.0, wz=0.0, seconds=1.0, rate=20.0):
    """Publish one Twist at `rate` Hz for `seconds`."""
    pub = ros.probe.create_publisher(Twist, 'cmd_vel', 10)
    msg = Twist()
    msg.linear.x, msg.linear.y, msg.angular.z = vx, vy, wz
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pub.publish(msg)
        time.sleep(1.0 / rate)


def test_cmd_vel_drives_and_odom_follows_true_pose(ros, sim, driver):
    odom = ros.collect(Odometry, 'odom')
    drive(ros, vx=0.2, seconds=2.0)
    wait_until(lambda: driver.firmware_state == 'idle', 3.0, 'deadman STOP')
    time.sleep(0.3)
    truth = sim.truth()
    last = odom[-1][1].pose.pose.position
    assert truth['x'] > 0.3, 'the robot did not move: %r' % truth
    assert abs(last.x - truth['x']) < 0.02 * truth['x'] + 0.005
    assert abs(last.y - truth['y']) < 0.01
    assert odom[-1][1].header.frame_id == 'odom'
    assert odom[-1][1].child_frame_id == 'base_link'

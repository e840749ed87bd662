"""Which rclpy executor the driver spins on: CPU with each, driving and idle.

``python -m harness.bench executors``. The real driver runs as its own
process on the simulated robot, once per executor (:func:`variant_main`
sets ``ros2_mecbot.driver_node.make_executor`` and runs the driver's
``main``): VELOCITY at 10 Hz cmd_vel for the window, then idle (the deadman
stopped it) for half the window. A variant that does not exit within 10 s of
SIGINT (3 s with ``--quick``) is killed and reported.
"""

import sys
import time

from harness.processes import ChildProcess, cpu_seconds, memory_kib
from harness.ros_client import RosClient
from harness.simulator import SimulatedRobot
from harness.stats import fmt, table
from harness.waiting import wait_for

VARIANTS = ('single', 'multi', 'events')
LABELS = {'single': "SingleThreadedExecutor (the driver's choice)",
          'multi': 'MultiThreadedExecutor(num_threads=4)',
          'events': 'rclpy.experimental.EventsExecutor'}


def variant_main():
    """Run the driver with the executor named by argv[1] (single, multi, events)."""
    import rclpy.executors
    import ros2_mecbot.driver_node as driver_node
    kind = sys.argv.pop(1)
    if kind == 'multi':
        driver_node.make_executor = lambda **kwargs: rclpy.executors.MultiThreadedExecutor(
            num_threads=4, **kwargs)
    elif kind == 'events':
        from rclpy.experimental import EventsExecutor
        driver_node.make_executor = EventsExecutor
    driver_node.main()


def _measure(workdir, kind, seconds, warmup, exit_timeout):
    from geometry_msgs.msg import Twist
    sim = SimulatedRobot(workdir=workdir / ('sim-executor-%s' % kind), speed=1.0)
    sim.start()
    driver = ChildProcess('harness.bench.executors',
                          [kind, '--ros-args', '-p', 'port:=%s' % sim.link,
                           '-r', '__ns:=/bench_executor'],
                          log_path=str(workdir / ('driver-executor-%s.log' % kind)))
    ros = RosClient('bench_executor', threads=1)
    pub = ros.node.create_publisher(Twist, '/bench_executor/cmd_vel', 10)
    msg = Twist()
    msg.linear.x, msg.angular.z = 0.2, 0.5
    exited = True
    try:
        wait_for(lambda: pub.get_subscription_count() >= 1, 30.0, 'the driver')

        def drive(duration):
            end = time.monotonic() + duration
            next_t = time.monotonic()
            while time.monotonic() < end:
                pub.publish(msg)
                next_t += 0.1
                time.sleep(max(0.0, next_t - time.monotonic()))

        drive(warmup)
        c0, w0 = cpu_seconds(driver.pid), time.monotonic()
        drive(seconds)
        c1, w1 = cpu_seconds(driver.pid), time.monotonic()
        time.sleep(1.0)  # the deadman stops the robot; idle telemetry only
        c2, w2 = cpu_seconds(driver.pid), time.monotonic()
        time.sleep(seconds / 2.0)
        c3, w3 = cpu_seconds(driver.pid), time.monotonic()
        rss, _ = memory_kib(driver.pid)
    finally:
        if driver.stop(timeout=exit_timeout) not in (0,):
            exited = False
        ros.close()
        sim.stop()
    return {'driving': 100.0 * (c1 - c0) / (w1 - w0), 'idle': 100.0 * (c3 - c2) / (w3 - w2),
            'rss': rss / 1024.0, 'exited': exited}


def run_executors(workdir, seconds=20.0, warmup=4.0, exit_timeout=10.0):
    """Measure each executor variant in turn; return a report section."""
    rows, results = [], {}
    for kind in VARIANTS:
        r = results[kind] = _measure(workdir, kind, seconds, warmup, exit_timeout)
        rows.append([LABELS[kind], fmt(r['driving']), fmt(r['idle']), fmt(r['rss'], 1),
                     'yes' if r['exited'] else 'no (killed)'])
    lines = ['The driver with each executor (its main one; the cmd_vel helper always has a '
             'SingleThreadedExecutor), one after the other, on the simulated robot: '
             'CPU %% of one core over %.0f s of VELOCITY at 10 Hz cmd_vel (ODOM and ENC at '
             '20 Hz), then over %.0f s idle; RSS at the end; whether SIGINT ended it within '
             '%.0f s. Figures from different moments of a shared machine: compare ratios.'
             % (seconds, seconds / 2.0, exit_timeout), '']
    lines += table(['executor', 'CPU % driving', 'CPU % idle', 'RSS MiB', 'exits on SIGINT'],
                   rows)
    chosen = results['single']['driving']
    misses = ["%s used %.2f %% of a core driving, below the SingleThreadedExecutor's %.2f %%"
              % (LABELS[k], r['driving'], chosen)
              for k, r in results.items() if k != 'single' and r['driving'] < chosen]
    return {'title': 'Executor choice', 'lines': lines, 'misses': misses}


if __name__ == '__main__':
    variant_main()

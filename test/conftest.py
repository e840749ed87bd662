"""Shared fixtures: the simulated robot (real firmware in simavr) and the driver node.

Every ROS test gets its own ROS_DOMAIN_ID (set before rclpy starts) and talks
only on localhost, so parallel runs on one machine cannot hear each other.
"""

import os
import pathlib
import sys
import threading
import time

import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

# One domain per pytest process: set before any rclpy import initialises a context.
os.environ.setdefault('ROS_DOMAIN_ID', str(20 + os.getpid() % 150))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

from ros2_mecbot.simulator import DEFAULT_BINARY, SimulatedRobot  # noqa: E402

needs_sim = pytest.mark.skipif(not DEFAULT_BINARY.exists(),
                               reason='simulated robot not built (make sim)')


@pytest.fixture
def sim(tmp_path):
    """Yield a real-time simulated robot (SimulatedRobot) running the real firmware."""
    if not DEFAULT_BINARY.exists():
        pytest.fail('firmware/build/mecbot-sim is missing: run `make sim` first')
    robot = SimulatedRobot(workdir=tmp_path / 'sim', speed=1.0)
    robot.start()
    yield robot
    robot.stop()


class RosHarness:
    """An rclpy context with a probe node, spun by a background executor."""

    def __init__(self):
        """Init rclpy, create the probe node and start spinning."""
        import rclpy
        from rclpy.executors import MultiThreadedExecutor
        self.rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self.probe = rclpy.create_node('test_probe', context=self.context)
        self.executor.add_node(self.probe)
        self.nodes = [self.probe]
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def add_node(self, node):
        """Spin another node in this harness; returns it."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def collect(self, msg_type, topic, qos=10):
        """Subscribe and return a list that fills with (monotonic time, msg)."""
        received = []
        self.probe.create_subscription(
            msg_type, topic, lambda m: received.append((time.monotonic(), m)), qos)
        return received

    def call(self, srv_type, name, timeout=10.0):
        """Call a service from the probe node and return its response (or None)."""
        client = self.probe.create_client(srv_type, name)
        if not client.wait_for_service(timeout_sec=timeout):
            return None
        future = client.call_async(srv_type.Request())
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        return future.result() if future.done() else None

    def close(self):
        """Destroy the nodes and shut the context down."""
        self.executor.shutdown(timeout_sec=2.0)
        for node in self.nodes:
            node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros():
    """Yield a RosHarness, shut down after the test."""
    harness = RosHarness()
    yield harness
    harness.close()


@pytest.fixture
def driver(ros, sim):
    """Yield the driver node on the simulated robot's link, spinning in the harness."""
    from rclpy.parameter import Parameter
    from ros2_mecbot.driver_node import MecbotDriver
    node = MecbotDriver(context=ros.context,
                        parameter_overrides=[Parameter('port', value=sim.link)])
    ros.add_node(node)
    wait_until(lambda: node.link_state == 'connected', 10.0, 'driver connected')
    yield node
    node.shutdown()


def wait_until(predicate, timeout, what='condition'):
    """Poll predicate every 10 ms until it is true; fail the test after timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.01)
    pytest.fail('timed out after %.1f s waiting for %s' % (timeout, what))

"""Parameters as a user sets them: config/driver.yaml, the frame ids, calibrate_timeout.

The driver talks to a PtyPeer (harness/pty_peer.py): a live port that answers
STOP with DONE, as the firmware does, and nothing else. That is enough to
connect, to see which frames /odom and /tf carry (the driver publishes the held
pose while nothing streams), and to be a robot that never answers CALIB.
"""

import time

from nav_msgs.msg import Odometry
import pytest
from std_srvs.srv import Trigger
import yaml

from conftest import REPO, wait_until
from harness.pty_peer import PtyPeer
from ros2_mecbot import calibration
from ros2_mecbot.driver_node import MecbotDriver, PARAMETERS

DRIVER_YAML = REPO / 'config' / 'driver.yaml'


@pytest.fixture
def peer(tmp_path):
    """Yield a live serial port that answers STOP with DONE and nothing else."""
    port = PtyPeer(link_path=str(tmp_path / 'tty'))
    yield port
    port.close()


@pytest.fixture
def start(ros, peer):
    """Yield a function making MecbotDrivers (cli_args, params) on the peer, spun by ros."""
    from rclpy.parameter import Parameter
    made = []

    def start_driver(*cli_args, **params):
        overrides = [Parameter(name, value=value) for name, value in params.items()]
        node = MecbotDriver(context=ros.context, cli_args=list(cli_args),
                            parameter_overrides=overrides)
        made.append(node)
        ros.add_node(node)
        wait_until(lambda: node.link_state == 'connected', 10.0, 'driver connected')
        return node

    yield start_driver
    for node in made:
        node.shutdown()


def test_config_driver_yaml_is_every_parameter_with_a_valid_value(start, peer):
    values = yaml.safe_load(DRIVER_YAML.read_text())['/**']['ros__parameters']
    declared = {name for name, _, _ in PARAMETERS}
    assert set(values) - declared == set(), 'keys the driver does not declare'
    assert declared - set(values) == set(), 'parameters the file leaves out'
    # Loaded as `ros2 run ... --params-file` loads it (rcl's YAML parser), the port
    # overridden to the peer: an invalid value would raise ParameterError here.
    node = start('--ros-args', '--params-file', str(DRIVER_YAML), '-p', 'port:=' + peer.path)
    for name, value in values.items():
        if name == 'port':
            continue
        assert node.get_parameter(name).value == value, name  # the file's value is in use
    # The file says it lists every parameter "with its default".
    defaults = {name: default for name, default, _ in PARAMETERS}
    assert {n: v for n, v in values.items() if v != defaults[n]} == {}


def test_odom_and_base_frame_are_the_ones_given(ros, start, peer):
    tf2 = pytest.importorskip('tf2_msgs.msg')
    odom = ros.collect(Odometry, 'odom')
    tfs = ros.collect(tf2.TFMessage, '/tf')
    start(port=peer.path, odom_frame='r7/odom_test', base_frame='r7/chassis_test')
    wait_until(lambda: odom and tfs, 5.0, '/odom and /tf (held pose)')
    msg = odom[-1][1]
    assert (msg.header.frame_id, msg.child_frame_id) == ('r7/odom_test', 'r7/chassis_test')
    transform = tfs[-1][1].transforms[0]
    assert (transform.header.frame_id, transform.child_frame_id) == \
        ('r7/odom_test', 'r7/chassis_test')


def test_calibrate_timeout_expires_on_a_live_link_that_never_answers(ros, start, peer):
    timeout = 10.0  # the least the parameter allows (driver_node.PARAMETERS)
    peer.idle_enc = True  # at rest: the calibration's STOP is followed by a resting ENC
    node = start(port=peer.path, calibrate_timeout=timeout)
    client = ros.probe.create_client(Trigger, 'calibrate')
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(Trigger.Request())
    # The timeout runs from CALIB on the wire (the STOP before it and the wait for the
    # wheels at rest come first). The answer is the timeout's: not before it, and not
    # much after: the STOP it sends waits STOP_TIMEOUT_S for CALIB,aborted, and the
    # service's future expires on the driver's own timer (3 s for a loaded host).
    late_by = calibration.STOP_TIMEOUT_S + 3.0
    wait_until(future.done, calibration.STOP_TIMEOUT_S + calibration.REST_TIMEOUT_S
               + timeout + late_by, 'the calibrate answer')
    answered = time.monotonic()
    response = future.result()
    assert not response.success
    assert 'no result within %.0f s' % timeout in response.message, response.message
    calib_at = [t for t, line, _ in list(peer.lines) if line == b'CALIB']
    assert calib_at, 'CALIB never sent'
    took = answered - calib_at[0]
    assert timeout - 0.1 <= took <= timeout + late_by, \
        'answered %.1f s after CALIB, calibrate_timeout %.0f s' % (took, timeout)
    assert node.link_state == 'connected'  # the link stayed up: the firmware was silent

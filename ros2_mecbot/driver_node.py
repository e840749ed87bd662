"""The mecbot ROS 2 driver node: thin rclpy glue over the serial link.

cmd_vel -> VEL (10 Hz keep-alive and at once on a new command, coalesced),
ODOM/ENC -> odom, tf and joint_states, services stop / calibrate /
reset_odometry, 1 Hz diagnostics. All protocol knowledge lives in
:mod:`ros2_mecbot.protocol`, the serial mechanics in :mod:`ros2_mecbot.link`
and the pose arithmetic in :mod:`ros2_mecbot.odometry`.
"""

import dataclasses
import math
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TransformStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from . import protocol as proto
from .link import SerialLink
from .odometry import EncoderOdometry, OdometryIntegrator, Pose2D, WheelStates

try:  # tf2_msgs has no PyPI wheel; on a real Jazzy install it is there.
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the installation
    TFMessage = None

DEFAULT_JOINTS = ['front_left_wheel_joint', 'front_right_wheel_joint',
                  'rear_left_wheel_joint', 'rear_right_wheel_joint']
UNUSED_AXIS_COVARIANCE = 1e6
DEFAULT_COVARIANCE = [1e-3, 1e-3, UNUSED_AXIS_COVARIANCE, UNUSED_AXIS_COVARIANCE,
                      UNUSED_AXIS_COVARIANCE, 1e-2]
ODOM_FILL_PERIOD_S = proto.ODOM_PERIOD_S  # held pose at the ODOM rate when none streams
DEADMAN_CHECK_PERIOD_S = 0.02  # deadman resolution, independent of the VEL re-send rate
# VELs closer together than the firmware's 20 ms control period change nothing on the
# robot; a faster cmd_vel stream is coalesced to this pace so the link never backs up.
MIN_VEL_INTERVAL_S = proto.CONTROL_PERIOD_S
# The keep-alive period must leave slack under the firmware's 200 ms watchdog.
MIN_VEL_RATE_HZ = 1.0 / (proto.WATCHDOG_S - 0.05)
STOP_REPLY_TIMEOUT_S = 1.0
SHUTDOWN_STOP_TIMEOUT_S = 0.5

# Firmware states as the driver tracks them from the replies it sees.
FW_UNKNOWN, FW_IDLE, FW_VELOCITY, FW_MOVING = 'unknown', 'idle', 'velocity', 'moving'
FW_CALIBRATING, FW_TESTING, FW_ERROR = 'calibrating', 'testing', 'error'


def _descriptor(description, floating=None, integer=None, read_only=False):
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if floating is not None:
        desc.floating_point_range = [FloatingPointRange(
            from_value=floating[0], to_value=floating[1], step=0.0)]
    if integer is not None:
        desc.integer_range = [IntegerRange(from_value=integer[0], to_value=integer[1], step=1)]
    return desc


PARAMETERS = (
    # name, default, descriptor
    ('port', '/dev/ttyACM0', _descriptor('serial device of the robot', read_only=True)),
    ('baud', proto.BAUD, _descriptor('serial baud rate', integer=(1200, 2000000), read_only=True)),
    ('reconnect_interval', 0.5, _descriptor('s between attempts to reopen the port',
                                            floating=(0.05, 10.0), read_only=True)),
    ('cmd_vel_stamped', False, _descriptor('subscribe TwistStamped instead of Twist',
                                           read_only=True)),
    ('cmd_vel_timeout', 0.5, _descriptor('s without cmd_vel before the driver sends STOP',
                                         floating=(0.05, 5.0))),
    ('vel_rate', 10.0, _descriptor('Hz at which VEL is re-sent while commands flow '
                                   '(firmware watchdog: 200 ms)',
                                   floating=(round(MIN_VEL_RATE_HZ, 2), 50.0),
                                   read_only=True)),
    ('max_wheel_speed', proto.MAX_WHEEL_SPEED_M_S,
     _descriptor('m/s top wheel speed; commands are scaled to it', floating=(0.01, 1.0))),
    ('odom_source', 'odom', _descriptor("'odom': firmware ODOM lines; 'encoders': ENC ticks",
                                        read_only=True)),
    ('odom_frame', 'odom', _descriptor('frame id of the odometry', read_only=True)),
    ('base_frame', 'base_link', _descriptor('child frame id of the odometry', read_only=True)),
    ('publish_tf', True, _descriptor('publish odom -> base_link on /tf', read_only=True)),
    ('wheel_joint_names', DEFAULT_JOINTS,
     _descriptor('joint names for FL, FR, RL, RR', read_only=True)),
    ('pose_covariance_diagonal', DEFAULT_COVARIANCE,
     _descriptor('diagonal of the pose covariance (x y z roll pitch yaw)')),
    ('twist_covariance_diagonal', DEFAULT_COVARIANCE,
     _descriptor('diagonal of the twist covariance (x y z roll pitch yaw)')),
    ('diagnostics_period', 1.0, _descriptor('s between /diagnostics messages',
                                            floating=(0.1, 10.0), read_only=True)),
    ('calibrate_timeout', 90.0, _descriptor('s the calibrate service waits for the firmware',
                                            floating=(10.0, 600.0))),
)


def _valid_covariance(values):
    return len(values) == 6 and all(math.isfinite(v) and v >= 0 for v in values)


def _covariance(diagonal):
    matrix = [0.0] * 36
    for i, value in enumerate(diagonal):
        matrix[i * 7] = float(value)
    return matrix


def _yaw_quaternion(theta):
    return (0.0, 0.0, math.sin(theta / 2.0), math.cos(theta / 2.0))


class _ReplyWaiter:
    """Lets a service thread wait for a firmware event seen by the reader thread."""

    def __init__(self, predicate):
        self.predicate = predicate
        self.event = threading.Event()
        self.matched = None

    def give_up(self):
        self.event.set()  # matched stays None: no reply will come

    def offer(self, event):
        if not self.event.is_set() and self.predicate(event):
            self.matched = event
            self.event.set()


class MecbotDriver(Node):
    """Bridge between ROS topics/services and the mecbot firmware."""

    def __init__(self, **kwargs):
        """Declare parameters, open the link, create topics, timers and services."""
        super().__init__('mecbot_driver', **kwargs)
        for name, default, descriptor in PARAMETERS:
            self.declare_parameter(name, default, descriptor)
        p = self._param
        self._validate_static(p)
        self._lock = threading.Lock()
        # Held across "decide, then write" so a VEL decided before a STOP can never
        # reach the wire after it (stop service, deadman, shutdown). Order: _wire_lock
        # first, then _lock.
        self._wire_lock = threading.Lock()
        self._publish_lock = threading.Lock()  # odom stamps stay in order
        self._closing = False
        self._waiters = []
        self._cmd = None            # latest command in wire units, or None
        self._cmd_time = 0.0        # monotonic time of its arrival
        self._driving = False       # VEL sent since the last STOP
        self._last_vel_time = -1.0  # monotonic time of the last new command sent as VEL
        self._vel_deferred = False  # a newer command waits for MIN_VEL_INTERVAL_S
        self._hold = None           # reason the driver refuses to drive, or None
        self._hold_since = 0.0      # monotonic time the hold began
        self._fw_state = FW_UNKNOWN
        self._last_error = ''
        self._calibrating = False
        self._calibration = {}      # values loaded at boot / measured
        self._stats = {'watchdog_trips': 0, 'firmware_resets': 0, 'firmware_errors': 0,
                       'rejected_cmd_vel': 0, 'busy': 0, 'odom_msgs': 0}
        self._odom_times = []
        self._link_state = 'starting'

        self._odom_source = p('odom_source')
        self._odom = OdometryIntegrator()
        self._enc_odom = EncoderOdometry()
        self._wheels = WheelStates()

        self._odom_pub = self.create_publisher(Odometry, 'odom', 10)
        self._joint_pub = self.create_publisher(JointState, 'joint_states', 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._tf_pub = None
        if p('publish_tf'):
            if TFMessage is None:
                self.get_logger().warning(
                    'publish_tf is true but tf2_msgs is not importable: no /tf will be '
                    'published (install ros-jazzy-tf2-msgs); odom is still published')
            else:
                self._tf_pub = self.create_publisher(TFMessage, '/tf', 100)

        cmd_type = TwistStamped if p('cmd_vel_stamped') else Twist
        # Depth 1: only the newest command matters; a burst must not queue up behind
        # the executor. The keep-alive and deadman timers have a group of their own so
        # a cmd_vel flood cannot starve them (MultiThreadedExecutor).
        self.create_subscription(cmd_type, 'cmd_vel', self._on_cmd_vel, 1)
        self._timer_group = MutuallyExclusiveCallbackGroup()

        self._service_group = ReentrantCallbackGroup()
        # Reentrant: a second call must reach _on_calibrate (and be refused at once) while
        # the first one blocks its own executor thread waiting for the firmware.
        self._calib_group = ReentrantCallbackGroup()
        self.create_service(Trigger, 'stop', self._on_stop, callback_group=self._service_group)
        self.create_service(Trigger, 'reset_odometry', self._on_reset_odometry,
                            callback_group=self._service_group)
        self.create_service(Trigger, 'calibrate', self._on_calibrate,
                            callback_group=self._calib_group)

        self.create_timer(1.0 / p('vel_rate'), self._on_vel_timer,
                          callback_group=self._timer_group)
        self.create_timer(DEADMAN_CHECK_PERIOD_S, self._on_deadman_timer,
                          callback_group=self._timer_group)
        self.create_timer(ODOM_FILL_PERIOD_S, self._on_odom_fill_timer)
        self.create_timer(p('diagnostics_period'), self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._link = SerialLink(p('port'), baud=p('baud'), on_event=self._on_event,
                                on_state=self._on_link_state,
                                reconnect_interval=p('reconnect_interval'),
                                logger=self.get_logger())
        self._link.start()
        self.get_logger().info('mecbot driver on %s at %d baud (odometry from %s)'
                               % (p('port'), p('baud'), self._odom_source))

    @property
    def link_state(self):
        """Return the serial link state ('connected', 'disconnected', ...)."""
        return self._link_state

    @property
    def firmware_state(self):
        """Return the firmware state as the driver tracks it from replies."""
        return self._fw_state

    # ---- parameters -------------------------------------------------------

    def _param(self, name):
        return self.get_parameter(name).value

    @staticmethod
    def _validate_static(p):
        if p('odom_source') not in ('odom', 'encoders'):
            raise ValueError("odom_source must be 'odom' or 'encoders', got %r"
                             % (p('odom_source'),))
        if len(p('wheel_joint_names')) != 4:
            raise ValueError('wheel_joint_names needs four names (FL, FR, RL, RR)')
        for name in ('pose_covariance_diagonal', 'twist_covariance_diagonal'):
            if not _valid_covariance(p(name)):
                raise ValueError('%s needs six finite non-negative values' % name)

    def _on_set_parameters(self, params):
        for param in params:
            if param.name.endswith('covariance_diagonal'):
                if not _valid_covariance(list(param.value or [])):
                    return SetParametersResult(
                        successful=False, reason='%s needs six finite non-negative values'
                        % param.name)
            if param.type_ == Parameter.Type.DOUBLE and not math.isfinite(param.value):
                return SetParametersResult(successful=False,
                                           reason='%s must be finite' % param.name)
        return SetParametersResult(successful=True)

    # ---- commands ---------------------------------------------------------

    def _on_cmd_vel(self, msg):
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        now = time.monotonic()
        try:
            wire = proto.twist_to_wire(twist.linear.x, twist.linear.y, twist.angular.z,
                                       max_wheel_speed=self._param('max_wheel_speed'))
        except ValueError as err:
            self._stats['rejected_cmd_vel'] += 1
            self.get_logger().warning('rejected cmd_vel (%s): stopping' % err,
                                      throttle_duration_sec=1.0)
            with self._lock:
                moving = self._cmd is not None or self._driving
                self._cmd = None
            if moving:  # a flood of bad commands gets one STOP, not one per message
                self._send_stop()
            return
        with self._lock:
            quiet = now - max(self._cmd_time, self._hold_since) > self._param('cmd_vel_timeout')
            self._cmd, self._cmd_time = wire, now
            if self._hold and wire == (0, 0, 0):
                self._release_hold('zero command received')
            elif self._hold and quiet:
                # A fresh command after a quiet spell: the operator has taken over again.
                self._release_hold('cmd_vel was quiet before this command')
        self._drive()

    def _on_vel_timer(self):
        if not self._check_deadman():
            self._drive(keepalive=True)

    def _on_deadman_timer(self):
        if not self._check_deadman() and self._vel_deferred:
            self._drive()

    def _check_deadman(self):
        """Send STOP once when cmd_vel has been quiet too long; True if it expired."""
        with self._lock:
            if self._cmd is None:
                return True
            age = time.monotonic() - self._cmd_time
            if age <= self._param('cmd_vel_timeout'):
                return False
            self._cmd = None
            driving = self._driving
            if self._hold:
                self._release_hold('cmd_vel quiet')
        if driving:
            self.get_logger().info('no cmd_vel for %.2f s: stopping' % age)
            self._send_stop()
        return True

    def _drive(self, keepalive=False):
        """Send the newest command as VEL unless something forbids driving now.

        New commands are paced to MIN_VEL_INTERVAL_S among themselves (a flood is
        coalesced, the newest kept); the keep-alive re-send neither waits for nor
        starts that interval, so a new command right after it goes out at once.
        """
        with self._wire_lock:
            self._drive_locked(keepalive)

    def _drive_locked(self, keepalive):
        with self._lock:
            wire = self._cmd
            if wire is None or self._hold or self._calibrating or self._closing:
                return
            if not keepalive:
                now = time.monotonic()
                if now - self._last_vel_time < MIN_VEL_INTERVAL_S:
                    self._vel_deferred = True  # the 50 Hz timer sends the newest one
                    return
                self._vel_deferred = False
                self._last_vel_time = now
            recover = self._fw_state == FW_ERROR
            self._driving = True
        if recover:
            # The firmware latched an error (the watchdog, typically): STOP clears it and
            # the next VEL is a "first VEL" again.
            self._link.send(proto.stop())
            with self._lock:
                self._fw_state = FW_IDLE
        self._link.send_latest_velocity(proto.vel(*wire))

    def _send_stop(self):
        with self._wire_lock:
            with self._lock:
                self._driving = False
            return self._link.send(proto.stop())

    def _release_hold(self, why):
        self.get_logger().info('driving allowed again (%s)' % why)
        self._hold = None

    # ---- firmware events (reader thread) -------------------------------------

    def _on_event(self, event):
        # Waiters first: a service waiting for DONE must see it even if a handler fails.
        with self._lock:
            waiters = list(self._waiters)
        for waiter in waiters:
            waiter.offer(event)
        handler = self._EVENT_HANDLERS.get(type(event))
        if handler is not None and not self._closing:
            handler(self, event)

    def _on_odom_event(self, event):
        now = time.monotonic()
        with self._lock:
            self._fw_state = FW_VELOCITY
            self._odom_times.append(now)
            if self._odom_source == 'odom':
                self._odom.update_from_odom(event, now)
        if self._odom_source == 'odom':
            self._publish_odom()

    def _on_enc_event(self, event):
        with self._lock:
            positions, velocities = self._wheels.update(event)
            self._enc_odom.update(event)
        self._publish_joint_states(positions, velocities)
        if self._odom_source == 'encoders':
            self._publish_odom()

    def _on_enc_reset(self, _event):
        with self._lock:
            self._wheels.reset_counts()
            self._enc_odom.reset_counts()

    def _on_ok(self, _event):
        with self._lock:
            if self._fw_state != FW_CALIBRATING:
                self._fw_state = FW_VELOCITY if self._driving else FW_MOVING

    def _on_done(self, _event):
        with self._lock:
            self._fw_state = FW_IDLE
            self._odom.clear_twist()

    def _on_busy(self, _event):
        self._stats['busy'] += 1

    def _on_error(self, event):
        if not event.latching:
            self.get_logger().warning('firmware rejected a line: ERROR: %s' % event.text,
                                      throttle_duration_sec=1.0)
            return
        with self._lock:
            self._fw_state = FW_ERROR
            self._last_error = event.text
            self._stats['firmware_errors'] += 1
            self._odom.clear_twist()
            if event.kind == 'Watchdog':
                self._stats['watchdog_trips'] += 1
            else:
                # Stall, timeout, I2C: do not drive through it; the operator releases
                # the command (zero or quiet cmd_vel) before the driver drives again.
                self._hold = 'firmware error: %s' % event.text
                self._hold_since = time.monotonic()
        if event.kind == 'Watchdog':
            self.get_logger().warning('firmware watchdog tripped; recovering on the next '
                                      'command')
        else:
            self.get_logger().error('firmware error: %s; robot braked, driving held until '
                                    'cmd_vel is zero or quiet' % event.text)

    def _on_stall(self, event):
        self.get_logger().error('wheel %s stalled at %d ticks' % (event.wheel, event.pos))

    def _on_ready(self, _event):
        with self._lock:
            self._fw_state = FW_IDLE
            self._stats['firmware_resets'] += 1
            self._odom.clear_twist()
            self._wheels.reset_counts()
            self._enc_odom.reset_counts()

    def _on_calib_loaded(self, event):
        with self._lock:
            self._calibration.pop('defaults', None)
            self._calibration[event.kind] = dict(event.values)

    def _on_calib_defaults(self, _event):
        with self._lock:
            self._calibration = {'defaults': True}

    def _on_calib_progress(self, event):
        with self._lock:
            self._fw_state = FW_CALIBRATING
        self.get_logger().info('calibration: %s' % (event,))

    def _on_calib_result(self, event):
        with self._lock:
            self._calibration[event.direction] = dict(event.values)
        self._on_calib_progress(event)

    def _on_test_started(self, _event):
        with self._lock:
            self._fw_state = FW_TESTING

    def _on_calib_dead_zone(self, event):
        with self._lock:
            self._calibration.setdefault('dz', {})[event.wheel] = event.pwm
        self._on_calib_progress(event)

    _EVENT_HANDLERS = {
        proto.Odom: _on_odom_event,
        proto.Enc: _on_enc_event,
        proto.EncReset: _on_enc_reset,
        proto.Ok: _on_ok,
        proto.Done: _on_done,
        proto.Busy: _on_busy,
        proto.FirmwareError: _on_error,
        proto.Stall: _on_stall,
        proto.Ready: _on_ready,
        proto.CalibLoaded: _on_calib_loaded,
        proto.CalibDefaults: _on_calib_defaults,
        proto.CalibStart: _on_calib_progress,
        proto.CalibPhase: _on_calib_progress,
        proto.CalibSession: _on_calib_progress,
        proto.CalibDeadZone: _on_calib_dead_zone,
        proto.CalibResult: _on_calib_result,
        proto.CalibSaved: _on_calib_progress,
        proto.CalibAborted: _on_calib_progress,
        proto.TmotorAck: _on_test_started,
        proto.TencStarted: _on_test_started,
    }

    def _on_link_state(self, state):
        # The link logs its own transitions; a 'firmware_reset' notice is handled by
        # the READY event handler.
        if state == 'firmware_reset':
            return
        with self._lock:
            self._link_state = state
            if state == 'disconnected':
                self._fw_state = FW_UNKNOWN
                waiters = list(self._waiters)
            else:
                waiters = []
        for waiter in waiters:  # a service waiting for a reply learns at once
            waiter.give_up()

    # ---- publishing ------------------------------------------------------------

    def _current_pose_and_twist(self):
        source = self._odom if self._odom_source == 'odom' else self._enc_odom
        return source.pose, source.twist

    def _publish_odom(self):
        # Called from the reader thread (ODOM/ENC) and the fill timer: one at a time,
        # so the stamps on /odom and /tf never go backwards.
        with self._publish_lock:
            if not self._closing:
                self._publish_odom_locked()

    def _publish_odom_locked(self):
        with self._lock:
            pose, twist = self._current_pose_and_twist()
            self._stats['odom_msgs'] += 1
        stamp = self.get_clock().now().to_msg()
        msg = Odometry()
        msg.header.stamp = stamp
        msg.header.frame_id = self._param('odom_frame')
        msg.child_frame_id = self._param('base_frame')
        msg.pose.pose.position.x = pose.x
        msg.pose.pose.position.y = pose.y
        q = _yaw_quaternion(pose.theta)
        (msg.pose.pose.orientation.x, msg.pose.pose.orientation.y,
         msg.pose.pose.orientation.z, msg.pose.pose.orientation.w) = q
        msg.pose.covariance = _covariance(self._param('pose_covariance_diagonal'))
        msg.twist.twist.linear.x = twist.vx
        msg.twist.twist.linear.y = twist.vy
        msg.twist.twist.angular.z = twist.wz
        msg.twist.covariance = _covariance(self._param('twist_covariance_diagonal'))
        self._odom_pub.publish(msg)
        if self._tf_pub is not None:
            tf = TransformStamped()
            tf.header = msg.header
            tf.child_frame_id = msg.child_frame_id
            tf.transform.translation.x = pose.x
            tf.transform.translation.y = pose.y
            tf.transform.rotation = msg.pose.pose.orientation
            self._tf_pub.publish(TFMessage(transforms=[tf]))

    def _on_odom_fill_timer(self):
        # Keep odom/tf flowing at 20 Hz while the firmware streams no samples for the
        # chosen source (no ODOM outside VEL mode; ENC only at 1 Hz when idle), so
        # consumers such as Nav2 always have a recent transform. While it does stream,
        # a late sample is not papered over: a gap stays visible; so does a lost link.
        with self._lock:
            state, link = self._fw_state, self._link_state
        if self._odom_source == 'odom':
            streaming = state == FW_VELOCITY
        else:
            streaming = state in (FW_VELOCITY, FW_MOVING, FW_CALIBRATING, FW_TESTING)
        if not streaming and link == 'connected':
            self._publish_odom()

    def _publish_joint_states(self, positions, velocities):
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = list(self._param('wheel_joint_names'))
        msg.position = [float(v) for v in positions]
        msg.velocity = [float(v) for v in velocities]
        self._joint_pub.publish(msg)

    def _publish_diagnostics(self):
        now = time.monotonic()
        with self._lock:
            self._odom_times = [t for t in self._odom_times if now - t <= 5.0]
            odom_rate = len(self._odom_times) / 5.0
            values = {
                'link': self._link_state,
                'port': self._param('port'),
                'firmware state': self._fw_state,
                'last firmware error': self._last_error,
                'driving held': self._hold or '',
                'calibration': str(self._calibration) if self._calibration else 'unknown',
                'ODOM rate (Hz, 5 s)': '%.1f' % odom_rate,
            }
            counters = dict(self._stats)
            level, message = self._diagnostic_level()
        counters.update(dataclasses.asdict(self._link.stats))
        values.update({k.replace('_', ' '): str(v) for k, v in counters.items()})
        status = DiagnosticStatus(level=level, name='%s: serial link and firmware'
                                  % self.get_fully_qualified_name(),
                                  message=message, hardware_id=self._param('port'))
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(array)

    def _diagnostic_level(self):
        if self._link_state != 'connected':
            return DiagnosticStatus.ERROR, 'serial link %s' % self._link_state
        if self._fw_state == FW_ERROR:
            return DiagnosticStatus.ERROR, 'firmware error: %s' % self._last_error
        if self._hold:
            return DiagnosticStatus.WARN, 'driving held: %s' % self._hold
        return DiagnosticStatus.OK, 'firmware %s' % self._fw_state

    # ---- services ----------------------------------------------------------

    def _send_and_watch(self, line, predicate):
        """Register a waiter for the reply, then send the line; None if not sent."""
        waiter = _ReplyWaiter(predicate)
        with self._lock:
            self._waiters.append(waiter)
        if self._link.send(line):
            return waiter
        with self._lock:
            self._waiters.remove(waiter)
        return None

    def _await(self, waiter, timeout):
        """Wait for a waiter's event (or the link dropping); return it or None."""
        if waiter is None:
            return None
        try:
            waiter.event.wait(timeout)
            return waiter.matched
        finally:
            with self._lock:
                self._waiters.remove(waiter)

    def _request(self, line, predicate, timeout):
        """Send a line and wait for the first event matching predicate (or None)."""
        return self._await(self._send_and_watch(line, predicate), timeout)

    def _on_stop(self, _request, response):
        with self._wire_lock:
            with self._lock:
                self._cmd = None
                self._driving = False
                self._hold = 'stop service called'
                self._hold_since = time.monotonic()
            waiter = self._send_and_watch(proto.stop(), lambda e: isinstance(e, proto.Done))
        reply = self._await(waiter, STOP_REPLY_TIMEOUT_S)
        response.success = reply is not None
        response.message = ('robot stopped; cmd_vel is ignored until it is zero or quiet'
                            if reply is not None else
                            'no DONE from the firmware (link %s)' % self._link_state)
        return response

    def _on_reset_odometry(self, _request, response):
        with self._lock:
            self._odom.reset(Pose2D())
            self._enc_odom.reset(Pose2D())
        response.success = True
        response.message = 'odometry pose reset to the origin'
        return response

    def _on_calibrate(self, _request, response):
        with self._lock:
            if self._calibrating:
                response.success = False
                response.message = 'a calibration is already running'
                return response
            self._calibrating = True
            self._cmd = None
        try:
            self._send_stop()  # CALIB starts only from IDLE
            self.get_logger().info('calibration started (about 38 s, the wheels will turn)')
            finished = (proto.CalibAborted, proto.Busy, proto.CalibSaved, proto.Ready)
            reply = self._request(
                proto.calib(),
                lambda e: isinstance(e, finished) or (isinstance(e, proto.FirmwareError)
                                                      and e.latching),
                self._param('calibrate_timeout'))
            response.success = isinstance(reply, proto.CalibSaved)
            if response.success:
                with self._lock:
                    values = {k: self._calibration.get(k) for k in ('dz', 'fwd', 'rev')}
                response.message = 'calibration saved: %s' % values
            elif reply is None and self._link_state != 'connected':
                response.message = 'serial link %s: no calibration result' % self._link_state
            elif reply is None:
                response.message = 'calibration did not finish in time'
            elif isinstance(reply, proto.FirmwareError):
                response.message = 'calibration failed: ERROR: %s' % reply.text
            else:
                response.message = 'calibration ended: %s' % type(reply).__name__
            self.get_logger().info(response.message)
            return response
        finally:
            with self._lock:
                self._calibrating = False

    # ---- shutdown -------------------------------------------------------------

    def shutdown(self):
        """Stop the robot, then close the port (safe to call more than once).

        Waits (briefly) for the firmware's DONE so the STOP surely left the
        port before it is closed.
        """
        with self._wire_lock:
            with self._lock:
                self._cmd = None
                self._closing = True  # no more VEL, no more publishing
            waiter = None
            if self._link.is_connected:
                waiter = self._send_and_watch(proto.stop(), lambda e: isinstance(e, proto.Done))
        try:
            self._await(waiter, SHUTDOWN_STOP_TIMEOUT_S)
        finally:
            self._link.close()


def main(args=None):
    """Entry point of `ros2 run mecbot driver`."""
    rclpy.init(args=args)
    node = None
    executor = MultiThreadedExecutor(num_threads=4)
    try:
        node = MecbotDriver()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # Ctrl-C / SIGTERM: rclpy's handler shut the context down
    except ValueError as err:  # an invalid parameter: say which, exit non-zero
        rclpy.logging.get_logger('mecbot_driver').fatal(str(err))
        sys.exit(2)
    finally:
        if node is not None:
            node.shutdown()  # STOP first, before anything else is torn down
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()

"""The mecbot ROS 2 driver node: thin rclpy glue over ROS-free parts.

* :mod:`ros2_mecbot.link`: the serial port, a reader thread (events stamped
  with their read time) and a writer thread that owns the wire;
* :mod:`ros2_mecbot.arbiter`: what the writer sends and when (newest
  cmd_vel, 20 ms pacing, keep-alive, deadman, hold, error recovery), all on
  the monotonic clock, never on the ROS clock or the executor;
* :mod:`ros2_mecbot.firmware_state`: the firmware's state from its replies,
  and futures for replies a service waits for;
* :mod:`ros2_mecbot.odometry`: pose arithmetic; :mod:`ros2_mecbot.protocol`:
  the codec.

The node subscribes cmd_vel and e_stop (on the command path's own thread;
the callbacks only convert, store and notify), publishes odom, tf,
joint_states and diagnostics (:mod:`ros2_mecbot.diagnostics`), and offers the
services stop, reset_odometry and set_odometry_pose, none of which blocks an
executor thread (stop is async and awaits a future). Features in their own
modules: the move action (:mod:`~.move_action`), the calibration action and
service (:mod:`~.calibration`), the wiring check and wheel health
(:mod:`~.bringup_services`), the e-stop (:mod:`~.e_stop`); each drives only
through its own ownership token from the arbiter. Firmware events are handled
on the link's reader thread.

Shutdown (:meth:`MecbotDriver.shutdown`, from the first SIGINT or SIGTERM):
the arbiter is sealed at once (only STOP goes out from then on), the final
STOP is waited for, goals in flight end aborted, then publishing stops and
the port closes.
"""

import contextlib
import gc
import math
import os
import signal
import sys
import threading
import time

from geometry_msgs.msg import TransformStamped, Twist, TwistStamped
from mecbot_interfaces.srv import SetOdometryPose
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
import rclpy.task
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from . import bringup_services, calibration, clock_watch, e_stop, frames, move_action
from . import protocol as proto
from .arbiter import CommandArbiter, Owner
from .command_path import CommandPath
from .diagnostics import DriverDiagnostics
from .driver_params import Config, covariance, ODOM_SOURCES, parameter_problem
from .driver_params import DEFAULT_JOINTS  # noqa: F401 (where tests and tools found it)
from .driver_params import ParameterError, PARAMETERS, valid_covariance
from .firmware_state import FirmwareState, FirmwareTracker, ReplyWaiters
from .lifecycle_bond import LifecycleBond
from .link import SerialLink
from .odometry import normalize_angle, OdometryFusion, Pose2D
from .pose_covariance import growth_problem, message_covariance

try:  # tf2_msgs has no PyPI wheel; on a real Jazzy install it is there.
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the installation
    TFMessage = None

GIL_HANDOFF_S = 0.0003  # the cmd_vel callback's pause after waking the writer
ODOM_FILL_PERIOD_S = proto.ODOM_PERIOD_S  # held pose at the ODOM rate when none streams
STOP_REPLY_TIMEOUT_S = 1.0
SHUTDOWN_STOP_TIMEOUT_S = 0.5
SHUTDOWN_GOALS_TIMEOUT_S = 2.0  # goals in flight end (aborted) within this after the STOP
SHUTDOWN_ANSWER_S = 0.2  # then the executor sends their answers


class _OdomMessages:
    """The odom, tf and joint_states messages, built once and refilled per publish."""

    def __init__(self, cfg, with_tf):
        self.odom = Odometry()
        self.odom.header.frame_id = cfg.odom_frame
        self.odom.child_frame_id = cfg.base_frame
        self.pose_floor = cfg.pose_covariance
        self.set_covariances(cfg.pose_covariance, cfg.twist_covariance)
        self.tf = None
        if with_tf:
            transform = TransformStamped()
            transform.header.frame_id = cfg.odom_frame
            transform.child_frame_id = cfg.base_frame
            self.tf = TFMessage(transforms=[transform])
        self.joints = JointState()
        self.joints.name = list(cfg.joint_names)
        self.joints.position = [0.0] * 4
        self.joints.velocity = [0.0] * 4

    def set_covariances(self, pose_diagonal, twist_diagonal):
        self.pose_floor = pose_diagonal
        self.odom.pose.covariance = covariance(pose_diagonal)
        self.odom.twist.covariance = covariance(twist_diagonal)

    def fill_odom(self, stamp, pose, twist, pose_growth=None):
        msg = self.odom
        msg.header.stamp = stamp
        if pose_growth is not None:
            msg.pose.covariance = message_covariance(pose_growth, self.pose_floor)
        position, orientation = msg.pose.pose.position, msg.pose.pose.orientation
        position.x, position.y = pose.x, pose.y
        orientation.z, orientation.w = math.sin(pose.theta / 2.0), math.cos(pose.theta / 2.0)
        velocity = msg.twist.twist
        velocity.linear.x, velocity.linear.y, velocity.angular.z = twist.vx, twist.vy, twist.wz
        if self.tf is not None:
            transform = self.tf.transforms[0]
            transform.header.stamp = stamp
            transform.transform.translation.x = pose.x
            transform.transform.translation.y = pose.y
            transform.transform.rotation = orientation
        return msg

    def fill_joints(self, stamp, positions, velocities):
        self.joints.header.stamp = stamp
        self.joints.position = positions
        self.joints.velocity = velocities
        return self.joints


SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE


class MecbotDriver(LifecycleNode):
    """Bridge between ROS topics/services and the mecbot firmware; a managed lifecycle node.

    * unconfigured: parameters declared, /diagnostics published; no port,
      no topics or services of the robot (motion is held: "inactive");
    * configure: opens the port and completes the handshake (STOP -> DONE),
      then creates the topics, services and actions; fails (with the reason
      in one log line and /diagnostics) when the port cannot be used;
    * activate: cmd_vel, moves, calibration and the wiring check drive;
      /odom, /tf and joint_states are published;
    * deactivate: STOP, and every motion source is held ("inactive" owner);
    * cleanup: the topics and services go, the port closes;
    * shutdown (from any state): the shutdown path (:meth:`shutdown`).

    With ``autostart`` (default) the node configures and activates itself
    (configure retried every ``reconnect_interval`` while the port cannot be
    used), as ``ros2 run mecbot driver`` always did.

    Parts a feature module (e.g. an action server) uses: :attr:`link`
    (:class:`~.link.SerialLink`), :attr:`arbiter` (what goes on the wire),
    :attr:`tracker` (firmware state), :attr:`replies` (futures for replies)
    and :meth:`ros_future` (await a concurrent future in an async callback).
    """

    def __init__(self, **kwargs):
        """Declare and check parameters; with autostart, configure and activate.

        Raises :class:`ParameterError` (after destroying the half-made node)
        when a parameter is unusable.
        """
        super().__init__('mecbot_driver', **kwargs)
        try:
            self._declare_parameters()
        except ParameterError:
            self.destroy_node()
            raise
        cfg = self._cfg = Config(self._param)
        self._lock = threading.Lock()          # tracker, odometry, counters
        self._publish_lock = threading.Lock()  # one publisher at a time: stamps in order
        self._closing = False                  # no publishing or logging once set
        self._last_stamp_ns = 0
        self._counters = {'rejected_cmd_vel': 0, 'odom_published': 0, 'odom_lines': 0}
        # What the firmware reports of itself: why it last booted, what it could not send.
        self._reset_cause = ''
        self._firmware_dropped = proto.Dropped(telemetry=0, input=0)
        self._link_state = 'starting'
        self._shutdown_lock = threading.RLock()  # RLock: the signal handler may re-enter
        self._final_stop = None                # (written, answered) futures once shut down
        self._shut_down = False
        self._in_flight = {}                   # feature -> requests running (shutdown waits)
        self._in_flight_changed = threading.Condition()

        # One pose from ODOM and the counts, stamped with the firmware's sampling time.
        self._odometry = OdometryFusion(cfg.odom_source, baud=cfg.baud,
                                        covariance_growth=self._param('pose_covariance_growth'))
        self.tracker = FirmwareTracker()
        self.replies = ReplyWaiters()
        self.arbiter = CommandArbiter(cmd_vel_timeout=cfg.cmd_vel_timeout,
                                      vel_rate=cfg.vel_rate,
                                      first_timeout=cfg.cmd_vel_first_timeout)

        self.arbiter.engage(Owner.INACTIVE, 'unconfigured')  # nothing drives until active
        self._active = False                   # publishing /odom, /tf, joint_states
        self._interfaces = False               # configured: topics, services, actions exist
        self._interfaces_state = {}            # what they knew, kept across a cleanup
        self._last_configure_problem = None
        self._retry_timer = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.command_path = None
        self._odom_pub = self._joint_pub = self._tf_pub = None
        self._msgs = None

        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        # Feature modules: each drives only through its own token from the arbiter.
        self.event_listeners = []  # their (event, stamp) callbacks, run on the reader thread
        self.diagnostic_providers = []  # their DiagnosticStatus makers, after the driver's own
        self.diagnostic_values = []  # their key/value makers, in the driver's own status
        self._twist_covariance_factor = 1.0
        # One link for the node's life, started by configure and closed by cleanup: its
        # explanation of a port problem is logged once per cause across the retries.
        self.link = self._link = SerialLink(
            cfg.port, baud=cfg.baud, arbiter=self.arbiter,
            on_stamped_event=self._on_event, on_state=self._on_link_state,
            on_write=self._on_write, reconnect_interval=self._param('reconnect_interval'),
            writer_priority=self._param('writer_priority'), logger=self.get_logger(),
            on_reader_tick=self._fill_odometry, reader_tick_period=ODOM_FILL_PERIOD_S)
        self.diagnostics = DriverDiagnostics(self, self._param('diagnostics_period'))
        self._sim_time_watch = clock_watch.watch(self)  # use_sim_time without /clock: warn
        self._bond = LifecycleBond(self, self._param('bond_heartbeat_period'))
        if self._param('autostart'):
            self._autostart()

    # ---- lifecycle ------------------------------------------------------------

    @property
    def lifecycle_state(self):
        """Return the lifecycle state's label: 'unconfigured', 'inactive', 'active', ..."""
        return self._state_machine.current_state[1]

    def _autostart(self):
        if self.lifecycle_state != 'unconfigured' or self._shut_down:
            self._stop_retrying()
            return
        if self.trigger_configure() == SUCCESS:
            self._stop_retrying()
            self.trigger_activate()
        elif self._retry_timer is None:
            self._retry_timer = self.create_timer(self._param('reconnect_interval'),
                                                  self._autostart, clock=self._steady)

    def _stop_retrying(self):
        if self._retry_timer is not None:
            self.destroy_timer(self._retry_timer)
            self._retry_timer = None

    def on_configure(self, state):
        """Open the port and complete the handshake; then create the robot's interfaces."""
        try:
            # The interfaces first: their listeners must see the boot banner (the
            # calibration in use, the top rates moves are scaled to).
            self._create_interfaces()
            problem = self._connect()
            if problem is not None:
                self._destroy_interfaces()
                # The link logs its own explanation once per cause; a timeout is ours.
                if problem != self._last_configure_problem and not self._link.problem:
                    self.get_logger().error('configure failed: %s' % problem)
                self._last_configure_problem = problem
                return FAILURE
            self._last_configure_problem = None
            cfg = self._cfg
            self.get_logger().info(
                'mecbot driver on %s at %d baud: odometry from %s, deadman %.2f s, keep-alive '
                '%.0f Hz, /tf %s; configured' % (
                    cfg.port, cfg.baud, cfg.odom_source, cfg.cmd_vel_timeout, cfg.vel_rate,
                    '%s -> %s' % (cfg.odom_frame, cfg.base_frame)
                    if self._tf_pub is not None else 'off'))
            return SUCCESS
        except Exception as error:  # rclpy would turn it into ERROR without a word
            self.get_logger().error('configure raised %r' % (error,))
            self._destroy_interfaces()
            self._link.close()
            return FAILURE

    def _connect(self):
        """Start the link and wait for its first outcome; None when connected, else why not."""
        link = self._link
        reported = link.problems_reported
        link.start()
        deadline = time.monotonic() + self._param('connect_timeout')
        while time.monotonic() < deadline:
            if link.state == 'connected':
                return None
            if link.problems_reported > reported:
                break  # the port cannot be opened, or the firmware did not answer
            time.sleep(0.01)
        problem = link.problem or 'no answer from %s within %.0f s' % (
            self._cfg.port, self._param('connect_timeout'))
        link.close()
        return problem

    def on_activate(self, state):
        """Let cmd_vel, moves, calibration and the wiring check drive; publish odometry."""
        self._active = True
        self.arbiter.disengage(Owner.INACTIVE, hold='activated')
        self.get_logger().info('active: cmd_vel, moves, calibration and the wiring check drive')
        self._bond.form()  # for a Nav2 lifecycle_manager, as nav2_util's nodes do
        return SUCCESS

    def on_deactivate(self, state):
        """Brake and hold every motion source (the 'inactive' owner); goals end aborted."""
        self.arbiter.engage(Owner.INACTIVE, 'deactivated')  # STOP at once
        self._active = False
        self._bond.break_()
        self.get_logger().info('inactive: robot braked, every motion source held')
        return SUCCESS

    def on_cleanup(self, state):
        """Destroy the robot's interfaces and close the port."""
        self.arbiter.engage(Owner.INACTIVE, 'unconfigured')
        self._destroy_interfaces()
        self._link.close()
        self.get_logger().info('cleaned up: %s closed' % self._cfg.port)
        return SUCCESS

    def on_shutdown(self, state):
        """Run the shutdown path: STOP first (only STOP from here on), then close everything."""
        self._stop_retrying()
        self.shutdown(wait_for_goals=False)  # on the executor's thread: it cannot wait
        return SUCCESS

    def on_error(self, state):
        """Brake, hold and close after a failed transition (back to unconfigured)."""
        self.arbiter.engage(Owner.INACTIVE, 'error in a transition')
        self._active = False
        self._bond.break_()
        self._destroy_interfaces()
        self._link.close()
        return SUCCESS

    def _create_interfaces(self):
        cfg = self._cfg
        self._odom_pub = self.create_publisher(Odometry, 'odom', 10)
        self._joint_pub = self.create_publisher(JointState, 'joint_states', 10)
        self._tf_pub = None
        if self._param('publish_tf'):
            if TFMessage is None:
                self.get_logger().warning(
                    'publish_tf is true but tf2_msgs is not importable: no /tf will be '
                    'published (install ros-jazzy-tf2-msgs); odom is still published')
            else:
                self._tf_pub = self.create_publisher(TFMessage, '/tf', 100)
        with self._publish_lock:
            self._msgs = _OdomMessages(cfg, self._tf_pub is not None)
            self._msgs.set_covariances(cfg.pose_covariance, [
                v * self._twist_covariance_factor for v in cfg.twist_covariance])
        # Reentrant: rclpy keeps a callback group busy for as long as an async callback
        # awaits; in the default (exclusive) group a STOP waiting for DONE would hold
        # off the other services.
        group = ReentrantCallbackGroup()
        self._robot_services = [
            self.create_service(Trigger, 'stop', self._on_stop, callback_group=group),
            self.create_service(Trigger, 'reset_odometry', self._on_reset_odometry),
            self.create_service(SetOdometryPose, 'set_odometry_pose',
                                self._on_set_odometry_pose)]
        # What the firmware said of its calibration outlives a cleanup (a board that does
        # not reset when the port reopens prints no banner again).
        previous = self._interfaces_state
        self.move_server = move_action.attach(self, previous.get('move'))
        self.calibration = calibration.attach(self, previous.get('calibration'))
        self.wiring_check, self.wheel_health = bringup_services.attach(self, self.move_server)
        self.command_path = CommandPath(self)
        cmd_type = TwistStamped if self._param('cmd_vel_stamped') else Twist
        # Depth 1: only the newest command matters; a burst must not queue up.
        self.command_path.subscribe(cmd_type, 'cmd_vel', self._on_cmd_vel, 1)
        self.e_stop = e_stop.EStop(self, self.command_path)
        self.diagnostic_values = [self.e_stop.diagnostic_values,
                                  self.calibration.diagnostic_values]
        self.command_path.start()
        self._interfaces = True

    def _destroy_interfaces(self):
        if not self._interfaces:
            return
        self._interfaces = False
        self.command_path.close()  # first: no cmd_vel or e_stop from here on
        self._interfaces_state = {'move': self.move_server.calibration_state(),
                                  'calibration': self.calibration.calibration_state()}
        self.e_stop.destroy()
        for feature in (self.move_server, self.calibration, self.wiring_check):
            feature.destroy()
        self.event_listeners = []
        self.diagnostic_providers = []
        self.diagnostic_values = []
        for service in self._robot_services:
            self.destroy_service(service)
        with self._publish_lock:
            publishers, self._msgs = (self._odom_pub, self._joint_pub, self._tf_pub), None
            self._odom_pub = self._joint_pub = self._tf_pub = None
        for publisher in publishers:
            if publisher is not None:
                self.destroy_publisher(publisher)

    # ---- state for callers and tests ------------------------------------------

    def publish_diagnostics(self):
        """Publish /diagnostics now (a feature's status just changed), besides the timer."""
        self.diagnostics.publish()

    @contextlib.contextmanager
    def in_flight(self, feature):
        """Mark a request of feature as running (a goal, a service call); shutdown waits."""
        with self._in_flight_changed:
            self._in_flight[feature] = self._in_flight.get(feature, 0) + 1
        try:
            yield
        finally:
            with self._in_flight_changed:
                self._in_flight[feature] -= 1
                if not self._in_flight[feature]:
                    del self._in_flight[feature]
                self._in_flight_changed.notify_all()

    def requests_in_flight(self):
        """Return {feature: requests running}."""
        with self._in_flight_changed:
            return dict(self._in_flight)

    def publish_guarded(self, publisher, msg):
        """Publish msg unless the node is closing (any thread)."""
        with self._publish_lock:
            if not self._closing:
                publisher.publish(msg)

    def figures(self):
        """Return a snapshot of the counters /diagnostics shows."""
        with self._lock:
            return {'odom_published': self._counters['odom_published'],
                    'odom_lines': self._counters['odom_lines'],
                    'counters': self._stats, 'dropped': self._firmware_dropped}

    @property
    def closing(self):
        """Return True once no more publishing or logging happens (shutdown)."""
        return self._closing

    @property
    def port(self):
        """Return the serial port's name."""
        return self._cfg.port

    @property
    def reset_cause(self):
        """Return the firmware's last RESET,<cause> ('' before one)."""
        return self._reset_cause

    @property
    def link_problem(self):
        """Return why the link is not connected, in a user's words ('' if not known)."""
        link = getattr(self, 'link', None)
        return link.problem if link is not None else ''

    def scale_twist_covariance(self, factor):
        """Publish the twist covariance as the configured one times factor (wheel health)."""
        self._twist_covariance_factor = factor
        with self._lock:
            self._odometry.covariance.slip_factor = factor  # the pose's grows faster too
        cfg = self._cfg
        with self._publish_lock:
            if self._msgs is not None:  # else configure sets it
                self._msgs.set_covariances(cfg.pose_covariance,
                                           [v * factor for v in cfg.twist_covariance])

    @property
    def link_state(self):
        """Return the serial link state ('connected', 'disconnected', ...)."""
        return self._link_state

    @property
    def firmware_state(self):
        """Return the firmware state (a FirmwareState; compares equal to 'idle', ...)."""
        return self.tracker.state

    @property
    def _stats(self):
        """Return the driver's, the tracker's and the odometry's counters in one dict."""
        stats = dict(self.tracker.counters)
        stats.update(self._counters)
        stats.update(self._odometry.figures())
        return stats

    @property
    def _last_error(self):
        return self.tracker.last_error

    @property
    def _hold(self):
        return self.arbiter.hold

    # ---- parameters -------------------------------------------------------

    def _param(self, name):
        return self.get_parameter(name).value

    def _declare_parameters(self):
        for name, default, descriptor in PARAMETERS:
            try:
                self.declare_parameter(name, default, descriptor)
            except ParameterException as error:
                override = self._parameter_overrides.get(name)
                value = override.value if override is not None else None
                raise ParameterError(parameter_problem(name, error, value)) from None
        problem = self._static_problem(self._param)
        if problem:
            raise ParameterError(problem)

    @staticmethod
    def _static_problem(p):
        if p('odom_source') not in ODOM_SOURCES:
            return "parameter odom_source must be 'odom' or 'encoders', got %r" % (
                p('odom_source'),)
        if len(p('wheel_joint_names')) != 4:
            return 'parameter wheel_joint_names needs four names (FL, FR, RL, RR)'
        for name in ('pose_covariance_diagonal', 'twist_covariance_diagonal'):
            if not valid_covariance(p(name)):
                return 'parameter %s needs six finite non-negative values' % name
        if growth_problem(p('pose_covariance_growth')):
            return 'parameter pose_covariance_growth %s' % growth_problem(
                p('pose_covariance_growth'))
        for name in ('odom_frame', 'base_frame', 'frame_prefix'):
            if frames.frame_problem(name, p(name)):
                return 'parameter %s' % frames.frame_problem(name, p(name))
        return None

    def _on_set_parameters(self, params):
        for param in params:
            if param.name.endswith('covariance_diagonal'):
                if not valid_covariance(list(param.value or [])):
                    return SetParametersResult(
                        successful=False, reason='%s needs six finite non-negative values'
                        % param.name)
            if param.type_ == Parameter.Type.DOUBLE and not math.isfinite(param.value):
                return SetParametersResult(successful=False,
                                           reason='%s must be finite' % param.name)
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params):
        # Refresh the cached values the hot paths read; the arbiter's timing at once.
        self._cfg = cfg = Config(self._param)
        names = {param.name for param in params}
        if names & {'cmd_vel_timeout', 'vel_rate', 'cmd_vel_first_timeout'}:
            self.arbiter.configure(cmd_vel_timeout=cfg.cmd_vel_timeout, vel_rate=cfg.vel_rate,
                                   first_timeout=cfg.cmd_vel_first_timeout)
        if names & {'pose_covariance_diagonal', 'twist_covariance_diagonal'}:
            with self._publish_lock:
                if self._msgs is not None:
                    self._msgs.set_covariances(cfg.pose_covariance, [
                        v * self._twist_covariance_factor for v in cfg.twist_covariance])

    # ---- commands ---------------------------------------------------------

    def _on_cmd_vel(self, msg):
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        try:
            wire = proto.twist_to_wire(twist.linear.x, twist.linear.y, twist.angular.z,
                                       max_wheel_speed=self._cfg.max_wheel_speed)
        except ValueError as err:
            self._counters['rejected_cmd_vel'] += 1
            stopped = self.arbiter.reject_command()  # one STOP for a flood, not one per message
            self.get_logger().warning('rejected cmd_vel (%s)%s' % (
                err, ': stopping' if stopped else ''), throttle_duration_sec=1.0)
            return
        # The arbiter decides in one step: drive, end a move (the operator takes over),
        # or ignore it because another owner holds the robot (the reason comes back).
        ignored = self.arbiter.command_velocity(wire)  # the writer thread does the rest
        if ignored:
            self.get_logger().warning('cmd_vel ignored: %s' % ignored, throttle_duration_sec=5.0)
            return
        if ignored is not None:
            return  # a zero command during a move: ignored quietly
        # Hand the GIL to the writer just woken: otherwise it waits until this thread
        # has rebuilt the executor's wait set (measured: callback to write p50 0.78 ms,
        # p99 1.45 ms; with this pause 0.28 / 0.65 ms). sched_yield() alone was too
        # short for the writer to wake on the other core and ask for the GIL.
        time.sleep(GIL_HANDOFF_S)

    def _on_write(self, data, started_at):
        # Writer thread: note what the firmware will answer to. Keep it tiny.
        with self._lock:
            self.tracker.command_written(data, started_at)
        if data.startswith(b'VEL,'):
            self.diagnostics.vel_written(started_at)

    # ---- firmware events (reader thread) -------------------------------------

    def _on_event(self, event, stamp):
        with self._lock:
            stop_reply = self.tracker.on_event(event, stamp.monotonic, self.arbiter.driving)
        if isinstance(event, proto.FirmwareError) and event.latching:
            self.arbiter.firmware_error(event.kind, event.text)
        elif isinstance(event, proto.Ready):
            self.arbiter.firmware_reset()
        # Waiters before handlers: a service waiting for DONE sees it even if a handler fails.
        self.replies.offer(event, stop_reply)
        if not self._closing:
            self._feed_odometry(event, stamp)
        handler = self._EVENT_HANDLERS.get(type(event))
        if handler is not None and not self._closing:
            handler(self, event, stamp)
        for listener in self.event_listeners:
            try:
                listener(event, stamp)
            except Exception as error:  # one feature's bug must not starve the others
                self.get_logger().error('event listener %r failed: %r' % (listener, error),
                                        throttle_duration_sec=1.0)

    def _feed_odometry(self, event, stamp):
        # Every event: ODOM, ENC and TEST give samples; OK, ENC_RESET and READY tell
        # the fusion where the counts and ODOM intervals restart.
        with self._lock:
            if isinstance(event, proto.Odom):
                self._counters['odom_lines'] += 1
            sample = self._odometry.on_event(event, stamp.monotonic)
        if sample is not None:
            self._publish_sample(sample)

    def _on_error(self, event, _stamp):
        if not event.latching:
            self.get_logger().warning('firmware rejected a line: ERROR: %s' % event.text,
                                      throttle_duration_sec=1.0)
            return
        if event.kind == 'Watchdog':
            self.get_logger().warning('firmware watchdog tripped (no VEL for 200 ms); '
                                      'recovering on the next command')
        else:
            self.get_logger().error('firmware error: %s; robot braked, driving held until '
                                    'cmd_vel is zero or quiet' % event.text)

    def _on_stall(self, event, _stamp):
        self.get_logger().error('wheel %s stalled at %d ticks' % (event.wheel, event.pos))

    def _on_reset_cause(self, event, _stamp):
        with self._lock:
            self._reset_cause = event.cause
            self._firmware_dropped = proto.Dropped(telemetry=0, input=0)  # counts since boot
        if event.cause == 'watchdog':
            self.get_logger().error('firmware was reset by its hardware watchdog: it hung '
                                    '(see msg_docs/protocol.md 12.1); motors were braked at boot')

    def _on_dropped(self, event, _stamp):
        with self._lock:
            before, self._firmware_dropped = self._firmware_dropped, event
        if event.input > before.input:
            self.get_logger().warning('firmware discarded %d input line(s) unread: the host '
                                      'sends faster than the link answers'
                                      % (event.input - before.input),
                                      throttle_duration_sec=5.0)

    _EVENT_HANDLERS = {
        proto.ResetCause: _on_reset_cause,
        proto.Dropped: _on_dropped,
        proto.FirmwareError: _on_error,
        proto.Stall: _on_stall,
    }

    def _on_link_state(self, state):
        # The link logs its own transitions; a 'firmware_reset' notice is handled by
        # the READY event handler.
        if state == 'firmware_reset':
            return
        self._link_state = state
        if state == 'disconnected':
            with self._lock:
                self.tracker.link_lost()
                self._odometry.link_lost()
            self.replies.give_up_all()  # a service waiting for a reply learns at once

    # ---- publishing ------------------------------------------------------------

    def _stamp(self, monotonic_s):
        """ROS time of the monotonic instant monotonic_s (never going backwards)."""
        lag_ns = int((time.monotonic() - monotonic_s) * 1e9)
        stamp_ns = max(self.get_clock().now().nanoseconds - lag_ns, self._last_stamp_ns)
        self._last_stamp_ns = stamp_ns
        return Time(nanoseconds=stamp_ns).to_msg()

    def _publish_sample(self, sample):
        # Reader thread only (events and the fill); the lock keeps shutdown from racing
        # it. Stamps on /odom, /tf and joint_states never go backwards. The stamp is when
        # the firmware read the counts (its t_us, mapped), not when this runs.
        with self._publish_lock:
            if self._closing or not self._active or self._msgs is None:
                return  # inactive (lifecycle): the pose is still integrated, not published
            with self._lock:
                self._counters['odom_published'] += 1
            stamp = self._stamp(sample.stamp)
            self._odom_pub.publish(self._msgs.fill_odom(stamp, sample.pose, sample.twist,
                                                        sample.pose_covariance))
            if self._tf_pub is not None:
                self._tf_pub.publish(self._msgs.tf)
            if sample.kind != 'odom-unpaired':  # that one brought no counts
                self._joint_pub.publish(self._msgs.fill_joints(
                    stamp, list(sample.wheel_positions), list(sample.wheel_velocities)))

    def _fill_odometry(self, now):
        # Reader thread, every ODOM_FILL_PERIOD_S while the port is open (no executor
        # timer: that was 20 of its 31 wake-ups a second). Samples stream at 20 Hz in
        # every state but IDLE and ERROR (there only while a wheel turns, and at 1 Hz).
        # Once the counts showed the rest, publish the held pose with zero twist at
        # 20 Hz so consumers such as Nav2 always have a recent transform. A late
        # sample in a streaming state is not papered over: the gap stays visible; so
        # does a lost link. An ODOM whose ENC was lost goes out here. No hold while a
        # motion command awaits its reply: the wheels may turn from its write on, and
        # a late reader (its reply and the first ENC unread) would stamp the rest pose
        # at a moment the robot was already moving. _on_write notes the command under
        # this lock before the write, so a hold that passes here is stamped before it.
        with self._lock:
            sample = self._odometry.flush(now)
            if (sample is None and self._link_state == 'connected'
                    and self.tracker.state in (FirmwareState.IDLE, FirmwareState.ERROR)
                    and not self.tracker.motion_owed(now)):
                sample = self._odometry.hold(now)
        if sample is not None:
            self._publish_sample(sample)

    # ---- services (none blocks an executor thread) ----------------------------------

    def ros_future(self, future, timeout=None):
        """Return an rclpy Future that completes with a concurrent future's result.

        Await it in an async callback: the executor thread is free meanwhile.
        After ``timeout`` seconds it completes with None.
        """
        ros_future = rclpy.task.Future(executor=self.executor)
        # A done callback makes set_result (from another thread) wake the executor.
        ros_future.add_done_callback(lambda _f: None)
        once = threading.Lock()

        def complete(value):
            with once:
                if not ros_future.done():
                    ros_future.set_result(value)

        future.add_done_callback(lambda f: complete(None if f.exception() else f.result()))
        if timeout is not None:
            timer = threading.Timer(timeout, complete, (None,))
            timer.daemon = True
            timer.start()
            ros_future.add_done_callback(lambda _f: timer.cancel())
        return ros_future

    async def _on_stop(self, _request, response):
        reply = self.replies.expect_stop_reply(STOP_REPLY_TIMEOUT_S)
        written = self.arbiter.stop(hold='stop service called')
        written.add_done_callback(lambda f: f.result() is None and self.replies.give_up(reply))
        answer = await self.ros_future(reply)
        response.success = answer is not None
        response.message = ('robot stopped; cmd_vel is ignored until it is zero or quiet'
                            if answer is not None else
                            'no DONE from the firmware (link %s)' % self._link_state)
        return response

    def _on_reset_odometry(self, _request, response):
        with self._lock:
            self._odometry.reset_pose(Pose2D(), at=time.monotonic())
        response.success = True
        response.message = 'odometry pose reset to the origin (a jump in /odom)'
        return response

    def _on_set_odometry_pose(self, request, response):
        values = (request.x, request.y, request.yaw)
        if not all(math.isfinite(v) for v in values):
            response.success = False
            response.message = 'pose must be finite, got x=%r y=%r yaw=%r' % values
            return response
        pose = Pose2D(request.x, request.y, normalize_angle(request.yaw))
        with self._lock:
            self._odometry.reset_pose(pose, at=time.monotonic())
        response.success = True
        response.message = ('odometry pose set to x=%.3f y=%.3f yaw=%.3f (a jump in /odom)'
                            % (pose.x, pose.y, pose.theta))
        return response

    # ---- shutdown -------------------------------------------------------------

    def destroy_node(self):
        """Stop the command path's thread first (shutdown() is not implied)."""
        command_path = getattr(self, 'command_path', None)  # None: __init__ failed early
        if command_path is not None:
            command_path.close()
        return super().destroy_node()

    def begin_shutdown(self, reason='the driver is shutting down: STOP sent'):
        """Seal the arbiter: the final STOP is queued, and only STOP goes out from now on.

        Quick and safe from a signal handler (it only queues); the first step
        of :meth:`shutdown`, which the lifecycle's shutdown uses too. Every
        owner's token ends with reason (goals in flight end aborted).
        Returns the (written, answered) futures of the final STOP.
        """
        with self._shutdown_lock:
            if self._final_stop is None:
                answered = self.replies.expect_stop_reply()  # before the STOP can be written
                self._final_stop = (self.arbiter.shut_down(reason), answered)
            return self._final_stop

    def shutdown(self, wait_for_goals=True):
        """Stop the robot, let goals in flight end, stop publishing and logging, close the port.

        Safe to call more than once. From its first step only STOP reaches
        the wire (:meth:`begin_shutdown`). The final STOP is waited for
        (its write, then the firmware's DONE, SHUTDOWN_STOP_TIMEOUT_S each);
        unanswered, it is sent once more. Then the goals and service calls in
        flight get their aborted answers (while the executor still spins:
        not when called on the executor's own thread, ``wait_for_goals=False``).
        """
        with self._shutdown_lock:
            if self._shut_down:
                return
            self._shut_down = True
        written, answered = self.begin_shutdown()
        self._stop_retrying()
        if self.command_path is not None:
            self.command_path.close()  # no cmd_vel or e_stop callback after this
        outcome = self._await_final_stop(written, answered)
        self._bond.break_()  # after the STOP: the manager learns this node left on purpose
        if wait_for_goals:
            self._await_requests(SHUTDOWN_GOALS_TIMEOUT_S)
        with self._publish_lock:
            self._closing = True  # no more publishing or handler logging
        left = self.requests_in_flight()
        self.get_logger().info('shutting down: %s%s; closing %s' % (
            outcome, '' if not left else '; still running: %s' % ', '.join(sorted(left)),
            self._cfg.port))
        self._link.close()

    def _await_final_stop(self, written, answered):
        """Wait for the final STOP's write and answer; return what happened, in words."""
        def result(future, timeout):
            try:
                return future.result(timeout)
            except Exception:  # a timeout
                return None
        if result(written, SHUTDOWN_STOP_TIMEOUT_S) is None:
            self.replies.give_up(answered)
            return 'no link to send STOP on'
        if result(answered, SHUTDOWN_STOP_TIMEOUT_S) is not None:
            return 'robot stopped (STOP answered)'
        # Unanswered (lost on the wire, or a firmware that hangs): once more, STOP only.
        again = self.replies.expect_stop_reply(SHUTDOWN_STOP_TIMEOUT_S)
        if result(self.arbiter.stop(), SHUTDOWN_STOP_TIMEOUT_S) is None:
            self.replies.give_up(again)
        if result(again, SHUTDOWN_STOP_TIMEOUT_S) is not None:
            return 'robot stopped (the second STOP answered)'
        return 'STOP sent twice, no answer (link %s)' % self._link_state

    def _await_requests(self, timeout):
        deadline = time.monotonic() + timeout
        with self._in_flight_changed:
            if not self._in_flight:
                return
            while self._in_flight:
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self._in_flight_changed.wait(left)
        # rclpy sends an action's result from a task the executor runs after the goal's
        # callback returned: give it that turn before the executor stops.
        time.sleep(SHUTDOWN_ANSWER_S)


def _raise_other_threads(node):
    """Run the driver process's other threads at SCHED_FIFO one below the writer.

    The writer needs the Python GIL: a normal-priority thread holding it
    (executor, reader, DDS) could be preempted by any busy process, and the
    writer would wait for it (priority inversion; measured: keep-alive gaps
    up to 190 ms with four busy loops on two cores, 109 ms with this). Only
    for the driver's own process (main), never for a process that embeds the
    node. Silent when not granted: the writer's log line already says so.
    """
    priority = node.get_parameter('writer_priority').value - 1
    if priority < 1 or not hasattr(os, 'sched_setscheduler') \
            or not os.path.isdir('/proc/self/task'):
        return
    writer = node.link.writer_thread_id
    raised = 0
    for name in os.listdir('/proc/self/task'):
        tid = int(name)
        if tid == writer:
            continue
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            raised += 1
        except ProcessLookupError:
            continue  # a thread that has just ended
        except (OSError, ValueError):
            return
    node.get_logger().info('driver threads at real-time priority (SCHED_FIFO %d, %d threads;'
                           ' serial writer above them)' % (priority, raised))


# Chosen by measurement (harness/bench/executors.py): at full telemetry a
# SingleThreadedExecutor cost 3.0-4.4 % of a core, MultiThreadedExecutor(4) 6.6-7.4 %,
# rclpy's experimental EventsExecutor 9-25 % (6-20 % idle; it did not exit on SIGINT).
make_executor = SingleThreadedExecutor


def main(args=None):
    """Entry point of `ros2 run mecbot driver`.

    SIGINT and SIGTERM are the driver's own: STOP first, then publishing
    and logging end, then the ROS context goes (rclpy's handlers would
    invalidate the context first, and every later log line would fail).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop_requested = threading.Event()
    made = []

    def on_signal(*_):
        # From the first signal only STOP reaches the wire: seal the arbiter now (it
        # only queues), not when the main thread gets round to the rest of shutdown().
        stop_requested.set()
        if made:
            made[0].begin_shutdown()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, on_signal)
    try:
        node = MecbotDriver()
        made.append(node)
    except ParameterError as err:  # one clear line, no traceback
        print('mecbot_driver: %s' % err, file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        sys.exit(2)
    _raise_other_threads(node)  # before the executor thread starts: it inherits the policy
    # What exists now lives as long as the process: a full collection would
    # scan it all (~15 ms with the GIL held, so the writer would wait) for nothing.
    gc.freeze()
    executor = make_executor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, name='mecbot-executor', daemon=True)
    spinner.start()
    if stop_requested.is_set():  # a signal came while the node was being made
        node.begin_shutdown()
    try:
        while not stop_requested.wait(0.5):
            if not spinner.is_alive() or node.lifecycle_state == 'finalized':
                break  # the executor died (it logged why), or a lifecycle shutdown
            if node.command_path is not None and node.command_path.thread.ident \
                    and not node.command_path.alive and node.lifecycle_state == 'active':
                break  # the command path's thread died (it logged why)
    finally:
        node.shutdown()           # STOP first, goals end, then no more publishing/logging
        executor.shutdown(timeout_sec=1.0)
        spinner.join(1.0)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()

"""Bring-up features of the driver: the wiring check service and wheel-health diagnostics.

* ``check_wiring`` (mecbot_interfaces/srv/CheckWiring): runs the stages of
  :mod:`ros2_mecbot.wiring_check` on a worker thread (its steps are timed:
  TMOTOR, wait, retarget, wait, STOP), so the async service callback only
  awaits a future and no executor thread blocks. The check owns the robot
  (a :class:`~.arbiter.Token` of :attr:`~.arbiter.Owner.WIRING_CHECK`):
  refused while another owner holds it (a move, a calibration, cmd_vel
  driving, the e-stop, "inactive"), and cmd_vel cannot drive during the
  check. STOP at the end, and on any failure; /stop, the e-stop,
  deactivate and shutdown end it at once (their STOP brakes the motor).
* wheel health (:mod:`ros2_mecbot.wheel_health`): every ENC line of
  VELOCITY or MOVING feeds the residual; a ``<node>: wheel health`` status on
  /diagnostics (in the driver's array each diagnostics period, and at once
  when it turns WARN or back to OK) names the suspect wheel, and the odometry twist covariance is
  inflated while the residual is large.
"""

from __future__ import annotations

import concurrent.futures
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from mecbot_interfaces.msg import WheelCheck
from mecbot_interfaces.srv import CheckWiring
from rclpy.callback_groups import ReentrantCallbackGroup

from . import protocol as proto
from . import wheel_health
from . import wiring_check
from .arbiter import Owner, Refused
from .firmware_state import FirmwareState

STOP_TIMEOUT_S = 1.0
ACK_TIMEOUT_S = 1.0
REST_S = 0.3
"""Pause after each STOP: the braked wheel comes to rest before the next motor."""
COVARIANCE_STEP = 0.25
"""Re-publish the covariance only when the inflation factor changed by this share."""


class CheckFailed(RuntimeError):
    """The check could not go on (no reply, BUSY, link lost); the message says why."""


class _Recorder:
    """Collects (monotonic time, counts) of TEST or ENC lines (a ReplyWaiters predicate)."""

    def __init__(self, kind):
        self.kind = kind
        self.lock = threading.Lock()
        self.samples = []

    def __call__(self, event, _stop_reply):
        if isinstance(event, self.kind):
            with self.lock:
                self.samples.append((time.monotonic(), event.counts))
        return False

    def take(self):
        with self.lock:
            samples, self.samples = self.samples, []
        return samples


class WiringCheckService:
    """The check_wiring service of one driver node."""

    def __init__(self, node):
        """Create the service on node (a MecbotDriver)."""
        self._node = node
        self._token = None  # the running check's ownership (its worker thread's)
        self._service = node.create_service(CheckWiring, 'check_wiring', self._on_request,
                                            callback_group=ReentrantCallbackGroup())

    def destroy(self):
        """Destroy the service (the driver's cleanup)."""
        self._node.destroy_service(self._service)

    async def _on_request(self, request, response):
        node = self._node
        stage = request.stage or CheckWiring.Request.STAGE_MOTORS
        problem = self._request_problem(request, stage)
        token = None
        if problem is None:
            try:
                token = node.arbiter.acquire(Owner.WIRING_CHECK, detail=stage)
            except Refused as refused:
                problem = refused.reason
        if problem is None:
            problem = self._motion_problem()
            if problem is not None:
                token.release()
        if problem is not None:
            response.success = False
            response.message = problem
            node.get_logger().warning('check_wiring refused: %s' % problem)
            return response
        # The outcome is logged before the request leaves in_flight: a shutdown waits
        # for that, so its closing line comes after (not before) the check's last word.
        with node.in_flight('wiring check'):
            done = concurrent.futures.Future()
            worker = threading.Thread(target=self._work, args=(token, request, stage, done),
                                      name='mecbot-wiring-check', daemon=True)
            worker.start()
            outcome = await node.ros_future(done)
            if isinstance(outcome, Exception) or outcome is None:
                response.success = False
                response.message = 'wiring check failed: %s' % (outcome or 'no result')
                node.get_logger().error(response.message)
                return response
            verdicts, pending = outcome
            response.results = [_to_msg(verdicts[w]) for w in proto.WHEELS if w in verdicts]
            response.needs_hand_check = pending
            response.success = all(v.ok for v in verdicts.values())
            response.message = wiring_check.summary(verdicts)
            node.get_logger().info('wiring check (%s): %s' % (stage, response.message))
            return response

    def _request_problem(self, request, stage):
        node = self._node
        wheels = list(request.wheels)
        if stage not in (CheckWiring.Request.STAGE_MOTORS, CheckWiring.Request.STAGE_HAND):
            return 'unknown stage %r: use motors or hand' % stage
        unknown = [w for w in wheels if w not in proto.WHEELS]
        if unknown:
            return 'unknown wheel(s) %s: use FL FR RL RR' % ' '.join(unknown)
        if stage == CheckWiring.Request.STAGE_HAND and not wheels:
            return 'the hand stage needs the wheels you roll (e.g. wheels: [FL])'
        if request.pwm and not wiring_check.MIN_PWM <= request.pwm <= proto.PWM_LIMIT:
            return 'pwm must be %d..%d (0: default %d), got %d' % (
                wiring_check.MIN_PWM, proto.PWM_LIMIT, wiring_check.DEFAULT_PWM, request.pwm)
        if not 0 <= request.duration <= wiring_check.MAX_DURATION_S:
            return 'duration must be 0..%.0f s, got %g' % (wiring_check.MAX_DURATION_S,
                                                           request.duration)
        if node.link_state != 'connected':
            return 'serial link %s' % node.link_state
        return None

    def _motion_problem(self):
        state = self._node.firmware_state
        if state in (FirmwareState.MOVING, FirmwareState.VELOCITY, FirmwareState.CALIBRATING):
            return 'the robot is %s: it must stand still (stop it first)' % state
        return None

    # ---- worker thread ---------------------------------------------------------------

    def _work(self, token, request, stage, done):
        self._token = token
        try:
            if stage == CheckWiring.Request.STAGE_HAND:
                result = self._hand_stage(list(request.wheels),
                                          request.duration or wiring_check.DEFAULT_HAND_S)
            else:
                result = self._motors_stage(list(request.wheels) or list(proto.WHEELS),
                                            request.pwm or wiring_check.DEFAULT_PWM,
                                            request.duration or wiring_check.DEFAULT_PHASE_S)
        except Exception as error:  # reported to the caller, never lost
            result = error
        try:
            if token.active:  # else the STOP that ended it (/stop, e-stop, shutdown) braked
                self._stop()  # the motors stop before anyone hears the result
        except CheckFailed as error:
            result = result if isinstance(result, Exception) else error
        finally:
            token.release()
            done.set_result(result)

    def _check_owner(self):
        token = self._token
        if not token.active:  # /stop, the e-stop, deactivate or shutdown took the robot
            raise CheckFailed(token.end_reason)

    def _stop(self):
        self._check_owner()
        reply = self._node.replies.expect_stop_reply(STOP_TIMEOUT_S)
        self._token.stop()
        if reply.result() is None:
            self._check_owner()
            raise CheckFailed('no DONE to STOP (serial link %s)' % self._node.link_state)

    def _start(self, line, ack_type):
        """Queue a TMOTOR/TENC line and wait for its acknowledgement; raise on anything else."""
        reply = self._node.replies.expect(
            lambda e, _s: isinstance(e, (ack_type, proto.Busy, proto.Ready))
            or isinstance(e, proto.FirmwareError), ACK_TIMEOUT_S)
        written = self._token.submit(line)
        written.add_done_callback(
            lambda f: f.result() is None and self._node.replies.give_up(reply))
        event = reply.result()
        self._check_owner()
        if not isinstance(event, ack_type):
            text = ('no reply' if event is None else 'ERROR: %s' % event.text
                    if isinstance(event, proto.FirmwareError) else type(event).__name__.upper())
            raise CheckFailed('%s to %s' % (text, line.decode().strip()))

    def _record(self, kind, seconds):
        recorder = _Recorder(kind)
        waiter = self._node.replies.expect(recorder)
        try:
            self._token.wait_ended(seconds)  # a STOP from outside ends the wait at once
        finally:
            self._node.replies.give_up(waiter)
        self._check_owner()
        if self._node.link_state != 'connected':
            raise CheckFailed('serial link %s' % self._node.link_state)
        return recorder.take()

    def _rest(self):
        self._token.wait_ended(REST_S)
        self._check_owner()

    def _motors_stage(self, wheels, pwm, seconds):
        runs = {}
        for motor in wheels:
            self._stop()
            self._rest()
            self._start(proto.tmotor(motor, pwm), proto.TmotorAck)
            forward = self._record(proto.TestTelemetry, seconds)
            self._start(proto.tmotor(motor, -pwm), proto.TmotorAck)
            backward = self._record(proto.TestTelemetry, seconds)
            runs[motor] = wiring_check.MotorRun(forward=wiring_check.phase_delta(forward),
                                                backward=wiring_check.phase_delta(backward))
        verdicts = wiring_check.analyse_motors(runs)
        return verdicts, [w for w in wheels if verdicts[w].needs_hand_check]

    def _hand_stage(self, wheels, seconds):
        self._stop()
        self._start(proto.tenc(), proto.TencStarted)
        samples = self._record(proto.Enc, seconds)
        delta = wiring_check.phase_delta(samples, settle_s=0.0)
        encoders = wiring_check.analyse_hand({w: delta[proto.WHEELS.index(w)] for w in wheels})
        verdicts = {w: wiring_check.WheelVerdict(w, motor='unknown', encoder=encoders[w],
                                                 counts_forward=delta) for w in wheels}
        for wheel, verdict in verdicts.items():
            if encoders[wheel] == 'reversed':
                verdict.advice = 'counts down when rolled forward: swap its A and B wires (%s)' % (
                    wiring_check.ENCODER_PINS[wheel])
            elif encoders[wheel] == 'dead':
                verdict.advice = 'counts nothing: check its wires (%s), 5 V and GND' % (
                    wiring_check.ENCODER_PINS[wheel])
        return verdicts, []


def _to_msg(verdict):
    return WheelCheck(wheel=verdict.wheel, motor=verdict.motor, encoder=verdict.encoder,
                      advice=verdict.advice, counts_forward=list(verdict.counts_forward),
                      counts_backward=list(verdict.counts_backward))


class WheelHealthDiagnostics:
    """Wheel-slip / encoder health on /diagnostics and in the odometry twist covariance."""

    def __init__(self, node, move_server=None):
        """Watch node's ENC lines (add :meth:`on_event` to its event listeners)."""
        self._node = node
        self._move_server = move_server
        self.health = wheel_health.WheelHealth()
        self._lock = threading.Lock()
        self._factor = 1.0
        self._last_suspect = ''

    def on_event(self, event, _stamp):
        """Feed one firmware event (reader thread)."""
        if isinstance(event, (proto.EncReset, proto.Ready)):
            with self._lock:
                self.health.reset()
            return
        if not isinstance(event, proto.Enc):
            return
        state = self._node.firmware_state
        with self._lock:
            if state not in (FirmwareState.VELOCITY, FirmwareState.MOVING):
                # Idle (1 Hz), a test mode or calibration (wheels driven one by one or
                # off the ground): nothing to compare.
                self.health.reset()
                changed = self._set_factor(1.0)
                was_warn = False
                status = self.health.status
            else:
                was_warn = self.health.status.warn
                status = self.health.update(event.t_us * 1e-6, event.counts,
                                            self._expected_speeds())
                changed = self._set_factor(self.health.covariance_factor())
                if status.suspect:
                    self._last_suspect = status.suspect
        if changed:
            self._node.scale_twist_covariance(self._factor)
        if status.warn != was_warn:
            self._node.publish_diagnostics()  # at once, not at the next period

    def _expected_speeds(self):
        speeds = self.health.status.speeds
        signs = self._move_server.active_wheel_signs() if self._move_server else None
        if signs is not None:
            return wheel_health.expected_move_speeds(signs, speeds)
        command = self._node.arbiter.command
        if command is None or self._node.firmware_state != FirmwareState.VELOCITY:
            return None
        vx, vy, wz = proto.wire_to_twist(*command)
        wheels = proto.mecanum_inverse(vx, vy, wz)
        # The firmware scales all four down together when one exceeds its top rate.
        top = move_default_top_speed()
        fastest = max(abs(w) for w in wheels)
        scale = min(1.0, top / fastest) if fastest > 0 else 1.0
        return tuple(w * scale for w in wheels)

    def _set_factor(self, factor):
        if abs(factor - self._factor) <= COVARIANCE_STEP * self._factor and not (
                factor == 1.0 and self._factor != 1.0):
            return False
        self._factor = factor
        return True

    def diagnostic_status(self):
        """Return the wheel-health DiagnosticStatus (the driver adds it to /diagnostics)."""
        node = self._node
        with self._lock:
            status = self.health.status
            values = {
                'residual (m/s)': '%.4f' % status.residual,
                'threshold (m/s)': '%.4f' % status.threshold,
                'residual peak (m/s)': '%.4f' % self.health.peak,
                'warnings': str(self.health.warnings),
                'suspect wheel': status.suspect,
                'last suspect wheel': self._last_suspect,
                'twist covariance factor': '%.2f' % self._factor,
                'wheel speeds FL FR RL RR (m/s)': ' '.join('%.3f' % s for s in status.speeds),
            }
        if status.warn:
            who = status.suspect or 'wheel unknown'
            message = 'wheel slip or encoder fault (%s): residual %.3f m/s > %.3f' % (
                who, abs(status.residual), status.threshold)
            level = DiagnosticStatus.WARN
        else:
            message, level = 'wheels agree', DiagnosticStatus.OK
        entry = DiagnosticStatus(level=level, name='%s: wheel health'
                                 % node.get_fully_qualified_name(), message=message,
                                 hardware_id=node.get_parameter('port').value)
        entry.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return entry


def move_default_top_speed():
    """Return the default top wheel speed, m/s (150 ticks per 20 ms period)."""
    return 150 / proto.CONTROL_PERIOD_S / proto.TICKS_PER_METER


def attach(node, move_server=None):
    """Create the wiring check service and the wheel-health diagnostics on a MecbotDriver."""
    service = WiringCheckService(node)
    health = WheelHealthDiagnostics(node, move_server)
    node.event_listeners.append(health.on_event)
    node.diagnostic_providers.append(health.diagnostic_status)
    return service, health

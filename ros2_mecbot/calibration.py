"""The driver's calibration: the firmware's CALIB as an action and as a service.

Attached to the driver with :func:`attach`. msg_docs/interfaces.md has the
user's view; msg_docs/protocol.md 10 the firmware's.

* ``calibrate`` action (mecbot_interfaces/action/Calibrate): feedback with
  the phase (dead zone, forward, reverse, checking), progress 0..1 from the
  firmware's timeline and the values measured so far; the result has the
  saved values. **Cancel** sends STOP: the firmware answers
  ``CALIB,aborted`` and leaves the EEPROM untouched.
* ``calibrate`` service (std_srvs/Trigger): the same run, answered at the
  end with the values (the seed's CALIB as a service).

Both take the robot from the arbiter (a :class:`~.arbiter.Token` of
:attr:`~.arbiter.Owner.CALIBRATION`): refused at once, with the reason,
while a move, another calibration, the wiring check, the e-stop or
"inactive" holds the robot, or when the serial link is down; cmd_vel is
ignored until the calibration ends. Nothing pre-empts it but its cancel,
/stop, the e-stop, deactivate and shutdown (their STOP aborts it: EEPROM
untouched). /odom keeps integrating the wheels meanwhile (the driver's
odometry follows the ENC lines in every state).

The values in use (EEPROM at boot, compiled defaults, or a saved
calibration) are kept for /diagnostics; a measured value is "in use" only
once ``CALIB,saved`` says so (an aborted or refused run leaves the previous
ones in force, as the firmware does).

Nothing blocks an executor thread: the callbacks await futures that the
link's reader thread completes.
"""

from __future__ import annotations

import dataclasses
import threading
import time

from mecbot_interfaces.action import Calibrate
from mecbot_interfaces.msg import CalibrationValues
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from std_srvs.srv import Trigger

from . import arbiter as arb
from . import protocol as proto
from .arbiter import Owner, Refused

FEEDBACK_PERIOD_S = 0.25
"""Feedback this often once CALIB,start came (a CALIB line every 1-4 s)."""
STOP_TIMEOUT_S = 1.0
"""After a STOP (cancel, /stop, e-stop) CALIB,aborted is due at once; give up after this."""
REST_TIMEOUT_S = 2.0
"""Before CALIB the wheels must stand still: braking from top speed takes about 0.3 s, and
at rest the firmware's first ENC after the DONE comes 1 s after it (protocol.md 9.3)."""
REST_POLL_S = 0.05
"""How often the wait for rest looks whether the calibration still holds the robot."""
BRAKE_SETTLE_S = 0.3
"""...and the ENC that shows the rest must come at least that long after the DONE: a body
still sliding turns a braked wheel by less than a count per ENC period at first."""

# The firmware's timeline (protocol.md 10), seconds: progress is the share of it done.
DEAD_ZONE_WHEEL_S = 2.3   # scan to a dead zone of about 45 (40 ms per PWM step) + 0.5 s rest
SESSION_S = 4.0           # 1 s spin-up + 3 s measured
REST_S = 1.0
DEAD_ZONE_S = 4 * DEAD_ZONE_WHEEL_S
SESSIONS_S = 3 * SESSION_S + 2 * REST_S   # one direction's three sessions
TOTAL_S = DEAD_ZONE_S + 2 * SESSIONS_S + REST_S

PHASE_STARTING = Calibrate.Feedback.PHASE_STARTING
PHASE_DEAD_ZONE = Calibrate.Feedback.PHASE_DEAD_ZONE
PHASE_FORWARD = Calibrate.Feedback.PHASE_FORWARD
PHASE_REVERSE = Calibrate.Feedback.PHASE_REVERSE
PHASE_CHECKING = Calibrate.Feedback.PHASE_CHECKING


class RestAfterStop:
    """A waiter's predicate: True at the first ENC that shows the wheels at rest after STOP.

    Only lines read after the STOP's DONE count, so the rest is the firmware's after
    the stop: the driver's last counts may predate it (a wheel spinning up under a
    VEL the STOP cut short, with the last ENC the 1 Hz one from before, read as
    rest, measured FL's dead zone as 0 once). After DONE the firmware sends ENC
    while the counts change and then the first tick at rest (protocol.md 9.3); an ENC
    whose counts equal the one before it is that rest. It must come at least
    ``settle_s`` after the DONE.
    """

    def __init__(self, settle_s=BRAKE_SETTLE_S, clock=time.monotonic):
        self._settle_s = settle_s
        self._clock = clock
        self._done_at = None  # when the STOP's DONE was read
        self._last = None     # the counts of the last ENC, before the DONE too

    def __call__(self, event, stop_reply=False):
        if stop_reply and self._done_at is None:
            self._done_at = self._clock()
            return False
        if not isinstance(event, proto.Enc):
            return False
        previous, self._last = self._last, event.counts
        return (self._done_at is not None and previous == event.counts
                and self._clock() - self._done_at >= self._settle_s)


class CalibrationRun:
    """One CALIB, followed through the firmware's lines (no ROS; fed on the reader thread).

    :meth:`on_event` is a :class:`~.firmware_state.ReplyWaiters` predicate:
    True once the calibration is over (saved, aborted, refused, failed, or
    the firmware reset).
    """

    def __init__(self, clock=time.monotonic):
        """Start before CALIB is written; ``clock`` gives monotonic seconds."""
        self._clock = clock
        self.lock = threading.Lock()
        self.phase = PHASE_STARTING
        self.session = 0
        self.session_rate = (0, 0, 0, 0)
        self.dead_zone = {}
        self.forward = {}
        self.reverse = {}
        self.refusal = None        # CalibFailed before ERROR: Calibration failed
        self.stall = None          # STALL before ERROR: Stalled
        self.ended_by = None       # the event that ended it
        self.started = False       # CALIB,start seen
        self._done_s = 0.0         # timeline seconds done at the last line
        self._next_s = DEAD_ZONE_WHEEL_S  # timeline seconds at the next expected line
        self._line_at = clock()
        self._progress = 0.0       # never reported lower than before

    # ---- reader thread -------------------------------------------------------------

    def on_event(self, event, _stop_reply=False):
        """Follow one firmware line; return True once the calibration is over."""
        with self.lock:
            return self._step(event)

    def _step(self, event):
        kind = type(event)
        if kind is proto.CalibStart:
            self.started = True
            self._at(PHASE_DEAD_ZONE, 0.0, DEAD_ZONE_WHEEL_S)
        elif kind is proto.CalibDeadZone:
            self.dead_zone[event.wheel] = event.pwm
            done = len(self.dead_zone) * DEAD_ZONE_WHEEL_S
            self._at(PHASE_DEAD_ZONE, done, min(done + DEAD_ZONE_WHEEL_S, DEAD_ZONE_S))
        elif kind is proto.CalibPhase:
            if event.name == 'forward':
                self._at(PHASE_FORWARD, DEAD_ZONE_S, DEAD_ZONE_S + SESSION_S)
            else:  # reverse: announced at the start of the last forward rest
                start = DEAD_ZONE_S + SESSIONS_S + REST_S
                self._at(PHASE_REVERSE, start - REST_S, start + SESSION_S)
        elif kind is proto.CalibSession:
            self.session = event.index
            self.session_rate = _in_wheel_order(event.values)
            start = DEAD_ZONE_S + (0.0 if event.direction == 'fwd' else SESSIONS_S + REST_S)
            done = start + event.index * SESSION_S + (event.index - 1) * REST_S
            self._at(self.phase, done, done + REST_S + SESSION_S)
        elif kind is proto.CalibResult:
            (self.forward if event.direction == 'fwd' else self.reverse).update(event.values)
            if event.direction == 'rev':
                self._at(PHASE_CHECKING, TOTAL_S, TOTAL_S)
        elif kind is proto.CalibFailed:
            self.refusal = event
        elif kind is proto.Stall:
            self.stall = event
        elif kind in (proto.CalibSaved, proto.CalibAborted, proto.Ready):
            return self._end(event)
        elif kind is proto.FirmwareError and (event.latching or not self.started):
            return self._end(event)  # a fault, or CALIB itself rejected
        elif kind is proto.Busy and not self.started:
            return self._end(event)  # the firmware was not IDLE
        return False

    def _at(self, phase, done_s, next_s):
        self.phase = phase
        self._done_s, self._next_s = done_s, max(done_s, next_s)
        self._line_at = self._clock()

    def _end(self, event):
        self.ended_by = event
        return True

    # ---- any thread ----------------------------------------------------------------

    def progress(self, now=None):
        """Return 0..1: the share of the firmware's timeline done (1 once saved).

        Between two lines it grows with the time elapsed, but stays short of
        the next line's share until that line comes.
        """
        now = self._clock() if now is None else now
        with self.lock:
            if isinstance(self.ended_by, proto.CalibSaved):
                return 1.0
            if not self.started:
                return 0.0
            guess = min(self._done_s + (now - self._line_at), self._next_s - 0.1)
            share = max(0.0, min(0.99, max(self._done_s, guess) / TOTAL_S))
            self._progress = max(self._progress, share)  # a line earlier than expected
            return self._progress

    def values(self):
        """Return the values measured so far as a CalibrationValues message."""
        with self.lock:
            return _values_msg(self.dead_zone, self.forward, self.reverse)

    def feedback(self):
        """Return a Calibrate.Feedback of the run as it is now."""
        msg = Calibrate.Feedback()
        with self.lock:
            msg.phase = self.phase
            msg.session = self.session
            msg.session_rate = list(self.session_rate)
        msg.progress = float(self.progress())
        msg.values = self.values()
        return msg


def _in_wheel_order(values):
    return tuple(int(values.get(wheel, 0)) for wheel in proto.WHEELS)


def _values_msg(dead_zone, forward, reverse):
    msg = CalibrationValues()
    msg.dead_zone = list(_in_wheel_order(dead_zone))
    msg.forward_rate = list(_in_wheel_order(forward))
    msg.reverse_rate = list(_in_wheel_order(reverse))
    return msg


def _describe(event):
    """Return a CALIB event as 'CalibResult fwd FL:153 FR:...', not a dataclass repr."""
    words = [type(event).__name__]
    for field in dataclasses.fields(event):
        value = getattr(event, field.name)
        if isinstance(value, dict):
            words += ['%s:%s' % item for item in value.items()]
        else:
            words.append(str(value))
    return ' '.join(words)


class CalibrationFeature:
    """The `calibrate` action and service of one driver node, and the values in use."""

    def __init__(self, node):
        """Create the action server and the service on node (a MecbotDriver)."""
        self._node = node
        self._lock = threading.Lock()
        self._in_use = {'source': 'unknown'}   # what the firmware drives with now
        self._measured = {}                    # the running calibration's, until saved
        self.runs = {'saved': 0, 'aborted': 0, 'failed': 0, 'refused': 0}
        group = ReentrantCallbackGroup()  # a 38 s run must not hold off a second request
        self._server = ActionServer(node, Calibrate, 'calibrate',
                                    execute_callback=self._execute,
                                    goal_callback=self._on_goal,
                                    cancel_callback=lambda _handle: CancelResponse.ACCEPT,
                                    callback_group=group)
        self._service = node.create_service(Trigger, 'calibrate', self._on_service,
                                            callback_group=group)

    def calibration_state(self):
        """Return the calibration in use (for the next feature after a cleanup)."""
        with self._lock:
            return dict(self._in_use)

    def destroy(self):
        """Destroy the action server and the service (the driver's cleanup)."""
        self._server.destroy()
        self._node.destroy_service(self._service)

    # ---- the values in use (reader thread) ------------------------------------------

    def on_event(self, event, _stamp):
        """Track the calibration in use and log the run's lines (reader thread)."""
        kind = type(event)
        with self._lock:
            if kind is proto.CalibLoaded:
                if self._in_use.get('source') != 'EEPROM':
                    self._in_use = {'source': 'EEPROM'}
                self._in_use[event.kind] = dict(event.values)
            elif kind is proto.CalibDefaults:
                self._in_use = {'source': 'compiled defaults'}
            elif kind is proto.CalibStart:
                self._measured = {}
            elif kind is proto.CalibDeadZone:
                self._measured.setdefault('dz', {})[event.wheel] = event.pwm
            elif kind is proto.CalibResult:
                self._measured[event.direction] = dict(event.values)
            elif kind is proto.CalibSaved:
                self._in_use = dict(self._measured, source='measured')
        logger = self._node.get_logger()
        if kind in (proto.CalibStart, proto.CalibPhase, proto.CalibSession,
                    proto.CalibDeadZone, proto.CalibResult, proto.CalibSaved,
                    proto.CalibAborted):
            logger.info('calibration: %s' % _describe(event))
        elif kind is proto.CalibFailed:
            logger.error('calibration refused for wheel %s (%s:%d); nothing saved, the '
                         'previous calibration stays' % (event.wheel, event.what, event.value))

    def diagnostic_values(self):
        """Return the /diagnostics key/values of the calibration in use."""
        with self._lock:
            in_use = {k: (dict(v) if isinstance(v, dict) else v) for k, v in self._in_use.items()}
        values = {'calibration': in_use.pop('source', 'unknown')}
        for kind in ('dz', 'fwd', 'rev'):
            for wheel, value in sorted(in_use.get(kind, {}).items()):
                values['calibration %s %s' % (kind, wheel)] = str(value)
        return values

    # ---- requests -------------------------------------------------------------------

    def _refusal(self):
        """Return why a calibration cannot start now, or None (answered at once)."""
        node = self._node
        if node.link_state != 'connected':
            return 'serial link %s: not calibrating' % node.link_state
        return node.arbiter.refusal(Owner.CALIBRATION)

    def _on_goal(self, _goal):
        refusal = self._refusal()
        if refusal is not None:
            self.runs['refused'] += 1
            self._node.get_logger().warning('calibrate goal rejected: %s' % refusal)
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    async def _on_service(self, _request, response):
        how, message, run = await self._calibrate(None)
        response.success = how == 'succeed'
        response.message = message
        return response

    async def _execute(self, goal_handle):
        how, message, run = await self._calibrate(goal_handle)
        result = Calibrate.Result(success=how == 'succeed', message=message)
        if how == 'succeed':
            result.saved = run.values()
            goal_handle.succeed()
        elif how == 'cancel':
            goal_handle.canceled()
        else:
            goal_handle.abort()
        return result

    async def _calibrate(self, goal_handle):
        """Run one calibration; return (how: succeed/cancel/abort/refused, message, run)."""
        node = self._node
        run = CalibrationRun()
        refusal = self._refusal()
        token = None
        if refusal is None:
            try:
                token = node.arbiter.acquire(Owner.CALIBRATION, detail='CALIB')
            except Refused as refused:
                refusal = refused.reason
        if refusal is not None:
            self.runs['refused'] += 1
            node.get_logger().warning('calibration refused: %s' % refusal)
            return 'refused', refusal, run
        finished = None
        try:
            with node.in_flight('calibration'):
                problem = await self._brake(token)
                if problem is not None:
                    how, message = 'abort', problem
                else:
                    finished = node.replies.expect(run.on_event)
                    written = token.submit(proto.calib())
                    node.get_logger().info('calibration started (about %.0f s, the wheels '
                                           'will turn)' % TOTAL_S)
                    how, message = await self._follow(token, run, finished, written,
                                                      goal_handle)
                # Logged before the request leaves in_flight: a shutdown waits for that,
                # so its closing line comes after the calibration's last word.
                self.runs[{'succeed': 'saved', 'cancel': 'aborted'}.get(how, 'failed')] += 1
                if how == 'succeed':
                    node.get_logger().info(message)
                else:
                    node.get_logger().warning(message)
        finally:
            if finished is not None:
                node.replies.give_up(finished)
            token.release()
        return how, message, run

    async def _brake(self, token):
        """STOP (CALIB starts only from IDLE) and wait for the wheels to rest; None or why not.

        A wheel still turning would turn at PWM 0 in the dead-zone scan, and its dead
        zone would be measured as 0.
        """
        node = self._node
        answered = node.replies.expect_stop_reply(STOP_TIMEOUT_S)
        rest = node.replies.expect(RestAfterStop(), STOP_TIMEOUT_S + REST_TIMEOUT_S)
        try:
            token.stop()
            if await node.ros_future(answered) is None:
                if not token.active:
                    return token.end_reason
                return 'no DONE to the STOP before CALIB (serial link %s)' % node.link_state
            while not rest.done() and token.active:  # /stop, e-stop, shutdown end it
                await node.ros_future(rest, timeout=REST_POLL_S)
            at_rest = rest.result() if rest.done() else None
        finally:
            node.replies.give_up(rest)
        if not token.active:
            return token.end_reason
        if at_rest is None:
            return ('no ENC showed the wheels at rest within %.0f s of the STOP (serial link '
                    '%s): not calibrating' % (STOP_TIMEOUT_S + REST_TIMEOUT_S, node.link_state))
        return None

    async def _follow(self, token, run, finished, written, goal_handle):
        node = self._node
        timeout = node.get_parameter('calibrate_timeout').value
        started = time.monotonic()
        stopped_at = None  # when our STOP (cancel, timeout) or one from outside went out
        why_stopped = ''
        while not finished.done():
            await node.ros_future(finished, timeout=FEEDBACK_PERIOD_S)
            if finished.done():
                break
            now = time.monotonic()
            if written.done() and written.result() is None:
                if not token.active:
                    return 'abort', token.end_reason
                return 'abort', 'CALIB could not be written (serial link %s)' % node.link_state
            if not token.active and stopped_at is None:  # /stop, e-stop, deactivate, shutdown
                stopped_at, why_stopped = now, token.end_reason
            if (goal_handle is not None and goal_handle.is_cancel_requested
                    and stopped_at is None and written.done()):
                token.stop()
                stopped_at, why_stopped = now, 'canceled'
            if stopped_at is None and now - started > timeout:
                token.stop()
                stopped_at, why_stopped = now, 'no result within %.0f s: STOP sent' % timeout
            if stopped_at is not None and now - stopped_at > STOP_TIMEOUT_S:
                return 'abort', '%s; no CALIB,aborted from the firmware (serial link %s)' % (
                    why_stopped, node.link_state)
            if goal_handle is not None and run.started:
                goal_handle.publish_feedback(run.feedback())
        if goal_handle is not None and run.started:
            goal_handle.publish_feedback(run.feedback())  # the last word: 1.0 once saved
        return self._outcome(token, run, finished.result(), why_stopped)

    def _outcome(self, token, run, event, why_stopped):
        node = self._node
        kept = 'nothing saved, the previous calibration stays in use'
        if isinstance(event, proto.CalibSaved):
            with run.lock:
                parts = ['%s %s' % (name, ' '.join('%s:%s' % item for item in sorted(
                    values.items()))) for name, values in (
                        ('dz', run.dead_zone), ('fwd', run.forward), ('rev', run.reverse))]
            return 'succeed', 'calibration saved: ' + '; '.join(parts)
        if isinstance(event, proto.CalibAborted):
            if why_stopped == 'canceled':
                return 'cancel', ('canceled: STOP sent, the firmware answered CALIB,aborted; '
                                  + kept)
            reason = why_stopped or (token.end_reason if not token.active else '')
            if not reason or token.ended_by == arb.ENDED_STOP:
                reason = 'stopped by STOP (the stop service or another client)'
            return 'abort', 'calibration aborted (%s); %s' % (reason, kept)
        if event is None:
            if not token.active:
                return 'abort', token.end_reason
            return 'abort', 'serial link %s: no calibration result' % node.link_state
        if isinstance(event, proto.Ready):
            return 'abort', 'the firmware reset during the calibration (READY): ' + kept
        if isinstance(event, proto.Busy):
            hint = (' (firmware in ERROR after %r: call /stop to clear it)'
                    % node.tracker.last_error if node.firmware_state == 'error' else '')
            return 'abort', 'BUSY: the firmware refused CALIB%s' % hint
        refusal, stall = run.refusal, run.stall
        if refusal is not None:
            return 'abort', ('calibration refused, nothing saved: wheel %s %s:%d (ERROR: %s)'
                             % (refusal.wheel, refusal.what, refusal.value, event.text))
        text = 'ERROR: %s' % event.text
        if stall is not None:
            text += ' (%s at %d ticks)' % (stall.wheel, stall.pos)
        return 'abort', 'calibration failed: %s; %s' % (text, kept)


def attach(node, calibration_state=None):
    """Create the calibration action and service on a MecbotDriver; return the feature.

    calibration_state: a previous feature's :meth:`~CalibrationFeature.calibration_state`.
    """
    feature = CalibrationFeature(node)
    if calibration_state:
        feature._in_use = dict(calibration_state)
    node.event_listeners.append(feature.on_event)
    return feature

"""What the firmware is doing, as the host can tell from its replies (no ROS, no I/O).

:class:`FirmwareTracker` follows the firmware's state machine (IDLE,
VELOCITY, MOVING, CALIBRATING, TESTING, ERROR; UNKNOWN while no link) from
the lines it prints and the commands the host wrote, counts resets, errors,
BUSY replies and watchdog trips (with their times, so a caller can tell
"recent"), and tells which DONE answers a STOP.

Which DONE answers a STOP: ``DONE`` means "the current operation is over",
so a DONE may already be on its way when a STOP is written (a move that
just finished, or one preempted by a newer move: DONE for the old one, then
``OK`` for the new one). A DONE counts as the STOP's answer only when it was
read after the STOP was written and every command written before the STOP
that the firmware acknowledges (a move or a first VEL: ``OK``; TMOTOR, TENC,
CALIB: their start line; any of them: ``BUSY`` or ``ERROR: Unknown``) has
been acknowledged. An acknowledgement that never comes (a line lost on the
wire) is forgotten after :data:`ACK_EXPIRY_S`.
"""

from __future__ import annotations

import collections
import concurrent.futures
import enum
import threading
import time
from typing import Callable

from . import protocol as proto

ACK_EXPIRY_S = 0.25
"""An acknowledgement not seen this long after its command is taken as lost."""
WATCHDOG_RECENT_S = 30.0
"""Watchdog trips in this window count as recent (diagnostics stay WARN)."""


class FirmwareState(str, enum.Enum):
    """The firmware's state; compares equal to its lower-case name ('idle', ...)."""

    UNKNOWN = 'unknown'
    IDLE = 'idle'
    VELOCITY = 'velocity'
    MOVING = 'moving'
    CALIBRATING = 'calibrating'
    TESTING = 'testing'
    ERROR = 'error'

    def __str__(self):
        """Return the lower-case name, e.g. 'idle'."""
        return self.value


_MOVE_NAMES = tuple(name.encode() + b',' for name in proto.DIRECTIONS)
_CALIB_EVENTS = (proto.CalibStart, proto.CalibPhase, proto.CalibSession, proto.CalibDeadZone,
                 proto.CalibResult, proto.CalibSaved, proto.CalibAborted)
# The reply that acknowledges each kind of command (BUSY and ERROR: Unknown answer any).
_ACKS = {
    'vel': (proto.Ok,),
    'move': (proto.Ok,),
    'tmotor': (proto.TmotorAck,),
    'tenc': (proto.TencStarted,),
    'calib': (proto.CalibStart,),
}


def command_kind(data: bytes) -> str | None:
    """Return 'stop', 'vel', 'move', 'tmotor', 'tenc', 'calib' or None for a command line."""
    line = bytes(data).rstrip(b'\r\n')
    if line == b'STOP':
        return 'stop'
    if line.startswith(b'VEL,'):
        return 'vel'
    if line.startswith(_MOVE_NAMES):
        return 'move'
    if line.startswith(b'TMOTOR,'):
        return 'tmotor'
    if line == b'TENC':
        return 'tenc'
    if line == b'CALIB':
        return 'calib'
    return None


class FirmwareTracker:
    """The firmware state and counters, from replies (:meth:`on_event`) and writes."""

    def __init__(self, clock: Callable[[], float] = time.monotonic,
                 watchdog_recent_s: float = WATCHDOG_RECENT_S):
        """Start in UNKNOWN; ``clock`` gives monotonic seconds (for "recent")."""
        self._clock = clock
        self.watchdog_recent_s = watchdog_recent_s
        self.state = FirmwareState.UNKNOWN
        self.last_error = ''
        self.counters = {'watchdog_trips': 0, 'firmware_resets': 0, 'firmware_errors': 0,
                         'busy': 0, 'stop_replies': 0}
        self._watchdog_times = collections.deque()
        self._owed = collections.deque()   # (kind, write time) awaiting acknowledgement
        self._last_stop_written = None     # write time of the newest unanswered STOP

    # ---- host side -------------------------------------------------------------

    def command_written(self, data: bytes, written_at: float) -> None:
        """Note a command the link wrote at monotonic time written_at."""
        kind = command_kind(data)
        if kind == 'stop':
            self._last_stop_written = written_at
        elif kind == 'vel':
            # Only a first VEL (from IDLE/MOVING) is answered; one owed is enough.
            if self.state != FirmwareState.VELOCITY and not any(k == 'vel' for k, _ in self._owed):
                self._owed.append(('vel', written_at))
        elif kind is not None:
            self._owed.append((kind, written_at))

    def motion_owed(self, now: float | None = None) -> bool:
        """Return True while a command that can move the wheels awaits its acknowledgement.

        Every owed kind can (VEL, a move, TMOTOR, TENC, CALIB; STOP is tracked
        apart). The firmware acts on it before its reply is read: from its write
        on, the last counts no longer tell where the wheels are now.
        """
        self._expire(self._clock() if now is None else now)
        return bool(self._owed)

    def link_lost(self) -> None:
        """No port: the state is unknown and nothing more will be answered."""
        self.state = FirmwareState.UNKNOWN
        self._owed.clear()
        self._last_stop_written = None

    # ---- firmware side -----------------------------------------------------------

    def on_event(self, event, read_at: float | None = None,
                 driving: bool = False) -> bool:
        """Update from one firmware line read at monotonic read_at.

        ``driving``: the host's last motion command was VEL (an OK then means
        VELOCITY, otherwise MOVING). Returns True when the event is a DONE
        that answers the last STOP written.
        """
        if read_at is None:
            read_at = self._clock()
        self._expire(read_at)
        kind = type(event)
        if kind is proto.Odom:
            self.state = FirmwareState.VELOCITY
        elif kind is proto.Done:
            self.state = FirmwareState.IDLE
            return self._is_stop_reply(read_at)
        elif kind is proto.Ok:
            self._acknowledged(proto.Ok)
            if self.state != FirmwareState.CALIBRATING:
                self.state = FirmwareState.VELOCITY if driving else FirmwareState.MOVING
        elif kind is proto.MoveAck:
            self.state = FirmwareState.MOVING
        elif kind is proto.Busy:
            self.counters['busy'] += 1
            self._acknowledged(None)
        elif kind is proto.FirmwareError:
            self._on_error(event, read_at)
        elif kind is proto.Ready:
            self.state = FirmwareState.IDLE
            self.counters['firmware_resets'] += 1
            self._owed.clear()  # nothing written before the reset will be answered
        elif kind in (proto.TmotorAck, proto.TencStarted):
            self._acknowledged(kind)
            self.state = FirmwareState.TESTING
        elif kind in _CALIB_EVENTS:
            if kind is proto.CalibStart:
                self._acknowledged(kind)
            self.state = FirmwareState.CALIBRATING
        return False

    def recent_watchdog_trips(self, now: float | None = None) -> int:
        """Return how many watchdog trips happened in the last watchdog_recent_s."""
        now = self._clock() if now is None else now
        while self._watchdog_times and now - self._watchdog_times[0] > self.watchdog_recent_s:
            self._watchdog_times.popleft()
        return len(self._watchdog_times)

    # ---- internals -----------------------------------------------------------------

    def _on_error(self, event, read_at):
        if not event.latching:
            self._acknowledged(None)  # ERROR: Unknown answers the line it rejects
            return
        self.state = FirmwareState.ERROR
        self.last_error = event.text
        self.counters['firmware_errors'] += 1
        if event.kind == 'Watchdog':
            self.counters['watchdog_trips'] += 1
            self._watchdog_times.append(read_at)

    def _acknowledged(self, reply_type) -> None:
        for index, (kind, _) in enumerate(self._owed):
            if reply_type is None or reply_type in _ACKS[kind]:
                del self._owed[index]
                return

    def _expire(self, now: float) -> None:
        while self._owed and now - self._owed[0][1] > ACK_EXPIRY_S:
            self._owed.popleft()

    def _is_stop_reply(self, read_at: float) -> bool:
        stop_at = self._last_stop_written
        if stop_at is None or read_at < stop_at:
            return False
        if any(written < stop_at for _, written in self._owed):
            return False  # the DONE of an operation the STOP did not end yet
        self._last_stop_written = None
        self.counters['stop_replies'] += 1
        return True


class ReplyWaiters:
    """Futures that complete on a firmware event the reader thread sees (thread-safe).

    ``expect(predicate, timeout)`` returns a ``concurrent.futures.Future``
    whose result is the first event for which ``predicate(event,
    stop_reply)`` is true, or None when it times out or the link drops
    (:meth:`give_up_all`). Nothing here blocks: the caller awaits the future
    however suits it (an rclpy async service, an action, a test).
    """

    def __init__(self):
        """Start with nobody waiting."""
        self._lock = threading.Lock()
        self._waiting = []

    def expect(self, predicate, timeout: float | None = None) -> concurrent.futures.Future:
        """Return a future for the first matching event (None after timeout seconds)."""
        future = concurrent.futures.Future()
        entry = (predicate, future)
        with self._lock:
            self._waiting.append(entry)
        future.add_done_callback(lambda _f: self._forget(entry))
        if timeout is not None:
            timer = threading.Timer(timeout, self._resolve, (future, None))
            timer.daemon = True
            timer.start()
            future.add_done_callback(lambda _f: timer.cancel())
        return future

    def expect_stop_reply(self, timeout: float | None = None) -> concurrent.futures.Future:
        """Return a future for the DONE that answers a STOP queued after this call."""
        return self.expect(lambda event, stop_reply: stop_reply, timeout)

    def offer(self, event, stop_reply: bool = False) -> None:
        """Hand one event to everybody waiting (reader thread)."""
        with self._lock:
            waiting = list(self._waiting)
        for predicate, future in waiting:
            try:
                matched = predicate(event, stop_reply)
            except Exception as error:  # a bad predicate fails its own waiter only
                matched = False
                if not future.done():
                    future.set_exception(error)
            if matched:
                self._resolve(future, event)

    def give_up(self, future) -> None:
        """Complete one waiter's future with None (its request was never written)."""
        self._resolve(future, None)

    def give_up_all(self) -> None:
        """Complete every waiter with None (the link dropped)."""
        with self._lock:
            waiting = list(self._waiting)
        for _, future in waiting:
            self._resolve(future, None)

    def __len__(self):
        """Return how many are waiting."""
        with self._lock:
            return len(self._waiting)

    @staticmethod
    def _resolve(future, value):
        try:
            future.set_result(value)
        except concurrent.futures.InvalidStateError:
            pass  # already resolved (a reply and a timeout raced)

    def _forget(self, entry):
        with self._lock:
            if entry in self._waiting:
                self._waiting.remove(entry)

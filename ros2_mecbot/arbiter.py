"""The command arbiter: what goes on the wire, and when (no ROS, no I/O, no threads).

One :class:`CommandArbiter` decides every line the link's writer thread
writes. It holds the newest velocity command and its deadlines on one
monotonic clock (``time.monotonic`` unless a test passes another):

* a **new command** goes out at once, but no sooner than ``pacing_s`` (the
  firmware's 20 ms control period) after the previous new command: VELs
  closer together change nothing on the robot, and a faster stream is
  coalesced (the newest wins) so the link never backs up;
* the **keep-alive** re-sends the command ``1 / vel_rate`` after the last VEL
  (the firmware's watchdog brakes 200 ms after the last valid VEL);
* the **deadman** sends STOP once when no command arrived for
  ``cmd_vel_timeout``;
* a **hold** (the stop service, a latched firmware fault) refuses to drive
  until the operator lets go: a zero command, or a command after a quiet
  spell longer than ``cmd_vel_timeout``;
* **error recovery**: after a latched firmware error the next VEL is preceded
  by a STOP (only STOP leaves the firmware's ERROR state);
* a **suspension** (calibration, a position move) sends no VEL at all.

Other lines (STOP, moves, CALIB, ...) queue in order ahead of any VEL, and a
queued line drops the velocity command it follows: no VEL may follow a STOP
or a move it predates.

The writer thread calls :meth:`poll` (what to write now, and when to ask
again) and :meth:`finish` (how each write went), and waits on
:attr:`condition`, which every change notifies. Nothing here blocks; the
condition is never held across a write.
"""

from __future__ import annotations

import collections
import concurrent.futures
import enum
import threading
import time
from typing import Callable

from . import protocol

DEFAULT_CMD_VEL_TIMEOUT_S = 0.5
DEFAULT_VEL_RATE_HZ = 10.0
PACING_S = protocol.CONTROL_PERIOD_S
ZERO = (0, 0, 0)
_EPS_S = 1e-6  # deadlines that tie (0.1 s x 5 = 0.5 s) must not lose to float rounding


class WriteKind(enum.Enum):
    """What a :class:`Write` carries."""

    VEL = 'vel'      # a velocity command held by the arbiter (new or keep-alive)
    STOP = 'stop'
    LINE = 'line'    # any other command (move, CALIB, READ, a one-shot VEL, ...)


class Write:
    """One line for the writer thread, with the future that learns how it went.

    The future's result is the monotonic time the write returned, or None
    when the line was not written.
    """

    __slots__ = ('data', 'kind', 'future')

    def __init__(self, data: bytes, kind: WriteKind,
                 future: concurrent.futures.Future | None = None):
        """Wrap the bytes to write; future (if any) gets the write time or None."""
        self.data = data
        self.kind = kind
        self.future = future

    def __repr__(self):
        """Show the line and its kind."""
        return 'Write(%r, %s)' % (self.data, self.kind.value)


class CommandArbiter:
    """Velocity command, deadman, keep-alive, pacing, hold and error recovery."""

    def __init__(self, cmd_vel_timeout: float = DEFAULT_CMD_VEL_TIMEOUT_S,
                 vel_rate: float = DEFAULT_VEL_RATE_HZ, pacing_s: float = PACING_S,
                 clock: Callable[[], float] = time.monotonic):
        """Configure the timing; ``clock`` returns monotonic seconds."""
        self.condition = threading.Condition()
        self._clock = clock
        self._cmd_vel_timeout = 0.0
        self._keepalive_s = 0.0
        self.configure(cmd_vel_timeout, vel_rate)
        self.pacing_s = pacing_s
        self._command = None          # newest command (vx, vy, wz) in wire units, or None
        self._command_time = 0.0      # when it arrived
        self._command_new = False     # it has not been on the wire yet
        self._last_vel_time = -1e9    # last VEL written (new or keep-alive)
        self._last_new_vel_time = -1e9  # last *new* command written (pacing)
        self._driving = False         # a VEL went out since the last STOP / error
        self._needs_clear = False     # the firmware latched an error: STOP before VEL
        self._hold = None             # reason driving is refused, or None
        self._hold_since = 0.0
        self._suspended = None        # reason no VEL is sent at all, or None
        self._queue = collections.deque()  # Writes ahead of any VEL, in order
        self._once_velocity = None    # a one-shot VEL (send_latest_velocity), newest wins
        self._notices = []            # (level, text) for the owner's log
        self.velocity_coalesced = 0
        self.velocity_superseded = 0
        self.deadman_stops = 0

    # ---- configuration and state --------------------------------------------

    def configure(self, cmd_vel_timeout: float | None = None,
                  vel_rate: float | None = None) -> None:
        """Change the deadman timeout and/or the keep-alive rate (takes effect at once)."""
        with self.condition:
            if cmd_vel_timeout is not None:
                if not cmd_vel_timeout > 0:
                    raise ValueError('cmd_vel_timeout must be > 0, got %r' % (cmd_vel_timeout,))
                self._cmd_vel_timeout = float(cmd_vel_timeout)
            if vel_rate is not None:
                if not vel_rate > 0:
                    raise ValueError('vel_rate must be > 0, got %r' % (vel_rate,))
                self._keepalive_s = 1.0 / float(vel_rate)
            self.condition.notify_all()

    @property
    def cmd_vel_timeout(self) -> float:
        """Return the deadman timeout in seconds."""
        return self._cmd_vel_timeout

    @property
    def keepalive_s(self) -> float:
        """Return the keep-alive period in seconds (1 / vel_rate)."""
        return self._keepalive_s

    @property
    def command(self):
        """Return the held velocity command in wire units (a 3-tuple), or None."""
        return self._command

    @property
    def driving(self) -> bool:
        """Return True when a VEL went out since the last STOP or firmware error."""
        return self._driving

    @property
    def hold(self):
        """Return why driving is refused until the operator lets go, or None."""
        return self._hold

    @property
    def suspended(self):
        """Return why no VEL is sent (calibration, a move), or None."""
        return self._suspended

    def take_notices(self) -> list:
        """Return and forget the (level, text) notices for the log ('info'/'warning')."""
        with self.condition:
            notices, self._notices = self._notices, []
        return notices

    # ---- inputs ------------------------------------------------------------------

    def command_velocity(self, wire) -> None:
        """Take the newest command (vx mm/s, vy mm/s, wz mrad/s) from cmd_vel."""
        wire = tuple(int(v) for v in wire)
        with self.condition:
            now = self._clock()
            if self._suspended:
                return  # not ours to drive now; a later command is taken as usual
            quiet = now - max(self._command_time, self._hold_since) > self._cmd_vel_timeout
            if self._command_new and not self._hold:
                self.velocity_coalesced += 1  # the previous one never reached the wire
            self._command, self._command_time, self._command_new = wire, now, True
            if self._hold and wire == ZERO:
                self._release_hold('zero command received')
            elif self._hold and quiet:
                # A fresh command after a quiet spell: the operator has taken over again.
                self._release_hold('cmd_vel was quiet before this command')
            self.condition.notify_all()

    def reject_command(self) -> bool:
        """Drop the command after an unusable cmd_vel; True if a STOP was queued.

        A flood of bad commands gets one STOP, not one per message.
        """
        with self.condition:
            moving = self._command is not None or self._driving
            self._command = None
            if moving:
                self._queue_stop()
            self.condition.notify_all()
            return moving

    def stop(self, hold: str | None = None) -> concurrent.futures.Future:
        """Queue STOP ahead of everything else; optionally hold driving with a reason.

        Returns a future whose result is the monotonic time STOP was written
        (None if it could not be).
        """
        with self.condition:
            if hold:
                self._hold, self._hold_since = hold, self._clock()
            future = self._queue_stop()
            self.condition.notify_all()
            return future

    def submit(self, data: bytes) -> concurrent.futures.Future:
        """Queue any command line; the velocity command it follows is dropped.

        STOP is handled like :meth:`stop` without a hold. Returns a future
        with the write time (or None), as :meth:`stop` does.
        """
        data = bytes(data)
        if data == protocol.stop():
            return self.stop()
        with self.condition:
            self._drop_velocity()
            future = concurrent.futures.Future()
            self._queue.append(Write(data, WriteKind.LINE, future))
            self.condition.notify_all()
            return future

    def velocity_once(self, data: bytes) -> None:
        """Write a VEL line once (no keep-alive, no deadman); a newer one replaces it."""
        with self.condition:
            if self._once_velocity is not None:
                self.velocity_coalesced += 1
            self._once_velocity = Write(bytes(data), WriteKind.LINE)
            self.condition.notify_all()

    def suspend(self, reason: str) -> None:
        """Send no VEL until :meth:`resume` (a calibration, a move owns the robot)."""
        with self.condition:
            self._suspended = reason
            self._drop_velocity()
            self.condition.notify_all()

    def resume(self) -> None:
        """End a suspension: cmd_vel drives again."""
        with self.condition:
            self._suspended = None
            self.condition.notify_all()

    def release_hold(self, why: str) -> None:
        """Allow driving again (the owner decided the operator let go)."""
        with self.condition:
            if self._hold:
                self._release_hold(why)
            self.condition.notify_all()

    def firmware_error(self, kind: str, text: str | None = None) -> None:
        """Note a latching firmware error (it braked): clear it before the next VEL.

        Any error but the watchdog (a stall, a timeout, an I2C fault) also
        holds driving until the operator lets go: the driver must not drive
        through it.
        """
        with self.condition:
            self._driving = False
            self._needs_clear = True
            if kind != 'Watchdog':
                self._hold = 'firmware error: %s' % (text or kind)
                self._hold_since = self._clock()
            self.condition.notify_all()

    def firmware_reset(self) -> None:
        """READY: the firmware forgot everything and is IDLE (no error to clear)."""
        with self.condition:
            self._driving = False
            self._needs_clear = False
            self.condition.notify_all()

    def link_lost(self) -> None:
        """Fail the queued lines (the port is gone); the command stays for the next port."""
        with self.condition:
            self._fail_queue()
            self._driving = False
            self._needs_clear = False
            self.condition.notify_all()

    # ---- the writer thread's side ----------------------------------------------

    def poll(self, now: float | None = None, can_write: bool = True,
             can_drive: bool = True) -> tuple[list, float | None]:
        """Return (writes due now, in order; monotonic time to poll again or None).

        ``can_write``: a port is open (queued lines go out; otherwise they
        fail at once). ``can_drive``: the firmware answered, VEL may go out.
        The deadman runs either way.
        """
        with self.condition:
            if now is None:
                now = self._clock()
            writes = []
            self._check_deadman(now, writes)
            if not can_write:
                self._fail_queue()
                return writes, self._next_deadline(can_drive=False)
            while self._queue:
                write = self._queue.popleft()
                if write.kind is WriteKind.STOP:
                    self._driving = False
                    self._needs_clear = False
                writes.append(write)
            if self._once_velocity is not None:
                writes.append(self._once_velocity)
                self._once_velocity = None
            if can_drive:
                self._add_velocity(now, writes)
            return writes, self._next_deadline(can_drive)

    def finish(self, write: Write, written_at: float | None) -> None:
        """Tell the arbiter how a write from :meth:`poll` went (its time, or None)."""
        if write.future is not None and not write.future.done():
            write.future.set_result(written_at)

    # ---- internals (condition held) --------------------------------------------

    def _queue_stop(self) -> concurrent.futures.Future:
        self._drop_velocity()
        self._driving = False  # no VEL can go out before the queued STOP
        for write in self._queue:  # one STOP is enough: later callers share it
            if write.kind is WriteKind.STOP and write.future is not None:
                return write.future
        future = concurrent.futures.Future()
        self._queue.append(Write(protocol.stop(), WriteKind.STOP, future))
        return future

    def _drop_velocity(self) -> None:
        self._command = None
        self._command_new = False
        if self._once_velocity is not None:
            self._once_velocity = None
            self.velocity_superseded += 1

    def _fail_queue(self) -> None:
        while self._queue:
            self.finish(self._queue.popleft(), None)
        self._once_velocity = None

    def _release_hold(self, why: str) -> None:
        self._notices.append(('info', 'driving allowed again (%s)' % why))
        self._hold = None

    def _check_deadman(self, now: float, writes: list) -> None:
        if self._command is None:
            return
        age = now - self._command_time
        if age < self._cmd_vel_timeout - _EPS_S:
            return
        self._command = None
        self._command_new = False
        if self._hold:
            self._release_hold('cmd_vel quiet')
        if self._driving:
            self._driving = False
            self.deadman_stops += 1
            self._notices.append(('info', 'no cmd_vel for %.2f s: stopping' % age))
            writes.append(Write(protocol.stop(), WriteKind.STOP))

    def _add_velocity(self, now: float, writes: list) -> None:
        if self._command is None or self._hold or self._suspended:
            return
        new_due = self._command_new and now >= self._last_new_vel_time + self.pacing_s
        keepalive_due = now >= self._last_vel_time + self._keepalive_s
        recover_due = self._needs_clear  # the watchdog tripped while commands flow
        if not (new_due or keepalive_due or recover_due):
            return  # a new command waits for its pacing deadline
        if self._needs_clear:
            writes.append(Write(protocol.stop(), WriteKind.STOP))
            self._needs_clear = False
        writes.append(Write(protocol.vel(*self._command), WriteKind.VEL))
        self._last_vel_time = now
        if self._command_new:
            self._last_new_vel_time = now
            self._command_new = False
        self._driving = True

    def _next_deadline(self, can_drive: bool) -> float | None:
        if self._command is None:
            return None
        deadlines = [self._command_time + self._cmd_vel_timeout - _EPS_S]
        # Without a link only the deadman is due: an overdue keep-alive would be a
        # deadline in the past, and the writer would spin on it until the link is back
        # (the link wakes the writer when it is).
        if can_drive and not (self._hold or self._suspended):
            deadlines.append(self._last_vel_time + self._keepalive_s)
            if self._command_new:
                deadlines.append(self._last_new_vel_time + self.pacing_s)
        return min(deadlines)

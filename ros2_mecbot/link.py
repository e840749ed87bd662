"""Serial link to the mecbot firmware (pyserial, one reader thread, no ROS).

:class:`SerialLink` owns the port. Its reader thread opens it, handshakes
(STOP, wait for DONE), decodes every line with :class:`~.protocol.LineDecoder`
and :func:`~.protocol.parse_line` and hands each event to ``on_event``. When
the port fails (read/write error, EOF, the device path vanishing or pointing
elsewhere) it reports ``'disconnected'`` and retries every
``reconnect_interval`` seconds until :meth:`SerialLink.close`.

Callbacks run on the reader thread: keep them short and do not block in them
(a blocked callback stops reading). An exception in a callback is logged and
counted, never fatal to the thread.

States passed to ``on_state`` (each reported on change only):

* ``'connected'``: port open and the firmware answered the handshake STOP.
* ``'unresponsive'``: port open but no DONE within the handshake; sends are
  still allowed, and the first recognised line afterwards gives 'connected'.
* ``'disconnected'``: no usable port; :meth:`SerialLink.send` returns False.
* ``'firmware_reset'``: a notification, not a lasting state: a ``READY``
  arrived (boot, brown-out, watchdog reset), so the firmware forgot its mode,
  calibration state and counts. ``state`` stays as it was.

Opening without resetting the board: the port is configured with DTR and RTS
released before ``open()``. This avoids the auto-reset on platforms that
apply the line state at open (Windows); Linux raises DTR itself when a tty is
opened, so a classic Uno still resets on the first open there, and the
handshake waits through its boot banner.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import time
from typing import Callable

import serial

from . import protocol
from .protocol import Done, Event, Ready, RobotInitialized, Unrecognised

STATE_CONNECTED = 'connected'
STATE_UNRESPONSIVE = 'unresponsive'
STATE_DISCONNECTED = 'disconnected'
NOTICE_FIRMWARE_RESET = 'firmware_reset'

_PATH_CHECK_INTERVAL_S = 0.5
_BOOT_RESENDS = 2


@dataclasses.dataclass
class LinkStats:
    """Counters of a :class:`SerialLink` (a snapshot from :attr:`SerialLink.stats`)."""

    lines: int = 0
    unrecognised: int = 0
    overflowed: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    opens: int = 0
    reconnects: int = 0
    disconnects: int = 0
    firmware_resets: int = 0
    handshake_failures: int = 0
    callback_errors: int = 0
    write_errors: int = 0
    write_timeouts: int = 0
    velocity_coalesced: int = 0
    velocity_superseded: int = 0


class _PortLost(Exception):
    """The open port can no longer be used."""


class SerialLink:
    """Thread-safe serial link with handshake, reconnect and velocity coalescing."""

    def __init__(self, port: str, baud: int = protocol.BAUD,
                 on_event: Callable[[Event], None] | None = None,
                 on_state: Callable[[str], None] | None = None,
                 reconnect_interval: float = 0.5, handshake_timeout: float = 1.0,
                 handshake_attempts: int = 3, read_timeout: float = 0.05,
                 write_timeout: float = 1.0, exclusive: bool = True, max_line: int = 256,
                 logger=None, serial_factory: Callable[[], serial.Serial] | None = None):
        """Configure the link; nothing is opened until :meth:`start`.

        ``logger`` is anything with ``info``, ``warning`` and ``error`` methods
        taking one string (a ``logging.Logger`` or an rclpy logger).
        ``serial_factory`` returns an unopened ``serial.Serial``-like object
        (tests); the default is ``serial.Serial``.
        """
        if reconnect_interval <= 0 or handshake_timeout <= 0 or handshake_attempts < 1:
            raise ValueError('reconnect_interval and handshake_timeout must be > 0, '
                             'handshake_attempts >= 1')
        self.port = port
        self.baud = int(baud)
        self.on_event = on_event
        self.on_state = on_state
        self.reconnect_interval = reconnect_interval
        self.handshake_timeout = handshake_timeout
        self.handshake_attempts = handshake_attempts
        self.read_timeout = read_timeout
        self.write_timeout = write_timeout
        self.exclusive = exclusive
        self._log = logger if logger is not None else logging.getLogger('mecbot.link')
        self._serial_factory = serial_factory or serial.Serial
        self._decoder = protocol.LineDecoder(max_line=max_line)
        self._stats = LinkStats()
        self._state = STATE_DISCONNECTED
        self._reported_state: str | None = None
        self.last_error = ''
        self._serial = None
        self._broken = False
        self._write_lock = threading.Lock()
        self._pending_lock = threading.Lock()
        self._pending_velocity: bytes | None = None
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._handshake_seen_done = False
        self._handshake_seen_boot = False
        self._port_realpath: str | None = None
        self._next_path_check = 0.0

    # ---- public API --------------------------------------------------------

    def start(self) -> None:
        """Start the reader thread (it opens the port and keeps it open)."""
        if self._thread is not None:
            raise RuntimeError('SerialLink already started')
        self._closing.clear()
        self._thread = threading.Thread(target=self._run, name='mecbot-serial', daemon=True)
        self._thread.start()

    def close(self, timeout: float = 3.0) -> None:
        """Stop the reader thread, close the port and report 'disconnected'."""
        self._closing.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
        self._drop_port()
        self._set_state(STATE_DISCONNECTED)

    def __enter__(self):
        """Start the link (context manager)."""
        self.start()
        return self

    def __exit__(self, *exc_info):
        """Close the link (context manager)."""
        self.close()

    @property
    def state(self) -> str:
        """Return 'connected', 'unresponsive' or 'disconnected'."""
        return self._state

    @property
    def is_connected(self) -> bool:
        """Return True when commands can be written (connected or unresponsive)."""
        return self._state in (STATE_CONNECTED, STATE_UNRESPONSIVE)

    @property
    def stats(self) -> LinkStats:
        """Return a snapshot of the counters."""
        snapshot = dataclasses.replace(self._stats)
        snapshot.overflowed = self._decoder.overflowed
        return snapshot

    def send(self, data: bytes) -> bool:
        """Write one command (e.g. ``protocol.stop()``); False if not written, never raises.

        A velocity command still pending from :meth:`send_latest_velocity`
        (requested before this call) is dropped: it must not follow a STOP or
        a move it predates.
        """
        if not isinstance(data, (bytes, bytearray)):
            self._log.error('SerialLink.send needs bytes, got %s' % type(data).__name__)
            return False
        with self._pending_lock:
            if self._pending_velocity is not None:
                self._pending_velocity = None
                self._stats.velocity_superseded += 1
        if not self.is_connected:
            return False
        with self._write_lock:
            written = self._write_locked(bytes(data))
        self._drain_velocity()
        return written

    def send_latest_velocity(self, command: bytes) -> bool:
        """Write a VEL command, or hand it to the write in progress; newest wins.

        Never queues: if another thread is writing, this command replaces any
        not-yet-written velocity and that writer sends it when it finishes.
        Returns False when disconnected or when the write failed.
        """
        if not isinstance(command, (bytes, bytearray)):
            self._log.error('send_latest_velocity needs bytes, got %s'
                            % type(command).__name__)
            return False
        if not self.is_connected:
            return False
        with self._pending_lock:
            if self._pending_velocity is not None:
                self._stats.velocity_coalesced += 1
            self._pending_velocity = bytes(command)
        return self._drain_velocity()

    # ---- writing -----------------------------------------------------------

    def _drain_velocity(self) -> bool:
        written = True
        while True:
            if not self._write_lock.acquire(blocking=False):
                return True  # the current writer sends the pending command after its own
            try:
                while True:
                    with self._pending_lock:
                        command, self._pending_velocity = self._pending_velocity, None
                    if command is None:
                        break
                    written = self._write_locked(command)
            finally:
                self._write_lock.release()
            with self._pending_lock:
                if self._pending_velocity is None:
                    return written

    def _write_locked(self, data: bytes) -> bool:
        port = self._serial
        if port is None or self._broken:
            return False
        try:
            port.write(data)
        except serial.SerialTimeoutException:
            self._stats.write_timeouts += 1
            self._log.warning('serial write timed out on %s' % self.port)
            return False
        except (serial.SerialException, OSError, ValueError) as error:
            self._stats.write_errors += 1
            self._broken = True  # the reader thread reconnects
            self.last_error = 'write: %s' % error
            return False
        self._stats.bytes_out += len(data)
        return True

    # ---- reader thread -----------------------------------------------------

    def _run(self) -> None:
        while not self._closing.is_set():
            try:
                port = self._open()
            except (serial.SerialException, OSError, ValueError) as error:
                self.last_error = 'open: %s' % error
                self._set_state(STATE_DISCONNECTED)
                self._closing.wait(self.reconnect_interval)
                continue
            try:
                self._handshake(port)
                while not self._closing.is_set():
                    self._pump(port)
            except (_PortLost, serial.SerialException, OSError) as error:
                self.last_error = 'read: %s' % error
                self._log.warning('serial port %s lost: %s' % (self.port, error))
                self._stats.disconnects += 1
            except Exception as error:  # a bug must not kill the link silently
                self.last_error = 'internal: %r' % (error,)
                self._log.error('serial reader error on %s: %r' % (self.port, error))
            self._drop_port()
            if self._closing.is_set():
                break
            self._set_state(STATE_DISCONNECTED)
            self._closing.wait(self.reconnect_interval)

    def _open(self):
        port = self._serial_factory()
        port.port = self.port
        port.baudrate = self.baud
        port.bytesize = serial.EIGHTBITS
        port.parity = serial.PARITY_NONE
        port.stopbits = serial.STOPBITS_ONE
        port.timeout = self.read_timeout
        port.write_timeout = self.write_timeout
        for line in ('dtr', 'rts'):  # released before open: no auto-reset where honoured
            try:
                setattr(port, line, False)
            except (AttributeError, ValueError, serial.SerialException):
                pass
        if self.exclusive and hasattr(port, 'exclusive'):
            port.exclusive = True
        port.open()
        self._decoder.reset()
        self._port_realpath = self._realpath()
        self._next_path_check = time.monotonic() + _PATH_CHECK_INTERVAL_S
        with self._write_lock:
            self._serial = port
            self._broken = False
        self._stats.opens += 1
        if self._stats.opens > 1:
            self._stats.reconnects += 1
        self._log.info('opened %s at %d baud' % (self.port, self.baud))
        return port

    def _drop_port(self) -> None:
        with self._write_lock:
            port, self._serial = self._serial, None
            with self._pending_lock:
                self._pending_velocity = None
        if port is not None:
            try:
                port.close()
            except Exception as error:  # closing a vanished device may fail; nothing to do
                self._log.warning('closing %s: %r' % (self.port, error))

    def _handshake(self, port) -> None:
        attempts = 0
        boot_resends = 0
        while attempts < self.handshake_attempts and not self._closing.is_set():
            attempts += 1
            self._handshake_seen_done = False
            self._handshake_seen_boot = False
            with self._write_lock:
                self._write_locked(protocol.stop())
            deadline = time.monotonic() + self.handshake_timeout
            while time.monotonic() < deadline and not self._closing.is_set():
                self._pump(port)
                if self._handshake_seen_done:
                    self._set_state(STATE_CONNECTED)
                    return
                if self._handshake_seen_boot and boot_resends < _BOOT_RESENDS:
                    # The board just booted (our STOP may have reached the
                    # bootloader): ask again without using up an attempt.
                    boot_resends += 1
                    attempts -= 1
                    break
        if not self._closing.is_set():
            self._stats.handshake_failures += 1
            self._log.warning('no DONE from %s after %d STOP(s)' % (self.port, attempts))
            self._set_state(STATE_UNRESPONSIVE)

    def _pump(self, port) -> None:
        if self._broken:
            raise _PortLost(self.last_error or 'write failed')
        if time.monotonic() >= self._next_path_check:
            self._check_path()
        waiting = port.in_waiting
        data = port.read(waiting if waiting else 1)
        if not data:
            return
        self._stats.bytes_in += len(data)
        for line in self._decoder.feed(data):
            self._dispatch(protocol.parse_line(line))

    def _dispatch(self, event: Event) -> None:
        self._stats.lines += 1
        if isinstance(event, Unrecognised):
            self._stats.unrecognised += 1
        elif self._state == STATE_UNRESPONSIVE:
            self._set_state(STATE_CONNECTED)
        if isinstance(event, Done):
            self._handshake_seen_done = True
        elif isinstance(event, (Ready, RobotInitialized)):
            self._handshake_seen_boot = True
        if isinstance(event, Ready):
            self._stats.firmware_resets += 1
            self._notify_state(NOTICE_FIRMWARE_RESET)
        if self.on_event is not None:
            try:
                self.on_event(event)
            except Exception as error:  # never let a callback kill the reader
                self._stats.callback_errors += 1
                self._log.error('on_event callback raised %r for %r' % (error, event))

    def _realpath(self) -> str | None:
        if not self.port.startswith('/'):
            return None  # a URL or a Windows COM name: nothing to watch
        return os.path.realpath(self.port)

    def _check_path(self) -> None:
        self._next_path_check = time.monotonic() + _PATH_CHECK_INTERVAL_S
        if self._port_realpath is None:
            return
        if not os.path.exists(self.port):
            raise _PortLost('%s disappeared' % self.port)
        if os.path.realpath(self.port) != self._port_realpath:
            raise _PortLost('%s now points to another device' % self.port)

    # ---- state reporting ---------------------------------------------------

    def _set_state(self, state: str) -> None:
        self._state = state
        if state != self._reported_state:
            self._reported_state = state
            self._notify_state(state)

    def _notify_state(self, state: str) -> None:
        if state != NOTICE_FIRMWARE_RESET:
            self._log.info('serial link %s: %s' % (self.port, state))
        else:
            self._log.warning('firmware on %s reset (READY)' % self.port)
        if self.on_state is not None:
            try:
                self.on_state(state)
            except Exception as error:
                self._stats.callback_errors += 1
                self._log.error('on_state callback raised %r for %r' % (error, state))

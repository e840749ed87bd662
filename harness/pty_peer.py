"""The far side of a serial port for tests and benchmarks: a pty master that records lines.

It is not the firmware (the simulated robot runs the real one). It plays just
enough of the protocol for a host to connect: it answers ``STOP`` with
``DONE`` (the driver's link handshake) and, when asked, the first ``VEL``
after a STOP with ``OK``; with ``idle_enc`` set (in-process only) it sends
the ENC of a robot at rest once a second (unchanged counts), which a
calibration waits for after its STOP. Every complete line it reads is kept as
(monotonic time of the read that completed it, bytes without terminator,
number of that read): lines that share a read were queued in the pty while
this reader was not running.

With ``own_process=True`` the reading, stamping and answering run in a child
process (``python -m harness.pty_peer``) with no GIL shared with the caller:
a benchmark's ROS threads, preempted while holding the GIL, cannot make the
reader late, so its stamps are the wire's, not the rig's scheduling.
"""

import argparse
import math
import os
import select
import subprocess
import sys
import threading
import time
import tty


class Responder:
    """The protocol half of the peer: STOP -> DONE and, when asked, the first VEL -> OK."""

    def __init__(self, answer_stop=True, answer_first_vel=False):
        """Choose what to answer."""
        self.answer_stop = answer_stop
        self.answer_first_vel = answer_first_vel
        self.stops = 0
        self._velocity = False

    def reply_to(self, line):
        """Return the bytes to send back for one received line (b'' for nothing)."""
        if line == b'STOP':
            self.stops += 1
            self._velocity = False
            return b'DONE\r\n' if self.answer_stop else b''
        if line.startswith(b'VEL,') and self.answer_first_vel and not self._velocity:
            self._velocity = True
            return b'OK\r\n'
        return b''


def read_lines(master, pending, timeout):
    """Wait up to timeout (None: forever) and read; return (lines, rest, raw bytes or None).

    None: nothing could be read (no input in time, or no host has the slave open).
    """
    ready, _, _ = select.select([master], [], [], timeout)
    if not ready:
        return [], pending, None
    try:
        data = os.read(master, 65536)
    except OSError:  # no host has the slave open right now
        time.sleep(0.01)
        return [], pending, None
    *lines, rest = (pending + data).split(b'\n')
    return [line.rstrip(b'\r') for line in lines], rest, data


class PtyPeer:
    """A pty whose slave end a host opens as its serial port."""

    def __init__(self, link_path=None, answer_stop=True, answer_first_vel=False,
                 own_process=False):
        """Open the pty and start reading; link_path (optional) becomes a symlink to it."""
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no line discipline until the host sets it
        self.link_path = link_path
        if link_path is not None:
            if os.path.lexists(link_path):
                os.remove(link_path)
            os.symlink(os.ttyname(self.slave), link_path)
        self.path = link_path or os.ttyname(self.slave)
        self.responder = Responder(answer_stop, answer_first_vel)
        self.lines = []
        self.raw = bytearray()
        self._child_stops = 0  # STOPs the child process saw (own_process)
        self._closed = False
        self._closing = threading.Event()
        self._child = None
        self.idle_enc = False  # settable: ENC,FL:0,...,t_us once a second (in-process only)
        self._next_enc = 0.0
        if own_process:
            self._child = subprocess.Popen(
                [sys.executable, '-m', 'harness.pty_peer', '--fd', str(self.master),
                 '--answer-stop', str(int(answer_stop)),
                 '--answer-first-vel', str(int(answer_first_vel))],
                pass_fds=(self.master,), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE)
            target = self._collect
        else:
            target = self._run
        self._thread = threading.Thread(target=target, name='pty-peer', daemon=True)
        self._thread.start()

    @property
    def reader_thread_id(self):
        """Return the OS thread id of the reader (the child's pid with own_process)."""
        return self._child.pid if self._child is not None else self._thread.native_id

    def _collect(self):
        """Take the child's records: 'monotonic read-number line-hex' per line."""
        for record in self._child.stdout:
            stamp, reads, hexline = record.split()
            line = b'' if hexline == b'-' else bytes.fromhex(hexline.decode())
            self.raw += line + b'\n'
            self.lines.append((float(stamp), line, int(reads)))
            if line == b'STOP':
                self._child_stops += 1

    @property
    def answer_stop(self):
        """Whether STOP is answered with DONE (settable while running, in-process only)."""
        return self.responder.answer_stop

    @answer_stop.setter
    def answer_stop(self, value):
        self.responder.answer_stop = value

    @property
    def stops(self):
        """Return how many STOP lines were read."""
        return self._child_stops if self._child is not None else self.responder.stops

    @property
    def received(self):
        """Return every complete line read so far, decoded."""
        return [line.decode('latin-1') for _, line, _ in list(self.lines)]

    def _run(self):
        pending = b''
        reads = 0
        while not self._closing.is_set():
            lines, pending, data = read_lines(self.master, pending, 0.02)
            now = time.monotonic()
            if self.idle_enc and now >= self._next_enc:
                self._next_enc = now + 1.0
                self.write('ENC,FL:0,FR:0,RL:0,RR:0,t_us:%d' % (int(now * 1e6) % 2 ** 32))
            if data is None:
                continue
            reads += 1
            self.raw += data
            for line in lines:
                self.lines.append((now, line, reads))
                self.write_raw(self.responder.reply_to(line))

    def write(self, *lines):
        """Send text lines to the host, each ended with CR LF as the firmware does."""
        self.write_raw(''.join(line + '\r\n' for line in lines).encode())

    def write_raw(self, data):
        """Send raw bytes to the host."""
        if data:
            os.write(self.master, data)

    def vel_lines(self, since=0.0, until=math.inf):
        """Return [(time, (vx, vy, wz), nbytes, read number)] of VEL lines read in the window."""
        result = []
        for t, line, read in list(self.lines):
            if since <= t <= until and line.startswith(b'VEL,'):
                try:
                    values = tuple(int(v) for v in line[4:].split(b','))
                except ValueError:
                    continue
                result.append((t, values, len(line) + 1, read))
        return result

    def close(self):
        """Stop reading, close both ends and remove the symlink: a USB device vanishing."""
        if self._closed:
            return
        self._closed = True
        self._closing.set()
        if self._child is not None:
            self._child.kill()
            self._child.wait()
        self._thread.join(2.0)
        if self.link_path is not None and self._owns_link():
            os.remove(self.link_path)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass

    unplug = close

    def _owns_link(self):
        try:
            return os.readlink(self.link_path) == os.ttyname(self.slave)
        except OSError:
            return False


def _serve(master, answer_stop, answer_first_vel):
    """Child process of own_process: read, stamp, answer; one record per line on stdout."""
    responder = Responder(answer_stop, answer_first_vel)
    out = sys.stdout.buffer
    pending = b''
    reads = 0
    while True:
        lines, pending, data = read_lines(master, pending, None)
        if data is None:
            continue
        now = time.monotonic()
        reads += 1
        for line in lines:
            reply = responder.reply_to(line)
            if reply:
                os.write(master, reply)
            out.write(b'%.9f %d %s\n' % (now, reads, line.hex().encode() or b'-'))
        out.flush()


if __name__ == '__main__':
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--fd', type=int, required=True)
    parser.add_argument('--answer-stop', type=int, default=1)
    parser.add_argument('--answer-first-vel', type=int, default=0)
    options = parser.parse_args()
    try:
        _serve(options.fd, bool(options.answer_stop), bool(options.answer_first_vel))
    except (BrokenPipeError, KeyboardInterrupt):
        pass

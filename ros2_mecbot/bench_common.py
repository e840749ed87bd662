"""Shared machinery of the mecbot benchmarks (see :mod:`ros2_mecbot.bench`).

Statistics, Markdown tables, process accounting (/proc), the driver as a
subprocess, an rclpy client spun in a background thread, a busy-loop stress
process and the pty rig that plays the far side of a serial port.
"""

import math
import os
import pathlib
import select
import signal
import subprocess
import sys
import threading
import time

REPO = pathlib.Path(__file__).resolve().parent.parent
BAUD = 115200
BITS_PER_BYTE = 10  # 8N1: start + 8 data + stop


# ---- statistics and tables ------------------------------------------------

def percentile(values, q):
    """Return the value below which q % (0..100) of values lie (interpolated); nan if empty."""
    data = sorted(values)
    if not data:
        return math.nan
    pos = (len(data) - 1) * q / 100.0
    low = int(math.floor(pos))
    high = min(low + 1, len(data) - 1)
    return data[low] + (data[high] - data[low]) * (pos - low)


def fmt(value, digits=2):
    """Format a number for a table ('-' for None or nan)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return '-'
    if isinstance(value, int):
        return str(value)
    return '%.*f' % (digits, value)


def table(headers, rows):
    """Return a Markdown table as a list of lines."""
    lines = ['| ' + ' | '.join(headers) + ' |',
             '|' + '|'.join('---' for _ in headers) + '|']
    for row in rows:
        lines.append('| ' + ' | '.join(str(c) for c in row) + ' |')
    return lines


def wire_time_s(nbytes, baud=BAUD):
    """Return the time nbytes take on an 8N1 UART at baud."""
    return nbytes * BITS_PER_BYTE / float(baud)


# ---- processes ----------------------------------------------------------------

def cpu_seconds(pid):
    """Return user + system CPU seconds of a process (from /proc/PID/stat)."""
    with open('/proc/%d/stat' % pid) as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def memory_kib(pid):
    """Return (VmRSS, VmHWM) of a process in KiB."""
    values = {}
    with open('/proc/%d/status' % pid) as f:
        for line in f:
            key, _, rest = line.partition(':')
            if key in ('VmRSS', 'VmHWM'):
                values[key] = int(rest.split()[0])
    return values.get('VmRSS'), values.get('VmHWM')


def machine_info():
    """Return a dict describing this machine now (cores, CPU model, load average)."""
    model = 'unknown'
    try:
        with open('/proc/cpuinfo') as f:
            for line in f:
                if line.startswith('model name'):
                    model = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    return {'nproc': os.cpu_count(), 'cpu': model, 'load': os.getloadavg()}


def git_commit():
    """Return the commit of the work tree (with '+dirty' when tracked files differ)."""
    try:
        head = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=REPO, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no'],
                               cwd=REPO, capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return 'unknown'
    return head + ('+dirty' if dirty else '')


class ChildProcess:
    """A Python module run as a subprocess, its output in a log file."""

    def __init__(self, module, args=(), log_path=None):
        """Start ``python -m module args...``."""
        self.log_path = log_path
        self._log = open(log_path, 'wb') if log_path else subprocess.DEVNULL
        self.process = subprocess.Popen([sys.executable, '-m', module] + list(args),
                                        stdout=self._log, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, cwd=str(REPO))

    @property
    def pid(self):
        """Return the process id."""
        return self.process.pid

    def alive(self):
        """Return True while the process runs."""
        return self.process.poll() is None

    def log_tail(self, chars=2000):
        """Return the end of the log file."""
        if not self.log_path:
            return ''
        try:
            return pathlib.Path(self.log_path).read_text(errors='replace')[-chars:]
        except OSError:
            return ''

    def stop(self):
        """SIGINT (clean rclpy shutdown), then SIGKILL after 5 s."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self._log is not subprocess.DEVNULL:
            self._log.close()
            self._log = subprocess.DEVNULL


def driver_process(port, namespace, params=(), log_path=None):
    """Start the real driver node (``ros2_mecbot.driver_node``) on port in namespace."""
    args = ['--ros-args', '-r', '__ns:=%s' % namespace, '-p', 'port:=%s' % port]
    for name, value in params:
        args += ['-p', '%s:=%s' % (name, value)]
    return ChildProcess('ros2_mecbot.driver_node', args, log_path)


class BusyCore:
    """One busy-looping Python process: keeps one core busy while it runs."""

    def __init__(self):
        """Start the busy loop."""
        self.process = subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                                        stdin=subprocess.DEVNULL)

    def stop(self):
        """Kill the busy loop (only this process)."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


# ---- ROS -----------------------------------------------------------------------

class RosClient:
    """An rclpy context with one node, spun by a background executor thread."""

    def __init__(self, name):
        """Init rclpy in a private context and start spinning."""
        import rclpy
        from rclpy.executors import MultiThreadedExecutor
        self.rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def call(self, srv_type, name, timeout=10.0):
        """Call a service; return the response or None."""
        client = self.node.create_client(srv_type, name)
        if not client.wait_for_service(timeout_sec=timeout):
            return None
        future = client.call_async(srv_type.Request())
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.005)
        return future.result() if future.done() else None

    def close(self):
        """Destroy the node and shut the context down."""
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def wait_for(predicate, timeout, what):
    """Poll predicate every 10 ms; raise RuntimeError after timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.01)
    raise RuntimeError('timed out after %.0f s waiting for %s' % (timeout, what))


# ---- pty rig -------------------------------------------------------------------

class PtyRig:
    """The far side of a serial port: a pty master that records every line it reads.

    It is a latency rig, not the firmware: it answers ``STOP`` with ``DONE``
    (so the driver's link handshake succeeds) and the first ``VEL`` after a
    STOP with ``OK``, nothing else. Every complete line is kept as
    (monotonic time of the read that completed it, bytes without terminator,
    number of that read): lines that share a read were queued in the pty while
    this reader was not running.
    """

    def __init__(self):
        """Open the pty and start the reader thread."""
        import tty
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline until the driver sets it
        self.path = os.ttyname(self._slave)
        self.lines = []
        self.stops = 0
        self._velocity = False
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name='pty-rig', daemon=True)
        self._thread.start()

    def _run(self):
        pending = b''
        reads = 0
        while not self._closing.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.2)
            if not ready:
                continue
            try:
                data = os.read(self.master, 4096)
            except OSError:
                time.sleep(0.01)
                continue
            now = time.monotonic()
            reads += 1
            pending += data
            while b'\n' in pending:
                line, pending = pending.split(b'\n', 1)
                line = line.rstrip(b'\r')
                self.lines.append((now, line, reads))
                self._answer(line)

    def _answer(self, line):
        if line == b'STOP':
            self.stops += 1
            self._velocity = False
            os.write(self.master, b'DONE\r\n')
        elif line.startswith(b'VEL,') and not self._velocity:
            self._velocity = True
            os.write(self.master, b'OK\r\n')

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
        """Stop the reader and close both ends."""
        self._closing.set()
        self._thread.join(1.0)
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

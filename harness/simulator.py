"""Start and steer the simulated robot (firmware/build/mecbot-sim) from Python.

The one way the tests, the benchmarks, the soak and the demo start the
simulated robot. The simulator runs the real firmware ELF in simavr and serves its UART on a
pseudo-terminal; this class only starts it, talks to its control socket and
reads its ground truth. ROS-free.

Scripted runs (``run_scripted``) need no host at all: faults and host lines at
simulated times, the firmware's replies with their simulated times, the truth,
all reproducible bit for bit with ``speed=0`` and a seed. They are the right clock
for a firmware safety test that judges simulated-time behaviour.
"""

import json
import os
import pathlib
import socket
import subprocess
import tempfile
import time
import weakref

from harness.paths import FIRMWARE_ELF, REPO, SIM_BINARY

DEFAULT_BINARY = SIM_BINARY
DEFAULT_ELF = FIRMWARE_ELF
DEFAULT_ROBOT = REPO / 'firmware' / 'sim' / 'robot.toml'
GRAVITY = 9.81


def robot_args(robot=None, robot_set=()):
    """Return the simulator options for a robot description and --set changes.

    robot_set: {'floor.mu': 0.3, ...} or [('floor.mu', 0.3), ...]; strings are
    quoted as the description writes them, lists become [a, b].
    """
    args = ['--robot', str(robot or DEFAULT_ROBOT)]
    items = robot_set.items() if isinstance(robot_set, dict) else robot_set
    for key, value in items:
        if isinstance(value, str):
            text = '"%s"' % value
        elif isinstance(value, (list, tuple)):
            text = '[%s]' % ', '.join(repr(float(v)) for v in value)
        elif isinstance(value, bool):
            text = 'true' if value else 'false'
        else:
            text = repr(float(value))
        args += ['--set', '%s=%s' % (key, text)]
    return args


def _write_script(path, events):
    """Write (seconds, text) events as a --faults / --input file."""
    with open(path, 'w') as f:
        for seconds, text in events:
            f.write('%.6f %s\n' % (seconds, text))
    return path


class ScriptedRun:
    """The files of a finished scripted run (run_scripted)."""

    def __init__(self, workdir, returncode):
        """Keep the paths."""
        self.workdir = pathlib.Path(workdir)
        self.returncode = returncode
        self.truth_path = self.workdir / 'truth.jsonl'
        self.output_path = self.workdir / 'output.txt'
        self.stats_path = self.workdir / 'stats.json'
        self.stderr_path = self.workdir / 'sim.stderr'

    def truth(self):
        """Return the truth records (list of dicts, 100 Hz of sim time)."""
        with open(self.truth_path) as f:
            return [json.loads(line) for line in f if line.endswith('\n')]

    def output(self):
        r"""Return what the host received: [(sim seconds, line)] (\xHH for odd bytes)."""
        lines = []
        with open(self.output_path) as f:
            for line in f:
                t, _, text = line.rstrip('\n').partition(' ')
                lines.append((float(t), text))
        return lines

    def stats(self):
        """Return the simulator's measurements at the end of the run."""
        return json.loads(self.stats_path.read_text())

    def stderr(self):
        """Return what the simulator printed on stderr."""
        return self.stderr_path.read_text(errors='replace')


def run_scripted(workdir, until, faults=(), inputs=(), seed=1, speed=0, robot=None,
                 robot_set=(), elf=DEFAULT_ELF, binary=DEFAULT_BINARY, eeprom=None,
                 extra_args=(), timeout=None):
    """Run the simulator on scripts in simulated time, without a host; return a ScriptedRun.

    faults: (seconds, control command) pairs (firmware/sim/README.md, "Control
    socket"); inputs: (seconds, line) pairs the host sends to the UART (C escapes
    allowed); the run ends at `until` simulated seconds. With speed 0 and a seed
    the same scripts give the same truth file, byte for byte. timeout (wall
    seconds) defaults to 30 s plus 4 wall seconds per simulated second.
    """
    workdir = pathlib.Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    run = ScriptedRun(workdir, None)
    args = [str(binary), '--link', str(workdir / 'tty'), '--truth', str(run.truth_path),
            '--output', str(run.output_path), '--stats-json', str(run.stats_path),
            '--eeprom', str(eeprom or workdir / 'eeprom.bin'), '--speed', str(speed),
            '--seed', str(seed), '--until', '%.6f' % until]
    args += robot_args(robot, robot_set)
    if faults:
        args += ['--faults', str(_write_script(workdir / 'faults.txt', faults))]
    if inputs:
        args += ['--input', str(_write_script(workdir / 'input.txt', inputs))]
    args += list(extra_args) + [str(elf)]
    if not pathlib.Path(binary).exists():
        raise SimulatorError('%s not built: run `make sim`' % binary)
    with open(run.stderr_path, 'wb') as err:
        proc = subprocess.run(args, stdout=subprocess.DEVNULL, stderr=err,
                              stdin=subprocess.DEVNULL, timeout=timeout or 30 + 4 * until)
    run.returncode = proc.returncode
    if proc.returncode != 0:
        raise SimulatorError('scripted run failed (%d): %s' % (proc.returncode, run.stderr()))
    return run


def build_bare_program(source, elf, **defines):
    """Compile a one-file bare ATmega328P program (16 MHz) with avr-gcc; return the ELF path.

    Such programs (harness.paths.SELFTEST_SOURCE, firmware/sim/test/*.c) exercise
    the simulator without the firmware. defines: NAME=value, passed as -DNAME=value.
    """
    elf = pathlib.Path(elf)
    args = ['avr-gcc', '-mmcu=atmega328p', '-DF_CPU=16000000UL', '-Os']
    args += ['-D%s=%s' % item for item in defines.items()]
    subprocess.run(args + ['-o', str(elf), str(source)], check=True, capture_output=True)
    return elf


class SimulatorError(RuntimeError):
    """The simulator could not be started or did not answer."""


class SimulatedRobot:
    """One running mecbot-sim process with its pty link, truth file and control socket."""

    def __init__(self, workdir=None, speed=1.0, reset_on_open=True, eeprom=None,
                 binary=DEFAULT_BINARY, elf=DEFAULT_ELF, extra_args=(), robot=None, robot_set=()):
        """Prepare (not start) a simulator whose files live in workdir (a temp dir if None).

        robot / robot_set: the robot description and changes to it (robot_args).
        """
        self._tmp = None
        if workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix='mecbot-sim-')
            workdir = self._tmp.name
        self.workdir = pathlib.Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.link = str(self.workdir / 'tty')
        self.truth_path = self.workdir / 'truth.jsonl'
        self.control_path = str(self.workdir / 'control.sock')
        self.stats_path = self.workdir / 'stats.json'
        self.eeprom = str(eeprom or self.workdir / 'eeprom.bin')
        self.stderr_path = self.workdir / 'sim.stderr'
        self.args = [str(binary), '--link', self.link, '--truth', str(self.truth_path),
                     '--eeprom', self.eeprom, '--speed', str(speed),
                     '--control', self.control_path, '--stats-json', str(self.stats_path)]
        if not reset_on_open:
            self.args.append('--no-reset-on-open')
        self.args += robot_args(robot, robot_set)
        self.args += list(extra_args) + [str(elf)]
        self.process = None

    def start(self, timeout=10.0):
        """Start the process and wait until its link and control socket exist."""
        if not pathlib.Path(self.args[0]).exists():
            raise SimulatorError('%s not built: run `make sim`' % self.args[0])
        self._stderr = open(self.stderr_path, 'wb')
        self.process = subprocess.Popen(self.args, stdout=subprocess.DEVNULL,
                                        stderr=self._stderr, stdin=subprocess.DEVNULL)
        # Whatever happens to the caller (a failed set-up, an exception, exit), the
        # simulator must not outlive it: a leaked one keeps a core busy for good.
        weakref.finalize(self, _terminate, self.process)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise SimulatorError('simulator exited: %s' % self.stderr())
            if os.path.exists(self.link) and os.path.exists(self.control_path):
                return self
            time.sleep(0.02)
        self.stop()
        raise SimulatorError('simulator did not come up: %s' % self.stderr())

    def stderr(self):
        """Return what the simulator printed on stderr so far."""
        try:
            return self.stderr_path.read_text(errors='replace')
        except OSError:
            return ''

    def control(self, line, timeout=5.0):
        """Send one control-socket command; return its reply line (raise on 'error')."""
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.settimeout(timeout)
            sock.connect(self.control_path)
            sock.sendall(line.encode() + b'\n')
            reply = b''
            while not reply.endswith(b'\n'):
                chunk = sock.recv(65536)
                if not chunk:
                    break
                reply += chunk
        text = reply.decode(errors='replace').strip()
        if text.startswith('error'):
            raise SimulatorError('%s -> %s' % (line, text))
        return text

    def _json_reply(self, command):
        text = self.control(command)
        return json.loads(text[text.index('{'):])

    def truth(self):
        """Return the current pose and wheel counts of the simulated robot."""
        return self._json_reply('truth')

    def stats(self):
        """Return the simulator's firmware measurements as a dict."""
        return self._json_reply('stats')

    def line_received_after(self, t_from, timeout=2.0):
        """Wait until the UART takes a host line end after sim time t_from; return its time.

        The simulator times the line end reaching the MCU, so a brake can be timed
        from the command the firmware actually got, not from the host's write.
        """
        deadline = time.monotonic() + timeout
        while True:
            t_line = self.stats()['uart']['last_line_rx_at_s']
            if t_line > t_from:
                return t_line
            if time.monotonic() > deadline:
                raise SimulatorError('no host line reached the MCU after t=%.3f s' % t_from)
            time.sleep(0.001)

    def motors_stopped_at(self):
        """Return the sim time all four motor outputs last went to duty 0 (PCA9685 writes)."""
        return self.stats()['pca9685']['motors_stopped_at_s']

    def params(self):
        """Return the simulated robot's physical parameters (from its robot description)."""
        return self._json_reply('params')

    def truth_log(self):
        """Return every ground-truth record written so far (list of dicts)."""
        records = []
        try:
            with open(self.truth_path) as f:
                for line in f:
                    if line.endswith('\n'):
                        records.append(json.loads(line))
        except FileNotFoundError:
            pass
        return records

    def stop(self):
        """Stop the simulator (SIGTERM, then SIGKILL) and close its files."""
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if getattr(self, '_stderr', None):
            self._stderr.close()
            self._stderr = None

    def cleanup(self):
        """Stop and remove the temporary directory (when this object made it)."""
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    # Faults of the simulated robot (firmware/sim/README.md, "Control socket").
    # WHEEL is 'FL', 'FR', 'RL' or 'RR'; each returns the simulator's 'ok ...' reply.

    def set_traction(self, wheel, factor):
        """Scale one wheel's floor friction, 0..1 (1 = normal floor)."""
        return self.control('traction %s %g' % (wheel, factor))

    def set_payload(self, kg):
        """Put kg of payload on the deck (0 removes it)."""
        return self.control('payload %g' % kg)

    def set_lifted(self, on=True):
        """Put the robot on a stand (no wheel touches the floor) or back down."""
        return self.control('lift %s' % _on_off(on))

    def set_wiring(self, fault, wheel, on=True, other=None):
        """Wiring fault: 'motor-reversed', 'encoder-reversed', or 'swap-motors' with other."""
        wheels = wheel if other is None else '%s %s' % (wheel, other)
        return self.control('wiring %s %s %s' % (fault, wheels, _on_off(on)))

    def set_encoder_dead(self, wheel, on=True):
        """Stop one encoder's counts (the wheel still turns)."""
        return self.control('encoder-dead %s %s' % (wheel, _on_off(on)))

    def set_stall(self, wheel, on=True):
        """Jam one wheel (held at 0 whatever the drive)."""
        return self.control('stall %s %s' % (wheel, _on_off(on)))

    def hand(self, wheel, rate=None):
        """Turn one wheel by hand at rate ticks/s (wheel-forward); None lets go."""
        return self.control('hand %s %s' % (wheel, 'off' if rate is None else '%g' % rate))

    def set_i2c(self, answering):
        """Let the PCA9685 answer (True) or NACK every START (False); return the sim time.

        The sim time is when it took effect, from the reply: reading the clock after
        the reply may already be past what the firmware did next.
        """
        reply = self.control('i2c %s' % ('on' if answering else 'off'))
        return float(reply.rsplit('t=', 1)[1])

    def i2c_hang(self, mode='on'):
        """Hold the I2C bus: 'on' (a bus clear releases it), 'stuck' or 'off'."""
        return self.control('i2c hang %s' % mode)

    def set_bootloader(self, seconds):
        """Time the MCU stays in the bootloader after a port-open reset."""
        return self.control('bootloader %g' % seconds)

    def set_battery(self, volts):
        """Set the pack's open-circuit voltage (on its curve: its state of charge)."""
        return self.control('battery %g' % volts)

    def brownout(self, rail, ms):
        """Drop the 'logic' rail (MCU, PCA9685, bridges' logic) or the 'pca' supply for ms."""
        return self.control('brownout %s %g' % (rail, ms))

    def set_floor(self, wheel, mm):
        """Raise (+) or lower (-) the floor under one wheel by mm (0 is flat)."""
        return self.control('floor %s %g' % (wheel, mm))

    def encoder_fault(self, fault, wheel, *values):
        """Set a Hall encoder fault ('encoder-' + fault: phase, duty, jitter, glitch, ...).

        phase/duty/jitter/glitch/intermittent take a number, channel takes A|B and
        on|off, unplugged on|off.
        """
        words = [_on_off(v) if isinstance(v, bool) else str(v) for v in values]
        return self.control(' '.join(['encoder-%s' % fault, wheel] + words))

    def __enter__(self):
        """Start on entering a with block."""
        return self.start()

    def __exit__(self, *exc):
        """Stop and clean up on leaving it."""
        self.cleanup()


def _terminate(process):
    if process.poll() is None:
        process.kill()
        process.wait()


def _on_off(on):
    return 'on' if on else 'off'


def _creep(params, vx, vy, wz):
    """Return the slip speed at which the floor's friction saturates for this twist (m/s)."""
    k = params['half_wheelbase'] + params['half_track']
    fastest_rim = abs(vx) + abs(vy) + abs(wz) * k
    return max(params['creep_speed'], params['creep_ratio'] * fastest_rim), fastest_rim, k


def steady_creep_bound(params, vx=0.0, vy=0.0, wz=0.0):
    """Largest steady gap between wheel odometry and the true twist: (m/s, rad/s).

    For a robot holding the body-frame twist vx, vy (m/s), wz (rad/s). Each
    wheel may slip along its roller's axle by creep x F / (mu N) when the floor
    pushes it with F there (regularised Coulomb, N = m g / 4; creep is
    creep_ratio of the rim speed, at least creep_speed):
    - the rollers spin unless the robot only drives straight (vy = wz = 0); a
      spinning roller meets its rolling resistance (roller_resistance x N),
      which the floor balances along the axle: F = roller_resistance x N;
    - a turning robot needs the centripetal force m |v| |wz|, shared by the
      four axles at 45 degrees: F <= sqrt(2) m |v| |wz| / 4.
    A slip along the axle is sqrt(2) times that in rim speed; the forward
    kinematics average four rims, so vx and vy are off by at most the rim
    error and wz by at most rim error / (lx + ly). Derivation and measured
    figures in firmware/sim/README.md, "Odometry against the truth".
    """
    creep, _, k = _creep(params, vx, vy, wz)
    mu = params['mu']
    rim = 0.0
    if vy or wz:
        rim += (2 ** 0.5) * creep * params['roller_resistance'] / mu
    rim += 2.0 * creep * abs((vx * vx + vy * vy) ** 0.5 * wz) / (mu * GRAVITY)
    return rim, rim / k


def traction_cap(params):
    """Return the largest acceleration the floor can give the robot (m/s^2).

    Every wheel sliding: its locked-direction friction (mu N) and its roller
    resistance (rr N) both push, each with its direction's forward part; for
    45 degree rollers (mu + rr) / sqrt(2) g, not mu g. The simulator computes it
    from the described rollers ('traction_cap' of params).
    """
    if 'traction_cap' in params:
        return params['traction_cap']
    return (params['mu'] + params['roller_resistance']) / 2 ** 0.5 * GRAVITY


def creep_allowance(params, vx, vy, wz, seconds):
    """Bound on |wheel odometry - true pose| after holding a twist for seconds: (m, rad).

    From rest to rest: the steady creep (steady_creep_bound) for the whole time,
    plus one start and one stop. In each, the floor may let the rims run ahead
    of the body: while friction is saturated the body gains speed at the
    traction cap a at most (traction_cap), so the rims lead by at most
    v^2 / (2 a); below saturation the creep of the impulse m v adds
    2 creep v / (mu g) (the locked-direction friction law). v is the fastest rim.
    """
    creep, v, k = _creep(params, vx, vy, wz)
    mu, g = params['mu'], GRAVITY
    rim_rate, _ = steady_creep_bound(params, vx, vy, wz)
    per_change = v * v / (2 * traction_cap(params)) + 2 * creep * v / (mu * g)
    metres = rim_rate * seconds + 2 * per_change
    return metres, metres / k

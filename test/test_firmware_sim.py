"""The real firmware (mecbot.elf) in the simulated robot, spoken to over its pty (issue 3).

Each test starts its own mecbot-sim with a blank EEPROM (unless stated) and,
unless scripted, opens the pty with pyserial, which resets the MCU like a Uno's DTR. Checks
are made against the simulator's ground truth (true wheel counts, pose,
body twist, motor duty) and, where timing matters, in simulated time.

Tests that involve the host's wall clock (VEL streams, the watchdog) run in
real time and are marked serial (a host made late by other tests' load would
trip the watchdog); the rest run faster than real time. The power cycle, the stall
under VEL and the budgets through faults are scripted runs (run_scripted: simulated
time, no pty).
Run with ``pytest -s`` to see the measured figures (lines starting with ``FIGURE``).
"""

import os
import re
import statistics
import time

import pytest

from conftest import is_braked, needs_sim
from harness.firmware_session import FirmwareSession, INT_LINE, SessionTimeout
from harness.simulator import run_scripted, SimulatedRobot, steady_creep_bound
from harness.waiting import poll_until

pytestmark = needs_sim

TICKS_PER_MM = 17.19          # the reference's conversion (4320 CPR, 80 mm wheel)
WHEELS = ('FL', 'FR', 'RL', 'RR')
CALIB_ORDER = ('FL', 'RL', 'RR', 'FR')
ENC = re.compile(r'^ENC,FL:(-?\d+),FR:(-?\d+),RL:(-?\d+),RR:(-?\d+),t_us:(\d+)$')
ODOM = re.compile(r'^ODOM,(-?\d+),(-?\d+),(-?\d+)$')
TEST_LINE = re.compile(r'^TEST,(\w\w),pwm:(-?\d+),FL:(-?\d+),FR:(-?\d+),RL:(-?\d+),RR:(-?\d+)$')
TELEMETRY = ('ENC,', 'ODOM,', 'TEST,', 'Moving: remain=')
# Top wheel speed of the simulated motors at PWM 255, ticks/s (firmware/sim/README.md).
SIM_TOP_RATE = {'FL': 7650, 'FR': 7950, 'RL': 7500, 'RR': 7750}
SIM_DEAD_ZONE = {'FL': 32, 'FR': 36, 'RL': 30, 'RR': 34}


def figure(text, *args):
    """Print one measured value for the docs (shown by pytest -s)."""
    print('FIGURE ' + (text % args if args else text), flush=True)


def replies(lines):
    """Return the lines that are not periodic telemetry."""
    return [text for text in lines if not text.startswith(TELEMETRY)]


def enc_values(text):
    """Return ([FL, FR, RL, RR], t_us) of an ENC line."""
    m = ENC.match(text)
    assert m, text
    return [int(v) for v in m.groups()[:4]], int(m.group(5))


class Robot:
    """A simulator plus a serial session on its pty."""

    def __init__(self, sim, session, banner):
        """Keep the parts."""
        self.sim = sim
        self.fw = session
        self.banner = banner
        self.longest_gap = 0.0    # longest sim time between two VELs of vel_for

    def sim_time(self):
        """Return the simulator's current time (sim seconds)."""
        return self.sim.truth()['t']

    def true_ticks(self):
        """Return the true wheel counts (FL, FR, RL, RR)."""
        return self.sim.truth()['ticks']

    def vel_for(self, line, sim_seconds, period=0.05):
        """Send `line` every `period` wall seconds until sim_seconds of sim time passed.

        Return the sim time just after the last VEL was written.
        """
        t_end = self.sim_time() + sim_seconds
        t_sent = None
        while True:
            self.fw.send(line)
            t_now = self.sim_time()
            if t_sent is not None:
                self.longest_gap = max(self.longest_gap, t_now - t_sent)
            t_sent = t_now
            if t_now >= t_end:
                return t_now
            deadline = time.monotonic() + period
            while time.monotonic() < deadline:
                self.fw.pump()

    def wait_sim(self, sim_seconds):
        """Keep reading the port until sim_seconds of sim time passed."""
        t_end = self.sim_time() + sim_seconds
        while self.sim_time() < t_end:
            self.fw.pump()

    def stop(self):
        """Send STOP and wait for its DONE; return the lines up to it."""
        self.fw.send('STOP')
        return self.fw.lines_until('DONE', 3.0)


@pytest.fixture
def robot_factory(tmp_path):
    """Yield start(speed=1, eeprom=None, name='sim') -> Robot; all are stopped after."""
    made = []

    def start(speed=1.0, eeprom=None, name='sim', banner=True):
        sim = SimulatedRobot(workdir=tmp_path / name, speed=speed, eeprom=eeprom)
        sim.start()
        session = FirmwareSession(sim.link, sim=sim, speed=speed)
        robot = Robot(sim, session, None)
        made.append(robot)
        if banner:
            robot.banner = session.banner(8.0)
        return robot

    yield start
    for robot in made:
        robot.fw.close()
        robot.sim.stop()


# ---- boot -----------------------------------------------------------------------

def test_boot_banner_on_blank_eeprom_then_enc_at_1hz(robot_factory):
    robot = robot_factory(speed=2.0)
    # RESET,other: the simulated Uno's optiboot clears MCUSR, as the real one does
    assert robot.banner == ['RESET,other', 'CALIB,defaults', 'READY', 'ENC_RESET',
                            'Robot initialized']
    encs = robot.fw.next_lines(3, 5.0)
    stamps = []
    for text in encs:
        counts, t_us = enc_values(text)
        assert counts == [0, 0, 0, 0]
        stamps.append(t_us)
    periods = [(b - a) % 2 ** 32 for a, b in zip(stamps, stamps[1:])]
    figure('idle ENC period: %s us', periods)
    assert all(990_000 <= p <= 1_010_000 for p in periods)
    # every line the firmware sent ends in \r\n
    assert robot.fw.raw.count(b'\n') == robot.fw.raw.count(b'\r\n') > 0


# ---- seed transcripts -------------------------------------------------------------

def test_position_move_transcript_and_stopping_accuracy(robot_factory):
    robot = robot_factory(speed=3.0)
    before = robot.sim.truth()
    robot.fw.skip()
    robot.fw.send('FWD,100,1719')
    head = robot.fw.next_lines(3, 3.0, lambda t: not t.startswith('ENC,'))
    assert head == ['ENC_RESET', 'MOVE cmd: dir=1 spd=100 ticks=1719', 'OK']
    body = robot.fw.lines_until('DONE', 10.0)
    others = [t for t in body if not t.startswith(('ENC,', 'Moving: remain='))]
    assert others == ['DONE'], others
    encs = [enc_values(t) for t in body if t.startswith('ENC,')]
    remains = [int(t.split('=')[1]) for t in body if t.startswith('Moving: remain=')]
    assert len(encs) >= 10
    periods = [(b[1] - a[1]) % 2 ** 32 for a, b in zip(encs, encs[1:])]
    assert all(45_000 <= p <= 55_000 for p in periods), periods
    progress = [sum(c) / 4 for c, _ in encs]
    assert progress == sorted(progress)           # counts only go up on a FWD
    assert remains and all(0 <= r <= 1719 for r in remains)
    robot.fw.read_for(0.3)                        # braked wheels come to rest
    after = robot.sim.truth()
    travel = [b - a for a, b in zip(before['ticks'], after['ticks'])]
    assert robot.fw.read_counts() == travel       # firmware counts == true counts
    wheel_mm = sum(travel) / 4 / TICKS_PER_MM
    body_mm = (after['x'] - before['x']) * 1000.0
    figure('FWD,100,1719: true ticks %s, mean %.1f (target 1719, error %+.1f ticks); '
           'wheel travel %.2f mm, true x %.2f mm (target 100 mm); remain lines %s',
           travel, sum(travel) / 4, sum(travel) / 4 - 1719, wheel_mm, body_mm, remains)
    assert abs(wheel_mm - 100.0) <= 2.0
    assert abs(body_mm - 100.0) <= 2.0
    assert abs(after['y'] - before['y']) * 1000.0 <= 2.0


@pytest.mark.parametrize('target', [100, 200])
def test_short_move_stops_within_34_ticks(robot_factory, target):
    robot = robot_factory(speed=3.0)
    before = robot.true_ticks()
    robot.fw.skip()
    robot.fw.send('FWD,100,%d' % target)
    assert replies(robot.fw.lines_until(re.compile('^(DONE|ERROR)'), 5.0))[-1] == 'DONE'
    robot.fw.read_for(0.3)
    progress = sum(b - a for a, b in zip(before, robot.true_ticks())) / 4
    figure('FWD,100,%d: true progress %.1f ticks (error %+.1f)', target, progress,
           progress - target)
    assert abs(progress - target) <= 34


@pytest.mark.serial  # host VEL stream in wall time to a real-time chip
def test_vel_transcript_ok_then_odom_at_20hz_and_silent_updates(robot_factory):
    robot = robot_factory(speed=1.0)
    robot.fw.skip()
    robot.fw.send('VEL,200,0,0')
    first = robot.fw.next_lines(1, 2.0, lambda t: not t.startswith('ENC,'))
    assert first == ['OK']
    t_a = robot.vel_for('VEL,200,0,0', 0.5)
    robot.fw.skip()
    t_b = robot.vel_for('VEL,200,0,0', 1.0)
    lines = robot.fw.take()
    odoms = [ODOM.match(t) for t in lines if t.startswith('ODOM,')]
    assert all(odoms)
    rate = len(odoms) / (t_b - t_a)
    vx = [int(m.group(1)) for m in odoms]
    figure('ODOM rate %.1f Hz (sim time); VEL,200,0,0 -> ODOM vx %s', rate, vx[:6])
    assert 18.0 <= rate <= 22.0
    assert all(185 <= v <= 215 for v in vx)
    assert replies(lines) == []                   # later VELs get no reply
    robot.vel_for('VEL,200,100,0', 1.0)
    lines = robot.fw.take()
    assert replies(lines) == []
    last = [ODOM.match(t) for t in lines if t.startswith('ODOM,')][-5:]
    assert all(90 <= int(m.group(2)) <= 110 for m in last), [m.group(0) for m in last]
    robot.fw.send('STOP')
    done = robot.fw.lines_until('DONE', 2.0)
    assert replies(done) == ['DONE']
    robot.fw.read_for(0.3)
    assert [t for t in robot.fw.take() if t.startswith('ODOM,')] == []   # ODOM only in VEL
    assert is_braked(robot.sim.truth())


def test_tmotor_transcript_only_fl_moves(robot_factory):
    robot = robot_factory(speed=3.0)
    robot.fw.skip()
    robot.fw.send('TMOTOR,FL,150')
    head = robot.fw.next_lines(2, 2.0, lambda t: not t.startswith('ENC,'))
    assert head == ['ENC_RESET', 'TMOTOR,FL,pwm:150']
    tests = robot.fw.next_lines(20, 5.0)
    assert all(TEST_LINE.match(t) for t in tests), tests   # TEST replaces ENC
    values = [[int(v) for v in TEST_LINE.match(t).groups()[2:]] for t in tests]
    assert all(TEST_LINE.match(t).group(1, 2) == ('FL', '150') for t in tests)
    assert values[-1][0] > 1000 and values == sorted(values)
    assert all(v[1:] == [0, 0, 0] for v in values)
    truth = robot.sim.truth()
    assert truth['duty'][0] == pytest.approx(150, abs=1) and truth['duty'][1:] == [0, 0, 0]
    figure('TMOTOR,FL,150: FL rate %.0f ticks/s (model %d x 150/255 = %.0f)',
           truth['wheel_rate'][0], SIM_TOP_RATE['FL'], SIM_TOP_RATE['FL'] * 150 / 255)
    assert replies(robot.stop()) == ['DONE']
    robot.fw.read_for(0.2)
    assert is_braked(robot.sim.truth())


def shield_duty(pwm):
    """Return the share of the period the shield drives for a PWM value (N x 16 / 4096)."""
    return pwm * 16 / 4096


def calib_expectations(params):
    """Return the per-session rates (ticks per 20 ms) the simulated motors give at PWM 200.

    Above its dead zone a DC motor with gear (Coulomb) friction runs at a speed
    affine in the duty: top x (d - d_dz) / (d_255 - d_dz) (firmware/sim/README.md).
    """
    d_200, d_255 = shield_duty(200), shield_duty(255)
    return {w: top * (d_200 - shield_duty(dz)) / (d_255 - shield_duty(dz)) / 50
            for w, top, dz in zip(WHEELS, params['top_rate_ticks_s'], params['dead_zone_pwm'])}


def parse_calib_values(text, prefix, order=CALIB_ORDER):
    """Return {wheel: int} of a CALIB line with W:n pairs (in this order) after prefix."""
    assert text.startswith(prefix), (text, prefix)
    pairs = [p.split(':') for p in text[len(prefix):].split(',')]
    assert [w for w, _ in pairs] == list(order), text
    return {w: int(v) for w, v in pairs}


def test_calib_transcript_saved_then_loaded_on_next_boot(robot_factory, tmp_path):
    eeprom = str(tmp_path / 'eeprom.bin')
    robot = robot_factory(speed=4.0, eeprom=eeprom)
    assert robot.banner[1] == 'CALIB,defaults'
    robot.fw.skip()
    t0 = robot.sim_time()
    robot.fw.send('CALIB')
    lines = replies(robot.fw.lines_until('DONE', 60.0))
    duration = robot.sim_time() - t0
    kinds = [re.sub(r'[:,].*$', '', t[6:]) if t.startswith('CALIB,') else t for t in lines]
    expected_kinds = (['start', 'dz', 'dz', 'dz', 'dz', 'phase', 'fwd', 'fwd', 'fwd', 'fwd',
                       'phase', 'rev', 'rev', 'rev', 'rev', 'saved', 'DONE'])
    assert kinds == expected_kinds, lines
    assert lines[0] == 'CALIB,start,phase:deadzone'
    dz = {}
    for text, wheel in zip(lines[1:5], CALIB_ORDER):
        dz.update(parse_calib_values(text, 'CALIB,dz,', (wheel,)))
    assert lines[5] == 'CALIB,phase:forward' and lines[10] == 'CALIB,phase:reverse'
    expect = calib_expectations(robot.sim.params())
    done = {}
    for tag, block in (('fwd', lines[6:10]), ('rev', lines[11:15])):
        sessions = [parse_calib_values(block[k], 'CALIB,%s,%d/3,' % (tag, k + 1))
                    for k in range(3)]
        done[tag] = parse_calib_values(block[3], 'CALIB,%s,done,' % tag)
        for w in CALIB_ORDER:
            for s in sessions:
                assert abs(s[w] - expect[w]) <= 2, (tag, w, s[w], expect[w])
            median = sorted(s[w] for s in sessions)[1]
            # extrapolated to PWM 255 along the line through the measured dead zone
            span = 200 - dz[w]
            assert done[tag][w] == (median * (255 - dz[w]) + span // 2) // span, (tag, w)
    for w in CALIB_ORDER:
        assert SIM_DEAD_ZONE[w] <= dz[w] <= SIM_DEAD_ZONE[w] + 12, (w, dz[w])
    assert lines[15:] == ['CALIB,saved', 'DONE']
    # Issue 21: the save never stops the control tick. The simulator charges the chip's
    # 3.4 ms per byte with EEPE set meanwhile (the busy time below), so a save that waited
    # for its bytes in the loop (about 90 ms for a whole record) would stretch periods;
    # every period of the whole CALIB stays within the firmware's 20 +- 0.5 ms.
    stats = robot.sim.stats()
    written = stats['eeprom']['writes']
    assert written > 0 and stats['eeprom']['busy_s'] >= written * 3.3e-3, stats['eeprom']
    assert stats['control_period_ms']['out_of_tolerance'] == 0, stats['control_period_ms']
    figure('CALIB save: %d EEPROM bytes, %.1f ms busy; control period %.3f ... %.3f ms',
           written, stats['eeprom']['busy_s'] * 1e3, stats['control_period_ms']['min'],
           stats['control_period_ms']['max'])
    figure('CALIB took %.1f s sim; dz %s; fwd done %s; rev done %s', duration, dz,
           done['fwd'], done['rev'])
    assert 25.0 <= duration <= 45.0

    def loaded(values, tag):
        return 'CALIB,%s,' % tag + ','.join('%s:%d' % (w, values[w]) for w in CALIB_ORDER)

    expected_banner = ['RESET,other',
                       loaded(done['fwd'], 'loaded,fwd'), loaded(done['rev'], 'loaded,rev'),
                       loaded(dz, 'loaded,dz'), 'READY', 'ENC_RESET', 'Robot initialized']
    # power-cycle: EEPROM kept
    robot.fw.skip()
    robot.sim.control('reset')
    assert robot.fw.banner(5.0) == expected_banner
    # a new simulator process on the same EEPROM file
    robot.fw.close()
    robot.sim.stop()
    assert os.path.getsize(eeprom) == 1024
    again = robot_factory(speed=2.0, eeprom=eeprom, name='sim2')
    assert again.banner == expected_banner


def test_calib_abort_keeps_eeprom_and_busy_rules(robot_factory, tmp_path):
    robot = robot_factory(speed=3.0)
    robot.fw.skip()
    robot.fw.send('CALIB')
    robot.fw.expect('CALIB,start,phase:deadzone', 2.0)
    robot.fw.expect(re.compile(r'^CALIB,dz,FL:\d+$'), 10.0)
    for command, reply in (('FWD,100,500', 'BUSY'), ('FWD,100', 'ERROR: Unknown'),
                           ('VEL,0,0,0', 'BUSY'), ('TMOTOR,FL,100', 'BUSY'),
                           ('TENC', 'BUSY'), ('CALIB', 'BUSY')):
        robot.fw.send(command)
        got = robot.fw.next_lines(1, 2.0, lambda t: not t.startswith(('ENC,', 'CALIB,dz')))
        assert got == [reply], command
    robot.fw.send('READ')
    assert len(robot.fw.next_lines(4, 2.0, INT_LINE.match)) == 4
    robot.fw.send('STOP')
    tail = replies(robot.fw.lines_until('DONE', 2.0))
    assert tail[-2:] == ['CALIB,aborted', 'DONE']
    robot.fw.read_for(0.2)
    assert is_braked(robot.sim.truth())
    robot.fw.skip()
    robot.sim.control('reset')
    assert robot.fw.banner(5.0)[1] == 'CALIB,defaults'    # nothing was saved


# ---- ODOM against the true body velocity ----------------------------------------------

ODOM_CASES = [(200, 0, 0), (0, 150, 0), (0, 0, 500), (200, 100, 0), (150, 0, 300),
              (-250, 120, -800)]


def expected_scale(command, limit_mm_s=150 * 50 / TICKS_PER_MM, k_mm=200.0):
    """Return the common factor the firmware applies when a wheel would exceed its limit."""
    vx, vy, wz = command
    wheels = (vx - vy - k_mm * wz / 1000.0, vx + vy + k_mm * wz / 1000.0,
              vx + vy - k_mm * wz / 1000.0, vx - vy + k_mm * wz / 1000.0)
    return min(1.0, limit_mm_s / max(abs(w) for w in wheels))


@pytest.mark.serial  # host VEL stream in wall time to a real-time chip
def test_odom_matches_true_body_velocity(robot_factory):
    robot = robot_factory(speed=1.0)
    robot.fw.skip()
    robot.fw.send('VEL,0,0,0')
    robot.fw.expect('OK', 2.0)
    rows = []
    for vx, vy, wz in ODOM_CASES:
        line = 'VEL,%d,%d,%d' % (vx, vy, wz)
        for attempt in range(3):
            robot.longest_gap = 0.0
            robot.vel_for(line, 0.7)                  # settle
            settle = robot.fw.take()
            t_a = robot.sim_time()
            t_b = robot.vel_for(line, 0.8)
            window = robot.fw.take()
            if 'ERROR: Watchdog' not in settle + window:
                break
            # The stream is paced by this process; descheduled for ~200 ms (sim time)
            # it lets the watchdog trip, which is the firmware doing its job. The gap
            # is read over the control socket after each write, hence the margin.
            assert robot.longest_gap >= 0.15, \
                'watchdog tripped with VEL every %.0f ms' % (robot.longest_gap * 1000)
            figure('VEL%s: host stalled %.0f ms, watchdog tripped; window retried',
                   (vx, vy, wz), robot.longest_gap * 1000)
            assert robot.stop()[-1] == 'DONE'
        else:
            pytest.fail('this host stalled the VEL stream past the watchdog three times')
        odoms = [ODOM.match(t) for t in window if t.startswith('ODOM,')]
        odom = [statistics.mean(int(m.group(i)) for m in odoms) for i in (1, 2, 3)]
        window = [r for r in robot.sim.truth_log() if t_a <= r['t'] <= t_b]
        true = [statistics.mean(r[k] for r in window) * 1000.0 for k in ('vx', 'vy', 'wz')]
        rows.append(((vx, vy, wz), odom, true, len(odoms)))
    assert robot.stop()[-1] == 'DONE'
    params = robot.sim.params()
    worst = 0.0
    for command, odom, true, count in rows:
        figure('VEL%s: ODOM mean (%d lines) %s, true %s', command, count,
               [round(v, 1) for v in odom], [round(v, 1) for v in true])
        assert count >= 12
        # ODOM is wheel kinematics; the true body also creeps on the floor (rollers'
        # drag, centripetal force): at most steady_creep_bound, derived from the physics
        creep, creep_w = steady_creep_bound(params, *(v / 1000.0 for v in command))
        for measured, real, slack in zip(odom, true, (creep * 1e3, creep * 1e3, creep_w * 1e3)):
            error = abs(measured - real)
            worst = max(worst, error)
            assert error <= 1.0 + 0.005 * abs(real) + slack, (command, odom, true)
        scale = expected_scale(command)
        for target, real, slack in zip(command, true, (creep * 1e3, creep * 1e3, creep_w * 1e3)):
            assert abs(real - scale * target) <= 3.0 + 0.02 * abs(target) + slack, (command, true)
    figure('ODOM vs truth: worst component error %.2f (mm/s or mrad/s)', worst)


# ---- watchdog -------------------------------------------------------------------

@pytest.mark.serial  # host VEL stream in wall time to a real-time chip
def test_watchdog_fires_200_to_220ms_after_last_vel_and_brakes(robot_factory):
    robot = robot_factory(speed=1.0)
    sim_latency, wall_latency = [], []
    for trial in range(3):
        robot.fw.skip()
        robot.fw.send('VEL,250,0,100')
        assert robot.fw.next_lines(1, 2.0, lambda t: t.startswith(('OK', 'DONE', 'ERR')))[0] \
            == 'OK'
        robot.vel_for('VEL,250,0,100', 0.6)
        assert robot.sim.truth()['duty'][0] > 30
        robot.fw.read_for(0.05)                 # the stream's last line reaches the MCU
        t_before = robot.sim_time()
        wall_sent = time.monotonic()
        robot.fw.send('VEL,250,0,100')
        t_vel = robot.sim.line_received_after(t_before)
        arrived, _ = robot.fw.expect_time('ERROR: Watchdog', 2.0)
        robot.fw.read_for(0.05)
        assert is_braked(robot.sim.truth())
        sim_latency.append((robot.sim.motors_stopped_at() - t_vel) * 1000.0)
        wall_latency.append((arrived - wall_sent) * 1000.0)
        # latched: a VEL now gets BUSY; STOP clears it
        robot.fw.send('VEL,250,0,100')
        assert robot.fw.next_lines(1, 2.0, lambda t: not t.startswith('ENC,')) == ['BUSY']
        assert replies(robot.stop()) == ['DONE']
    figure('watchdog: motors off %s ms (sim) after the last VEL reached the MCU; '
           'ERROR line %s ms (wall) after its write',
           ['%.1f' % v for v in sim_latency], ['%.0f' % v for v in wall_latency])
    assert all(200.0 <= v <= 220.0 for v in sim_latency)
    # wall time only bounds it from below: a loaded machine slows the simulator down
    assert all(150.0 <= v <= 2000.0 for v in wall_latency)


# ---- faults -------------------------------------------------------------------

def test_stall_during_move_reports_wheel_and_position(robot_factory):
    robot = robot_factory(speed=3.0)
    start = robot.true_ticks()
    robot.fw.skip()
    robot.fw.send('FWD,100,20000')
    robot.fw.expect('OK', 2.0)
    robot.wait_sim(0.5)
    robot.sim.control('stall FL on')
    t_stall = robot.sim_time()
    stalled_at = robot.true_ticks()[0] - start[0]
    lines = robot.fw.lines_until('ERROR: Stalled', 10.0)
    t_error = robot.sim_time()
    stall_lines = [t for t in replies(lines) if t.startswith('STALL')]
    assert stall_lines == ['STALL,FL,pos=%d' % stalled_at] and replies(lines)[-2:] == \
        [stall_lines[0], 'ERROR: Stalled']
    robot.fw.read_for(0.1)
    assert is_braked(robot.sim.truth())
    figure('stall (MOVING): STALL,FL reported %.2f s (sim) after the wheel was blocked',
           t_error - t_stall)
    assert 4.9 <= t_error - t_stall <= 5.5
    robot.sim.control('stall FL off')
    robot.fw.send('FWD,100,500')
    assert robot.fw.next_lines(1, 2.0, lambda t: not t.startswith('ENC,')) == ['BUSY']
    assert replies(robot.stop()) == ['DONE']
    robot.fw.send('FWD,100,860')
    assert replies(robot.fw.lines_until('DONE', 5.0))[-1] == 'DONE'


def test_stall_under_vel_detected_after_5s(tmp_path):
    # Scripted, in simulated time: the VEL stream every 100 ms of the firmware's clock
    # (no host to fall late), RR blocked 0.7 s into the drive.
    t_stall, t_end = 1.0, 7.0
    inputs = [(round(0.3 + 0.1 * k, 3), 'VEL,200,0,0') for k in range(int((t_end - 0.3) / 0.1))]
    run = run_scripted(tmp_path, until=t_end + 0.5, faults=[(t_stall, 'stall RR on')],
                       inputs=inputs + [(t_end + 0.1, 'STOP')])
    out = run.output()
    texts = [t for _, t in out]
    t_error = next(t for t, text in out if text == 'ERROR: Stalled')
    truth = run.truth()
    stalled_at = next(r for r in truth if r['t'] >= t_stall + 0.02)['wheel_ticks'][3]
    lines = replies(texts)
    assert 'ERROR: Watchdog' not in lines
    index = lines.index('ERROR: Stalled')
    assert lines[index - 1] == 'STALL,RR,pos=%d' % stalled_at
    assert is_braked(next(r for r in truth if r['t'] >= t_error + 0.1))
    figure('stall (VELOCITY): ERROR: Stalled %.2f s (sim) after RR was blocked',
           t_error - t_stall)
    assert 4.9 <= t_error - t_stall <= 5.6
    assert lines[-1] == 'DONE'


def test_i2c_fault_reported_firmware_keeps_answering_and_recovers(robot_factory):
    robot = robot_factory(speed=1.0)
    robot.fw.skip()
    robot.fw.send('FWD,100,20000')
    robot.fw.expect('OK', 2.0)
    robot.fw.read_for(0.3)
    t_off = robot.sim.set_i2c(False)
    robot.fw.expect('ERROR: I2C fault', 2.0)
    t_fault = robot.sim_time()
    figure('I2C fault reported %.0f ms (sim) after the PCA9685 stopped answering',
           (t_fault - t_off) * 1000.0)
    # the loop never hangs: READ, STOP and the 1 Hz ENC keep coming
    assert len(robot.fw.read_counts()) == 4
    robot.fw.send('STOP')
    robot.fw.expect('DONE', 1.0)
    # the bus is still dead: the brake retries in IDLE count as transfers, so the
    # fault comes back by itself (a host never sees a quiet IDLE over a dead bus)
    robot.fw.expect('ERROR: I2C fault', 1.0)
    robot.fw.send('FWD,100,500')
    assert robot.fw.next_lines(1, 2.0, lambda t: not t.startswith('ENC,')) == ['BUSY']
    assert len(robot.fw.read_counts()) == 4
    stats = robot.sim.stats()
    robot.sim.control('i2c on')
    robot.fw.read_for(0.3)
    assert is_braked(robot.sim.truth())          # the brake got through once the bus answered
    assert replies(robot.stop()) == ['DONE']
    robot.fw.skip()
    robot.fw.send('FWD,100,860')
    body = replies(robot.fw.lines_until('DONE', 5.0))
    assert body == ['ENC_RESET', 'MOVE cmd: dir=1 spd=100 ticks=860', 'OK', 'DONE']
    period = stats['control_period_ms']
    figure('control period during the I2C fault run: mean %.3f max %.3f ms',
           period['mean'], period['max'])


@pytest.mark.serial  # host VEL stream in wall time to a real-time chip
def test_unplug_link_disappears_and_returns_watchdog_brakes_meanwhile(robot_factory):
    robot = robot_factory(speed=1.0)
    robot.fw.skip()
    robot.fw.send('VEL,200,0,0')
    robot.fw.expect('OK', 2.0)
    robot.vel_for('VEL,200,0,0', 0.8)
    assert robot.sim.truth()['duty'][0] > 30
    assert robot.sim.control('unplug 1') == 'ok unplug 1'
    t_unplug = robot.sim_time()
    wall_unplug = time.monotonic()
    assert not os.path.exists(robot.sim.link)
    for _ in range(10):                           # a host still writing: nobody hears it
        try:
            robot.fw.send('VEL,200,0,0')
        except OSError:
            break
        time.sleep(0.01)
    robot.fw.close()
    while not os.path.exists(robot.sim.link) and time.monotonic() < wall_unplug + 5.0:
        time.sleep(0.02)
    back_after = time.monotonic() - wall_unplug
    assert os.path.exists(robot.sim.link)
    assert is_braked(robot.sim.truth())
    t_vel = robot.sim.stats()['uart']['last_line_rx_at_s']
    assert t_vel <= t_unplug
    latency = (robot.sim.motors_stopped_at() - t_vel) * 1000.0
    figure('unplug 1: link back after %.2f s wall; watchdog braked %.1f ms (sim) after the '
           'last VEL reached the MCU', back_after, latency)
    assert 0.9 <= back_after <= 2.0
    assert 200.0 <= latency <= 220.0
    # The 1 s outage is wall time: a simulator slowed by a loaded host may not have
    # let the braked wheels coast to rest yet, and counts taken after the reset would
    # then show that coasting. Wait for rest (truth) before reopening.
    assert poll_until(lambda: all(r == 0.0 for r in robot.sim.truth()['wheel_rate']), 5.0), \
        'wheels still turning after the watchdog brake'
    robot.fw = FirmwareSession(robot.sim.link, sim=robot.sim)  # opening the new pty resets the MCU
    assert robot.fw.banner(5.0) == ['RESET,other', 'CALIB,defaults', 'READY', 'ENC_RESET',
                                    'Robot initialized']
    assert robot.fw.read_counts() == [0, 0, 0, 0]
    robot.fw.send('VEL,100,0,0')                  # a first VEL again
    assert robot.fw.next_lines(1, 2.0, lambda t: not t.startswith('ENC,')) == ['OK']
    assert replies(robot.stop()) == ['DONE']


# ---- resets and budgets in scripted runs (simulated time, no host) --------------------

CONTROL_PERIOD_MS = 20.0      # config.h CONTROL_PERIOD_US
TICK_TOLERANCE_MS = 0.5       # protocol.md: the control tick runs every 20 ms +- 0.5 ms
PEAK_RAM_BUDGET = 1700        # bytes, static + deepest stack (issue 11, msg_docs/reliability.md)


def test_reset_is_a_power_cycle_and_the_firmware_boots_again(tmp_path):
    t_reset = 1.0
    run = run_scripted(tmp_path, until=1.5, faults=[(t_reset, 'reset')])
    after = replies(text for t, text in run.output() if t >= t_reset)
    # RESET,other: optiboot clears MCUSR, as after the first boot
    assert after == ['RESET,other', 'CALIB,defaults', 'READY', 'ENC_RESET', 'Robot initialized']
    mcu = run.stats()['mcu']
    assert mcu['resets']['power'] == 2                    # the run's start is a power-on too
    assert mcu['resets']['watchdog'] == mcu['resets']['external'] == 0
    assert mcu['last_reset'] == 'power'
    assert mcu['last_reset_at_s'] == pytest.approx(t_reset, abs=1e-6)  # a fault's exact cycle


def test_control_period_and_peak_ram_hold_through_a_stall_and_an_i2c_fault(tmp_path):
    until = 9.0
    run = run_scripted(tmp_path, until=until,
                       inputs=[(0.5, 'FWD,40,20000'), (7.0, 'STOP'), (7.5, 'FWD,100,1719'),
                               (8.5, 'STOP')],
                       faults=[(1.0, 'stall RL on'), (6.9, 'stall RL off'), (7.4, 'i2c off'),
                               (8.4, 'i2c on')])
    lines = run.output()
    events = [text for _, text in lines if text.startswith(('STALL', 'ERROR'))]
    assert events[0].startswith('STALL,RL,') and 'ERROR: Stalled' in events
    assert 'ERROR: I2C fault' in events
    stats = run.stats()
    period = stats['control_period_ms']
    figure('stall and I2C fault: control period %s; RAM static %d B, peak %d B', period,
           stats['static_bytes'], stats['peak_ram_bytes'])
    assert period['out_of_tolerance'] == 0
    # One heartbeat toggle per tick; the first tick comes one period after the set-up
    # ('Robot initialized'), the first toggle opens the first period.
    # (A tick may be late by its tolerance: the last one due may fall past the end.)
    t_ready = next(t for t, text in lines if text == 'Robot initialized')
    due_ms = (until - t_ready) * 1e3 - TICK_TOLERANCE_MS
    assert period['count'] >= int(due_ms / CONTROL_PERIOD_MS) - 1
    # The tick's deadline advances by the period on the crystal's clock (app.cpp), so
    # the mean is the period to within the two end ticks' tolerance over the count.
    assert abs(period['mean'] - CONTROL_PERIOD_MS) <= 2 * TICK_TOLERANCE_MS / period['count']
    assert stats['static_bytes'] < stats['peak_ram_bytes'] <= PEAK_RAM_BUDGET


# ---- encoder counting at full speed -------------------------------------------------

def test_no_lost_count_over_a_minute_at_full_speed_all_wheels(robot_factory):
    # Position moves at speed 255 drive all four wheels at the calibrated top rate
    # (150 ticks/period = 7,500 ticks/s each, 30,000 edges/s) without host pacing, so
    # the simulator can run flat out. Each move is checked on its own: firmware counts
    # (READ) against the true counts since its ENC_RESET.
    robot = robot_factory(speed=0)
    total_ticks, lost = 0, []
    for move in ('FWD,255,160000', 'BWD,255,160000', 'LEFT,255,160000'):
        before = robot.true_ticks()
        robot.fw.skip()
        robot.fw.send(move)
        lines = replies(robot.fw.lines_until(re.compile(r'^(DONE|ERROR)'), 60.0))
        assert lines[-1] == 'DONE', lines
        robot.fw.read_for(0.1)
        after = robot.true_ticks()
        counts = robot.fw.read_counts()
        truth = [b - a for a, b in zip(before, after)]
        total_ticks += sum(abs(v) for v in truth)
        lost.append([c - t for c, t in zip(counts, truth)])
        assert counts == truth, (move, counts, truth)
    log = robot.sim.truth_log()
    # 7,500 ticks/s commanded; strafing (LEFT) at PWM 255 the rollers' drag holds the
    # slowest motor (RL, 7,500 free) near 7,320 ticks/s (firmware/sim/README.md,
    # `make -C firmware/sim figures`), so "full speed" is >= 7,000 on every wheel
    fast = sum(1 for r in log if all(abs(v) >= 7000 for v in r['wheel_rate']))
    full_speed_s = fast / 100.0                   # truth records are 100 Hz of sim time
    stats = robot.sim.stats()
    figure('full speed: %d edges counted, lost %s; %.1f s (sim) with all four wheels >= 7000 '
           'ticks/s; encoder ISR peak %.1f%% CPU, %.1f cycles/edge, x%.2f real time',
           total_ticks, lost, full_speed_s, 100 * stats['encoder_isr_share_peak_1s'],
           stats['cycles_per_edge'], stats['speed_achieved'])
    assert full_speed_s >= 60.0


# ---- framing over the real UART ---------------------------------------------------

def test_framing_line_lengths_terminators_and_garbage(robot_factory):
    robot = robot_factory(speed=2.0)
    fw = robot.fw

    def answer(data, count=1):
        """Write data; return the next count replies plus any that follow within 0.2 s."""
        fw.skip()
        fw.write(data)
        got = fw.next_lines(count, 3.0, lambda t: not t.startswith(TELEMETRY)) if count else []
        return got + replies(fw.read_for(0.2))

    line31 = 'FWD,100,' + '0' * 20 + '860'
    assert len(line31) == 31
    assert answer(line31.encode() + b'\n', 3) == [
        'ENC_RESET', 'MOVE cmd: dir=1 spd=100 ticks=860', 'OK']
    assert replies(robot.stop()) == ['DONE']
    line32 = 'FWD,100,' + '0' * 21 + '860'
    assert answer(line32.encode() + b'\n') == ['ERROR: Buffer overflow']
    assert answer((line32 + '0').encode() + b'\n') == ['ERROR: Buffer overflow']
    assert answer(b'X' * 300 + b'\n') == ['ERROR: Buffer overflow']
    assert is_braked(robot.sim.truth())           # nothing of the long lines ran
    # \r\n: one command plus an empty line; a bare \r ends a line too
    assert answer(b'STOP\r\n') == ['DONE']
    assert answer(b'STOP\r') == ['DONE']
    got = answer(b'\n\n\r\n\rREAD\n', 4)           # empty lines get no reply at all
    assert len(got) == 4 and all(INT_LINE.match(t) for t in got), got
    # bytes outside printable ASCII, bad names, parameters and numbers
    for data in (b'ST\xffOP\n', b'\x00\x80\xfe\x1b\n', b'STOPX\n', b'FWD,100\n',
                 b'FWD,100,0\n', b'FWD,100,-5\n', b'VEL,1,2,3,4\n', b'FWD,100,2147483648\n'):
        assert answer(data) == ['ERROR: Unknown'], data
    # several lines in one write; the one after garbage parses normally
    got = answer(b'\xc3\xa9\nREAD\nTURN,300,-500\n', 8)
    assert got[0] == 'ERROR: Unknown' and all(INT_LINE.match(t) for t in got[1:5])
    assert got[5:8] == ['ENC_RESET', 'MOVE cmd: dir=5 spd=255 ticks=-500', 'OK']
    if 'DONE' not in got[8:]:
        got += replies(fw.lines_until(re.compile('^(DONE|ERROR)'), 5.0))
    assert got[8:] == ['DONE']
    assert fw.raw.count(b'\n') == fw.raw.count(b'\r\n')


def test_overflow_and_unknown_do_not_disturb_a_running_move(robot_factory):
    robot = robot_factory(speed=2.0)
    robot.fw.skip()
    robot.fw.send('FWD,100,3000')
    robot.fw.expect('OK', 2.0)
    robot.fw.send('A' * 40)
    robot.fw.send('NOPE')
    got = robot.fw.next_lines(2, 2.0, lambda t: not t.startswith(TELEMETRY))
    assert got == ['ERROR: Buffer overflow', 'ERROR: Unknown']
    assert replies(robot.fw.lines_until('DONE', 10.0)) == ['DONE']
    assert sum(robot.fw.read_counts()) / 4 == pytest.approx(3000, abs=34)


# ---- BUSY and preemption over the wire ---------------------------------------------

def test_busy_rules_during_tmotor_tenc_and_vel(robot_factory):
    robot = robot_factory(speed=1.0)
    fw = robot.fw

    def reply_to(command, count=1):
        fw.send(command)
        return fw.next_lines(count, 2.0, lambda t: not t.startswith(TELEMETRY))

    fw.skip()
    assert reply_to('TMOTOR,FL,100', 2) == ['ENC_RESET', 'TMOTOR,FL,pwm:100']
    for command in ('FWD,100,500', 'VEL,100,0,0', 'TENC', 'CALIB'):
        assert reply_to(command) == ['BUSY'], command
    assert reply_to('TMOTOR,RR,-300') == ['TMOTOR,RR,pwm:-255']    # retarget, no ENC_RESET
    fw.read_for(0.2)
    duty = robot.sim.truth()['duty']
    assert duty[0] == 0 and duty[3] == pytest.approx(-255, abs=1)
    assert reply_to('STOP') == ['DONE']

    assert reply_to('TENC', 2) == ['ENC_RESET', 'TENC,started']
    for command in ('TMOTOR,FL,100', 'TENC', 'CALIB', 'BWD,80,860', 'VEL,0,0,0'):
        assert reply_to(command) == ['BUSY'], command
    assert reply_to('STOP') == ['DONE']

    assert reply_to('VEL,100,0,0') == ['OK']
    for command in ('CALIB', 'TMOTOR,FL,100', 'TENC'):
        assert reply_to(command) == ['BUSY'], command
        fw.send('VEL,100,0,0')                    # keep the watchdog fed
    # preemption: a move ends velocity mode, a VEL ends a move, a move replaces a move
    assert reply_to('FWD,100,5000', 4) == ['DONE', 'ENC_RESET',
                                           'MOVE cmd: dir=1 spd=100 ticks=5000', 'OK']
    assert reply_to('BWD,80,860', 4) == ['DONE', 'ENC_RESET',
                                         'MOVE cmd: dir=2 spd=80 ticks=860', 'OK']
    assert reply_to('VEL,0,0,0', 2) == ['DONE', 'OK']
    assert reply_to('STOP') == ['DONE']
    assert reply_to('STOP') == ['DONE']          # STOP in IDLE answers too
    with pytest.raises(SessionTimeout):
        fw.next_lines(1, 0.3, lambda t: not t.startswith(TELEMETRY))


# ---- the stopping-accuracy benchmark, one move ----------------------------------------

def test_bench_moves_one_move(tmp_path):
    from harness.bench import moves as bench_moves
    lines = []
    rows = bench_moves.run(lines, speed=3.0, targets=(860,), speeds=(100,),
                           directions=('DIAGFL',), workdir=tmp_path / 'bench')
    assert len(rows) == 1 and rows[0]['end'] == 'DONE'
    assert abs(rows[0]['error_ticks']) <= bench_moves.TOLERANCE_TICKS
    assert any(line.startswith('| DIAGFL | 100 | 860 |') for line in lines)

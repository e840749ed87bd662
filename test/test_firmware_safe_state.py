"""The firmware's one safe-state rule and TMOTOR's stall guard, on the simulated robot (issue 21).

The real ELF in simavr, with the real HAL and its cache of unchanged PCA9685
values (which the host tests model, fake_port.h):

- A steady TMOTOR sends nothing new; before issue 21 the cache answered
  every write "ok", so a bus that stopped answering (``i2c off``) or was held
  low (``i2c hang``) was never seen and the wheel drove on. Each wheel's value
  is now sent anyway on every fourth control tick.
- The boot brake is checked: after a reset during VEL the PCA9685 still
  drives; a chip that does not answer at boot is reported, and braked the
  moment it answers.
- TMOTOR into a stalled wheel is braked with STALL + ERROR: Stalled after its
  I^2 t budget (config.h "TMOTOR stall": 2.34 s at PWM 255), and the wiring
  check's two phases into a silent encoder at that PWM still go through.

Times are the simulator's own (its clock, its records of the UART taking a
line end and of the PCA9685 write that stopped the motors), so host latency
does not enter the bounds. Run with ``pytest -s`` for the measured figures.
"""

import re
import time

import pytest

from conftest import is_braked, needs_sim
from harness.firmware_session import FirmwareSession
from harness.simulator import run_scripted, SimulatedRobot

pytestmark = needs_sim

CONTROL_PERIOD_MS = 20.0
I2C_FAULT_LIMIT = 5           # firmware config.h
REFRESH_TICKS = 4             # a wheel's unchanged value is sent every 4th tick (robot.cpp)
HW_WATCHDOG_MS = 128.0        # WDTO_120MS: 16 k cycles of the 128 kHz WDT oscillator
FORCED_RESET_MS = 16.0        # the WDT interrupt re-arms the watchdog at 16 ms
TRUTH_PERIOD_MS = 10.0
# TMOTOR stall budget (config.h): 3 s at the TB6612FNG's 1.2 A; a stalled motor
# at PWM 255 draws 1.362 A (sim params.c: 1.2 A at 11.1 V, on a full 12.6 V pack).
STALL_BUDGET_S = 3.0
STALL_CURRENT_RATIO = 1362.0 / 1200.0


def figure(text, *args):
    """Print one measured value for the docs (shown by pytest -s)."""
    print('FIGURE ' + (text % args if args else text), flush=True)


def stall_seconds(pwm):
    """Return how long TMOTOR may drive a blocked wheel at |pwm|, to the firmware's tick."""
    ratio = abs(pwm) / 255.0 * STALL_CURRENT_RATIO
    ticks = -(-STALL_BUDGET_S / (CONTROL_PERIOD_MS / 1000.0) // (ratio * ratio))
    return ticks * CONTROL_PERIOD_MS / 1000.0


@pytest.fixture
def start_robot(tmp_path):
    """Yield start(speed) -> (sim, session); all stopped after."""
    made = []

    def start(speed=1.0, name='sim'):
        sim = SimulatedRobot(workdir=tmp_path / name, speed=speed).start()
        session = FirmwareSession(sim.link)
        made.append((sim, session))
        session.banner(8.0)
        session.skip()
        return sim, session

    yield start
    for sim, session in made:
        session.close()
        sim.stop()


def sim_time(sim):
    """Return the simulator's current time in seconds."""
    return sim.truth()['t']


def wait_sim(sim, fw, seconds):
    """Read lines until `seconds` of simulated time have passed; return them."""
    t_end = sim_time(sim) + seconds
    lines = []
    while sim_time(sim) < t_end:
        lines += fw.read_for(0.02)
    return lines


def start_tmotor(sim, fw, wheel, pwm):
    """Send TMOTOR and wait for its acknowledgement; return the sim time the MCU took it."""
    t_before = sim_time(sim)
    fw.send('TMOTOR,%s,%d' % (wheel, pwm))
    fw.expect('TMOTOR,%s,pwm:%d' % (wheel, pwm), 3.0)
    return sim.line_received_after(t_before)


def test_i2c_off_in_a_steady_tmotor_is_reported_and_the_brake_lands_when_it_answers(start_robot):
    sim, fw = start_robot(speed=0.5)   # half speed: the host's latency is small in sim time
    sim.set_lifted(True)
    start_tmotor(sim, fw, 'FL', 150)
    wait_sim(sim, fw, 0.3)
    # Steady: the PWM does not change, and the firmware still talks to the chip.
    before = sim.stats()['pca9685']['transactions']
    t0 = sim_time(sim)
    wait_sim(sim, fw, 1.0)
    sent = sim.stats()['pca9685']['transactions'] - before
    ticks = (sim_time(sim) - t0) * 1000.0 / CONTROL_PERIOD_MS
    assert sent >= ticks / REFRESH_TICKS - 1, (sent, ticks)
    fw.skip()
    t_off = sim.set_i2c(False)
    fw.expect('ERROR: I2C fault', 5.0)
    seen_ms = (sim_time(sim) - t_off) * 1000.0
    # The first refresh within 4 ticks, then every write a transfer, one per
    # tick for the one driven wheel, 5 failures; and the tick in progress.
    bound_ms = (REFRESH_TICKS + I2C_FAULT_LIMIT + 1) * CONTROL_PERIOD_MS
    figure('steady TMOTOR,FL,150: %d transfers in %.0f ticks; i2c off -> ERROR: I2C fault seen '
           'by the host %.0f ms (sim) later (firmware bound %.0f ms)',
           sent, ticks, seen_ms, bound_ms)
    # Host side: the line reaches the host and this test reads the clock after it.
    assert seen_ms <= bound_ms + 100.0
    assert not is_braked(sim.truth())       # the chip does not answer: it drives on
    t_on = sim.set_i2c(True)
    wait_sim(sim, fw, 0.1)
    t_braked = sim.motors_stopped_at()
    figure('i2c on: the brake lost to the fault landed %.0f ms (sim) later',
           (t_braked - t_on) * 1000)
    assert t_braked > t_on
    assert t_braked - t_on <= 2 * CONTROL_PERIOD_MS / 1000.0  # retried every tick, ERROR included
    assert is_braked(sim.truth())


def test_i2c_hang_during_a_steady_tmotor_resets_the_chip_and_brakes(tmp_path):
    # Scripted in simulated time: the hang starts at a known simulated instant (a live
    # run's control command lands some wall-clock latency after the test reads the time).
    t_hang = 1.3
    run = run_scripted(tmp_path, until=t_hang + 0.5, faults=[(0.0, 'lift on'),
                                                             (t_hang, 'i2c hang on')],
                       inputs=[(0.3, 'TMOTOR,RL,150')])
    texts = [text for _, text in run.output()]
    assert 'TMOTOR,RL,pwm:150' in texts and 'RESET,watchdog' in texts, texts[-20:]
    stats = run.stats()
    reset_ms = (stats['mcu']['last_reset_at_s'] - t_hang) * 1000.0
    braked_ms = (stats['pca9685']['motors_stopped_at_s'] - t_hang) * 1000.0
    # The refresh that times out comes within 4 ticks (its tick began with the
    # last kick), the watchdog interrupt one period later, the forced reset
    # 16 ms after that (10 ms margin); the boot brakes at once.
    bound_ms = REFRESH_TICKS * CONTROL_PERIOD_MS + HW_WATCHDOG_MS + FORCED_RESET_MS + 10.0
    figure('steady TMOTOR,RL,150, i2c hang on: watchdog reset %.0f ms later, duties 0 %.0f ms '
           'later (bound %.0f ms)', reset_ms, braked_ms, bound_ms)
    assert stats['mcu']['resets']['watchdog'] == 1
    assert not stats['pca9685']['hung']      # the boot's bus clear released it
    assert 0 < reset_ms <= bound_ms
    assert 0 < braked_ms <= bound_ms + 5.0
    assert is_braked(run.truth()[-1])


def test_boot_brake_is_checked_when_the_chip_does_not_answer(start_robot, tmp_path):
    sim, fw = start_robot(speed=1.0)
    fw.send('VEL,200,0,0')
    fw.expect('OK', 3.0)
    for _ in range(5):
        fw.send('VEL,200,0,0')
        fw.read_for(0.05)
    sim.control('i2c off')                   # the chip stops answering while driving
    fw.expect('ERROR: I2C fault', 3.0)
    assert not is_braked(sim.truth())
    # A reset (the port reopened: DTR) with the PCA9685 still driving, as after a
    # crash during VEL: the boot's brake does not reach it either.
    fw.close()
    time.sleep(0.3)                          # the simulator sees the port closed (POLLHUP)
    fw = FirmwareSession(sim.link)           # and the new open resets the MCU
    banner = fw.banner(8.0)
    assert banner[0].startswith('RESET,')
    t_boot = sim_time(sim)
    fw.expect('ERROR: I2C fault', 3.0)      # the checked brakes of the first ticks failed
    seen_ms = (sim_time(sim) - t_boot) * 1000.0
    assert not is_braked(sim.truth())
    t_on = sim.set_i2c(True)
    fw.read_for(0.2)
    t_braked = sim.motors_stopped_at()
    figure('reset during VEL with the chip silent: ERROR: I2C fault %.0f ms after the banner; '
           'i2c on -> braked %.0f ms later', seen_ms, (t_braked - t_on) * 1000.0)
    assert 0 < t_braked - t_on <= 2 * CONTROL_PERIOD_MS / 1000.0
    assert is_braked(sim.truth())
    fw.send('STOP')
    fw.expect('DONE', 3.0)
    fw.close()


@pytest.mark.parametrize('pwm', [255, -200])
def test_tmotor_into_a_stalled_wheel_is_braked_with_error(start_robot, pwm):
    sim, fw = start_robot(speed=2.0)
    sim.set_stall('FR', True)
    t_cmd = start_tmotor(sim, fw, 'FR', pwm)
    lines = fw.lines_until(re.compile(r'^ERROR: '), 20.0)
    replies = [text for text in lines if not text.startswith(('TEST,', 'ENC,', 'DROPPED,'))]
    assert re.match(r'^STALL,FR,pos=-?\d+$', replies[-2]), replies
    assert replies[-1] == 'ERROR: Stalled'
    fw.read_for(0.1)
    stopped_s = sim.motors_stopped_at() - t_cmd
    expected_s = stall_seconds(pwm)
    figure('TMOTOR,FR,%d into a stalled wheel: braked %.3f s (sim) after the command '
           '(budget %.2f s)', pwm, stopped_s, expected_s)
    # The budget runs from the first tick after the command (up to a tick
    # later); the brake is written in the tick that spends it; a tick of margin.
    assert expected_s - CONTROL_PERIOD_MS / 1000.0 <= stopped_s
    assert stopped_s <= expected_s + 2 * CONTROL_PERIOD_MS / 1000.0
    assert is_braked(sim.truth())


def test_wiring_check_phases_into_a_dead_encoder_are_no_stall(start_robot):
    # What the wiring check does for a wheel whose encoder is dead, at the
    # highest PWM it allows: 1 s forward, 1 s backward. The motor turns, nothing
    # counts; the firmware cannot tell that from a blocked wheel and must still
    # let both phases run (2.6 s of its 3 s budget at the rated current).
    sim, fw = start_robot(speed=1.0)
    sim.set_lifted(True)
    sim.set_encoder_dead('RL', True)
    start_tmotor(sim, fw, 'RL', 255)
    lines = wait_sim(sim, fw, 1.0)
    start_tmotor(sim, fw, 'RL', -255)
    lines += wait_sim(sim, fw, 1.0)
    assert not [text for text in lines if text.startswith(('ERROR', 'STALL'))], lines
    assert abs(sim.truth()['duty'][2]) > 200   # RL still driven
    fw.send('STOP')
    fw.expect('DONE', 3.0)

"""The simulator against the bare selftest program (firmware/sim/selftest/selftest.c).

The program is not the firmware: a polled UART, x4 decoders on the config.h
encoder pins (one pin-change vector per port), PCA9685 writes over a TWI with no
timeout, a Timer1 heartbeat on PB5, a watchdog kicked by its main loop only. So
what it shows of the simulator does not depend on what the firmware does: the
watchdog's periods, the PCA9685 keeping its outputs through an MCU reset, the
bootloader, the hand, the heartbeat measurement and the interrupt accounting.

Scripted runs in simulated time (run_scripted, --speed 0), except the bootloader,
which needs a host opening the port (an external reset); nothing is judged in
wall time. What the real firmware shows of the simulator is tested with it
(test/README.md): the banner and echo at the firmware's UBRR
(test_sim_scripted.py), I2C NACK, bus clear and a bus held for good
(test_firmware_sim.py, test_firmware_robustness.py, test_firmware_safe_state.py),
the wiring faults (test_wiring_sim.py), EEPROM across runs (test_firmware_sim.py).
"""

import contextlib
import json
import os
import re
import signal
import time

import pytest

from conftest import needs_sim
from harness.firmware_session import FirmwareSession
from harness.paths import SELFTEST_SOURCE
from harness.simulator import build_bare_program, run_scripted, SimulatedRobot
from harness.waiting import poll_until

pytestmark = needs_sim

# optiboot clears MCUSR before the program runs, whatever the reset (firmware/sim/README.md)
BANNER = 'SELFTEST READY MCUSR=00'
SIGNS = (1, -1, 1, -1)           # shaft sign to wheel-forward, FL FR RL RR: right wheels mirrored
CPU_HZ = 16e6
WDT_OSC_HZ = 128e3               # the watchdog's own oscillator (ATmega328P datasheet, WDT)
WDT_120MS_S = 16384 / WDT_OSC_HZ  # WDTO_120MS: 16K oscillator cycles = 128 ms
WDT_15MS_S = 2048 / WDT_OSC_HZ   # WDTO_15MS: 2K cycles = 16 ms
Q_DELAY_S = 0.050                # selftest.c 'Q': _delay_ms(50) between its two wdt_enable()
# From the UART taking a line's end to the program acting on it (its last WDT kick):
# strtol and the first TWI START, a few hundred cycles; 1 ms (16,000 cycles) bounds it.
LINE_HANDLING_S = 1e-3
HEARTBEAT_S = (39999 + 1) * 8 / CPU_HZ   # selftest.c Timer1: CTC at OCR1A 39999, clk/8
# An interrupt is served once the instruction under way is done (datasheet, "Interrupt
# Response Time"); no instruction of the ATmega328P takes more than 4 cycles.
LATENCY_CYCLES = 4
STATS_MS_ROUNDING = 0.00005      # stats print periods in ms with 4 decimals
HAND_RATE = 2000                 # ticks/s, wheel-forward (a person rolling the wheel briskly)
BOOTLOADER_S = 0.5


@pytest.fixture(scope='module')
def selftest_elf(tmp_path_factory):
    return build_bare_program(SELFTEST_SOURCE, tmp_path_factory.mktemp('selftest') / 'st.elf')


def replies_after(run, t):
    """Return [(sim time, line)] the host got after sim time t."""
    return [(when, text) for when, text in run.output() if when > t]


def counts_of(text):
    """Return the four shaft counts of an 'E,...' reply."""
    assert text.startswith('E,'), text
    return [int(v) for v in text.split(',')[1:]]


# ---- the watchdog ------------------------------------------------------------------

def test_a_hung_twi_wait_is_reset_by_the_watchdog_and_the_pca9685_keeps_driving(
        selftest_elf, tmp_path):
    t_hang, t_release = 0.6, 1.0
    run = run_scripted(tmp_path, until=1.2, elf=selftest_elf,
                       inputs=[(0.1, 'G'), (0.2, 'M0 200'), (t_hang, 'M0 100')],
                       faults=[(t_hang, 'i2c hang on'), (t_release, 'i2c hang off')])
    stats = run.stats()
    mcu = stats['mcu']
    t_reset = mcu['last_reset_at_s']
    # 'G' armed WDTO_120MS; the main loop kicks it until it takes 'M0 100' (the last
    # line sent), whose first TWI wait never ends
    delay = t_reset - stats['uart']['last_line_rx_at_s']
    print('FIGURE watchdog reset %.3f ms after the line that hung the TWI' % (delay * 1e3))
    assert mcu['resets']['watchdog'] == 1 and mcu['last_reset'] == 'watchdog'
    assert WDT_120MS_S <= delay <= WDT_120MS_S + LINE_HANDLING_S
    # The hung write never answers. optiboot starts the program with the WDT off, so
    # the rebooted program waits in its first PCA9685 write until the bus is released,
    # then that write goes through and it boots.
    after = replies_after(run, t_hang)
    assert [text for _, text in after] == [BANNER]
    assert after[0][0] > t_release
    assert not stats['pca9685']['hung']
    # The PCA9685 keeps its registers through the MCU reset: FL driven as before.
    before = [r for r in run.truth() if r['t'] < t_hang][-1]['duty'][0]
    through = [r['duty'][0] for r in run.truth() if t_hang <= r['t']]
    assert before > 0 and set(through) == {before}


def test_a_watchdog_period_shortened_while_it_runs_takes_effect_at_once(selftest_elf, tmp_path):
    t_sent = 0.2
    run = run_scripted(tmp_path, until=0.4, elf=selftest_elf, inputs=[(t_sent, 'Q')])
    stats = run.stats()
    mcu = stats['mcu']
    # 'Q': wdt_enable(WDTO_120MS), 50 ms later wdt_enable(WDTO_15MS) (each with a WDR),
    # then a hang. The reset is 16 ms after the second, not 128 ms (simavr 1.6 alone
    # keeps the old prescaler until the next timeout: firmware/sim/mcu.c).
    delay = mcu['last_reset_at_s'] - stats['uart']['last_line_rx_at_s']
    print('FIGURE WDT shortened to 15 ms 50 ms after arming: reset %.3f ms after Q'
          % (delay * 1e3))
    assert mcu['resets']['watchdog'] == 1 and mcu['last_reset'] == 'watchdog'
    assert Q_DELAY_S + WDT_15MS_S <= delay <= Q_DELAY_S + WDT_15MS_S + LINE_HANDLING_S
    assert [text for _, text in replies_after(run, t_sent)] == [BANNER]


# ---- the bootloader (a host opening the port) -------------------------------------------

def test_an_external_reset_waits_in_the_bootloader_while_the_pca9685_keeps_driving(
        selftest_elf, tmp_path):
    with SimulatedRobot(workdir=tmp_path / 'sim', elf=selftest_elf) as sim:
        # opening the port is an external reset; no bootloader time yet
        with contextlib.closing(FirmwareSession(sim.link, sim=sim)) as fw:
            fw.expect(BANNER, 5.0)
            fw.send('M2 150')
            fw.expect('OK', 2.0)
            sim.set_bootloader(BOOTLOADER_S)
            # a new pty, so that the next open is surely a new port open (DTR)
            sim.control('unplug 0.2')
        assert poll_until(lambda: os.path.exists(sim.link), 5.0), 'the link did not come back'
        with contextlib.closing(FirmwareSession(sim.link, sim=sim)) as fw:
            fw.expect(BANNER, 5.0)
        mcu = sim.stats()['mcu']
        started = re.findall(r'bootloader left, firmware starts at t=([\d.]+) s', sim.stderr())
        log = sim.truth_log()
    t_reset = mcu['last_reset_at_s']
    assert mcu['last_reset'] == 'external' and mcu['resets']['external'] == 2
    assert len(started) == 1
    waited = float(started[0]) - t_reset
    print('FIGURE external reset at t=%.3f s: program started %.3f s later' % (t_reset, waited))
    assert waited == pytest.approx(BOOTLOADER_S, abs=0.0005)    # stderr prints ms
    # RL (M2) driven all along: the PCA9685 is not reset with the MCU
    before = [r for r in log if r['t'] < t_reset][-1]
    during = [r for r in log if t_reset <= r['t'] < t_reset + BOOTLOADER_S]
    assert before['duty'][2] > 0
    assert len(during) >= BOOTLOADER_S / 0.010 - 1                # truth records every 10 ms
    assert all(r['duty'][2] == before['duty'][2] and r['wheel_rate'][2] > 0 for r in during)


# ---- the hand, the heartbeat, the encoder interrupts ---------------------------------------

def test_the_hand_turns_a_lifted_wheel_at_its_rate(selftest_elf, tmp_path):
    t_first, t_second = 0.6, 0.9      # both while the hand turns FL (0.5 .. 0.95 s)
    run = run_scripted(tmp_path, until=1.0, elf=selftest_elf,
                       faults=[(0.1, 'lift on'), (0.5, 'hand FL %d' % HAND_RATE),
                               (0.95, 'hand FL off')],
                       inputs=[(t_first, 'E'), (t_second, 'E')])
    first, second = [counts_of(text) for _, text in run.output() if text.startswith('E,')]
    turned = [b - a for a, b in zip(first, second)]
    print('FIGURE hand FL %d ticks/s for %.1f s: counts %s'
          % (HAND_RATE, t_second - t_first, turned))
    # The two E lines are taken the same number of cycles after they were sent; edges
    # at the rate, from wherever the wheel stood: within one count of rate x time.
    assert abs(turned[0] - HAND_RATE * (t_second - t_first)) <= 1
    assert turned[1:] == [0, 0, 0]


def test_the_heartbeat_of_an_exact_timer_measures_an_exact_period(selftest_elf, tmp_path):
    until = 1.0
    run = run_scripted(tmp_path, until=until, elf=selftest_elf)    # idle: no line, no wheel
    stats = run.stats()
    period = stats['control_period_ms']
    print('FIGURE selftest heartbeat: %s' % period)
    # Nothing else interrupts: each toggle is late by the instruction under way only.
    jitter_ms = LATENCY_CYCLES / CPU_HZ * 1e3 + STATS_MS_ROUNDING
    assert period['min'] >= HEARTBEAT_S * 1e3 - jitter_ms
    assert period['max'] <= HEARTBEAT_S * 1e3 + jitter_ms
    assert period['out_of_tolerance'] == 0
    # One toggle per compare interrupt; the first one opens the first period. Timer1
    # starts before the banner, so it toggles at least every period from the banner on.
    t_banner = next(t for t, text in run.output() if text == BANNER)
    assert period['count'] == stats['isr']['TIMER1_COMPA']['calls'] - 1
    assert period['count'] >= int((until - t_banner) / HEARTBEAT_S) - 1


def test_each_encoder_edge_is_one_interrupt_and_one_count(selftest_elf, tmp_path):
    # Lifted (the wheels turn freely, one does not move the others): FL with RL, then
    # FR with RR, so that no two wheels on one pin-change vector turn at once (FL and FR
    # share PCINT2). Then, if a call ends before the wheel's next pin change, every
    # change gets a call of its own.
    phases = ((0.2, (0, 2)), (1.7, (1, 3)))
    inputs = [(t + dt, 'M%d %d' % (m, pwm)) for t, motors in phases for m in motors
              for dt, pwm in ((0.0, 255), (0.5, 0))] + [(3.0, 'E')]
    run = run_scripted(tmp_path, until=3.1, elf=selftest_elf, faults=[(0.05, 'lift on')],
                       inputs=inputs)
    log = run.truth()
    # the phases do not overlap: FR still while FL turns, FL at rest before FR starts
    assert all(r['wheel_rate'][1] == 0 for r in log if r['t'] < phases[1][0])
    assert all(r['wheel_rate'][0] == 0 for r in log if r['t'] >= phases[1][0])
    stats = run.stats()
    edges = [e['edges'] for e in stats['encoders']]
    calls = {name: stats['isr'][name]['calls'] for name in ('PCINT2', 'PCINT0', 'PCINT1')}
    print('FIGURE encoder edges %s, pin-change calls %s, %.1f cycles/edge'
          % (edges, calls, stats['cycles_per_edge']))
    fastest = max(abs(rate) for r in log for rate in r['wheel_rate'])     # changes per s
    longest_call = max(stats['isr'][name]['cycles'] / calls[name] for name in calls)
    assert longest_call < CPU_HZ / fastest   # (no branch in these ISRs: every call alike)
    assert all(edges)                                      # every wheel turned
    assert calls == {'PCINT2': edges[0] + edges[1], 'PCINT0': edges[2], 'PCINT1': edges[3]}
    cycles = sum(stats['isr'][name]['cycles'] for name in calls)
    assert stats['cycles_per_edge'] == pytest.approx(cycles / sum(edges), abs=0.05)  # %.1f
    # the program's counts are the ideal decoder's of the same pins (truth 'ticks')
    counts = counts_of(run.output()[-1][1])
    assert [sign * c for sign, c in zip(SIGNS, counts)] == log[-1]['ticks']


# ---- pacing ------------------------------------------------------------------------

def test_a_stall_of_the_simulator_shows_in_its_truth_as_behind_s(selftest_elf, tmp_path):
    # In real time (--speed 1), the one test here on the wall clock: a host that
    # stops the simulator for 0.15 s (here SIGSTOP) puts it at least that far behind
    # its pace; caught up, that leaves no offset between the clocks, so the truth
    # line is where it shows (harness.bench.odometry judges stamps by it).
    stall_s = 0.15
    sim = SimulatedRobot(workdir=tmp_path, speed=1.0, elf=selftest_elf)
    sim.start()
    try:
        assert poll_until(lambda: sim.truth()['t'] > 0.5, 10.0)
        stopped_at = sim.truth()['t']
        os.kill(sim.process.pid, signal.SIGSTOP)
        time.sleep(stall_s)
        os.kill(sim.process.pid, signal.SIGCONT)
        assert poll_until(lambda: sim.truth()['t'] > stopped_at + 0.5, 10.0)
    finally:
        sim.stop()
    with open(sim.truth_path) as f:
        records = [json.loads(line) for line in f if line.endswith('\n')]
    after = [r['behind_s'] for r in records if r['t'] >= stopped_at]
    print('FIGURE SIGSTOP %.2f s: the most behind after it %.3f s' % (stall_s, max(after)))
    # Behind by the stall less what it was ahead when stopped (its 1 ms chunk) and the
    # signals' delivery: within the 5 ms to which test_odometry_truth judges stamps
    # by this field (WANDER_LIMIT_S), the resolution it needs.
    assert max(after) >= stall_s - 0.005

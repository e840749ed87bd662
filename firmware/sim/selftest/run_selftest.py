#!/usr/bin/env python3
"""Exercise mecbot-sim with the bare selftest.c program (no real firmware needed).

Usage: run_selftest.py SIM SELFTEST_ELF. Prints PASS/FAIL lines; exit 1 on a FAIL.
"""
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from sim_check import Sim, report, RESULTS  # noqa: E402

SIGNS = [1, -1, 1, -1]  # FL, FR, RL, RR: right wheels mirrored (config.h)


def counts(s):
    """Read the program's shaft counts."""
    s.ser.reset_input_buffer()
    s.send('E')
    out = s.read_until('\n', 1)
    line = [ln for ln in out.splitlines() if ln.startswith('E,')][0]
    return [int(v) for v in line.split(',')[1:]]


def main():
    """Run the checks."""
    sim, elf = sys.argv[1], sys.argv[2]
    ee = os.path.join(tempfile.mkdtemp(prefix='mecbot-selftest-'), 'ee.bin')
    s = Sim(sim, elf, speed=2, eeprom=ee).open()
    out = s.read_until('SELFTEST', 2) + s.read(0.2)
    report('st_banner', 'SELFTEST READY' in out, repr(out))
    s.send('hello')
    out = s.read_until('ECHO', 1) + s.read(0.1)
    report('st_echo', 'ECHO,hello' in out, repr(out))
    for w in range(4):
        for pwm in (255, -120):
            s.send('M%d %d' % (w, pwm))
            s.read(0.6)
            s.send('M%d 0' % w)
            s.read(0.6)
    s.read(2.0)  # 'M w 0' coasts (tau 400 ms): let the last wheel stop
    c = counts(s)
    t = s.truth()
    fw = [sig * v for sig, v in zip(SIGNS, c)]
    report('st_encoders', fw == t['ticks'] and all(v != 0 for v in c),
           'shaft %s -> wheel %s truth %s' % (c, fw, t['ticks']))
    s.control('i2c off')
    s.send('M0 100')
    out = s.read_until('\n', 1)
    s.control('i2c on')
    report('st_i2c_off', 'NACK' in out, repr(out))
    s.send('W17 42')
    s.read_until('OK', 1)
    st = s.stop()
    cp = st['control_period_ms']
    report('st_heartbeat', cp['count'] > 10 and abs(cp['mean'] - 20.0) < 0.01,
           'mean %.4f ms stddev %.4f ms' % (cp['mean'], cp['stddev']))
    report('st_isr', st['isr'].get('PCINT2', {}).get('calls', 0) > 0 and st['cycles_per_edge'] > 0,
           '%.1f cycles/edge, peak RAM %d' % (st['cycles_per_edge'], st['peak_ram_bytes']))
    s = Sim(sim, elf, speed=2, eeprom=ee).open()
    s.read_until('SELFTEST', 2)
    s.read(0.2)
    s.send('R17')
    out = s.read_until('\n', 1)
    s.stop()
    report('st_eeprom', 'R,42' in out, repr(out))
    sys.exit(0 if all(RESULTS) else 1)


if __name__ == '__main__':
    time.sleep(0)
    main()

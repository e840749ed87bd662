"""Tests for ros2_mecbot.clock_sync against fake ENC streams with known clocks and delays.

A fake firmware clock f (s) and host clock h = offset + (1 + drift) f; each
sample is read after a delay: a floor (d_min) plus a random excess, with
bursts of host load. The filter must map t_us to the host time of the
reading instant to within d_min plus the excess of the quickest recent
samples, whatever the mean delay.
"""

import random

import pytest

from ros2_mecbot import clock_sync as cs

US = 1e-6
WRAP = 2 ** 32
ENC_BYTES = 48  # a typical ENC line with its terminator: 4.2 ms at 115200 baud


class FakeLink:
    """A firmware clock, a host clock and a delay model; yields (t_us, read_at, true host)."""

    def __init__(self, offset=1000.0, drift=0.0, t0_us=0, d_min=0.0005, jitter=0.002,
                 burst_every=0, burst=0.3, seed=1):
        self.offset, self.drift = offset, drift
        self.t0_us = t0_us
        self.d_min, self.jitter = d_min, jitter
        self.burst_every, self.burst = burst_every, burst
        self.rng = random.Random(seed)
        self.n = 0

    def host_of(self, fw_s):
        return self.offset + (1.0 + self.drift) * fw_s

    def sample(self, fw_s):
        self.n += 1
        delay = self.d_min + self.rng.expovariate(1.0 / self.jitter)
        if self.burst_every and self.n % self.burst_every == 0:
            delay += self.burst * self.rng.random()
        true = self.host_of(fw_s)
        read_at = true + delay + cs.line_time_s(ENC_BYTES)
        t_us = (self.t0_us + round(fw_s / US)) % WRAP
        return t_us, read_at, true

    def stream(self, clock, start_s, seconds, period=0.05):
        """Feed samples every period; return [(mapped - true)] of each it accepted."""
        errors = []
        steps = int(round(seconds / period))
        for i in range(steps):
            t_us, read_at, true = self.sample(start_s + i * period)
            mapped = clock.observe(t_us, read_at, ENC_BYTES)
            if mapped is not None:
                errors.append(mapped - true)
        return errors


def test_line_time():
    assert cs.line_time_s(48) == pytest.approx(48 * 10 / 115200)
    assert cs.line_time_s(10, baud=9600) == pytest.approx(10 / 960)


def test_maps_to_read_instant_within_floor_not_mean_delay():
    clock = cs.FirmwareClock()
    link = FakeLink(d_min=0.0005, jitter=0.005)  # mean delay 5.5 ms, floor 0.5 ms
    errors = link.stream(clock, 0.0, 30.0)
    late = errors[200:]  # after 10 s
    # Not before the reading instant (delays are >= 0), but for the drift estimate:
    # from two half-window minima whose excess differs by ~0.2 ms over >= 10 s, an
    # error of ~2e-5, i.e. up to 0.2 ms over the 10 s it is extrapolated: 0.5 ms bound.
    assert min(late) >= -0.0005
    # ... and late only by the floor plus the excess of the quickest sample in a
    # 0.5 s bucket (10 samples of an exponential with mean 5 ms: mean 0.5 ms).
    assert max(late) < link.d_min + 0.003
    assert sum(late) / len(late) < link.d_min + 0.0015


def test_first_sample_is_usable_at_once():
    clock = cs.FirmwareClock()
    t_us, read_at, true = FakeLink().sample(12.0)
    mapped = clock.observe(t_us, read_at, ENC_BYTES)
    # The first stamp carries that sample's own delay, no more.
    assert true <= mapped <= read_at - cs.line_time_s(ENC_BYTES) + 1e-9
    assert clock.synchronised and clock.epochs == 1


@pytest.mark.parametrize('drift', [-0.005, 0.005, -0.1])
def test_tracks_drift(drift):
    # +-0.5 %: an Uno's ceramic resonator; -10 %: a simulator that cannot keep up.
    clock = cs.FirmwareClock()
    link = FakeLink(drift=drift, jitter=0.002)
    errors = link.stream(clock, 0.0, 60.0)
    assert clock.drift == pytest.approx(drift, abs=2e-4)
    late = errors[-400:]  # the last 20 s
    # Drift error 2e-4 over the 20 s window is 4 ms at worst; jitter floor as above.
    assert min(late) >= -0.004
    assert max(late) < link.d_min + 0.002 + 0.004


def test_load_bursts_do_not_move_the_stamps():
    # Every 7th line read up to 300 ms late (a loaded host): the mapping must not follow.
    clock = cs.FirmwareClock()
    link = FakeLink(burst_every=7, burst=0.3)
    errors = link.stream(clock, 0.0, 30.0)
    assert max(errors[100:]) < link.d_min + 0.003
    assert clock.steps == 0


def test_micros_wrap_is_continuous():
    clock = cs.FirmwareClock()
    start = WRAP - 2_000_000  # wraps 2 s into the stream
    link = FakeLink(t0_us=start)
    errors = link.stream(clock, 0.0, 6.0)
    assert clock.restarts == 0 and clock.epochs == 1
    assert max(abs(e) for e in errors[20:]) < link.d_min + 0.003
    # The unwrapped firmware clock goes on past 2^32 us.
    assert clock.firmware_s == pytest.approx(start * US + 6.0 - 0.05, abs=1e-6)


def test_quiet_link_longer_than_a_wrap_is_unwrapped_by_host_time():
    clock = cs.FirmwareClock()
    link = FakeLink(jitter=0.0005)
    link.stream(clock, 0.0, 3.0)
    gap = 80 * 60.0  # 80 min without a line: one wrap plus 8.4 min
    errors = link.stream(clock, 3.0 + gap, 3.0)
    assert clock.restarts == 0
    assert max(abs(e) for e in errors) < 0.003
    assert clock.firmware_s == pytest.approx(6.0 + gap - 0.05, abs=1e-6)


def test_restart_on_ready_starts_a_new_epoch_keeping_the_drift():
    clock = cs.FirmwareClock()
    link = FakeLink(drift=0.003)
    link.stream(clock, 0.0, 30.0)
    drift = clock.drift
    clock.restart()  # READY: micros() starts again near 0, 30 s later in host time
    assert clock.drift == drift and not clock.synchronised
    link.offset += 30.0 * (1 + link.drift)
    errors = link.stream(clock, 0.2, 5.0)
    assert clock.epochs == 2 and clock.restarts == 0
    assert clock.drift == pytest.approx(0.003, abs=2e-4)
    assert max(abs(e) for e in errors[10:]) < link.d_min + 0.003


def test_unannounced_reset_is_detected():
    clock = cs.FirmwareClock()
    link = FakeLink()
    link.stream(clock, 100.0, 5.0)         # micros() near 100 s
    link.offset += 105.0 - 0.3             # reset: micros() back to 0.3 s ...
    errors = link.stream(clock, 0.3, 3.0)  # ... READY lost
    # The first two lines after the reset wait for the third to confirm it.
    assert clock.restarts == 1 and clock.epochs == 2 and clock.outliers == 0
    assert len(errors) == 3.0 / 0.05 - 2
    assert max(abs(e) for e in errors[5:]) < link.d_min + 0.003


def test_firmware_clock_falling_behind_is_followed():
    # A simulator that stalled 0.4 s and then goes on at real speed: a step of the
    # firmware clock behind the host, seen only as every line being late.
    clock = cs.FirmwareClock()
    link = FakeLink()
    link.stream(clock, 0.0, 10.0)
    link.offset += 0.4
    errors = link.stream(clock, 10.0, 5.0)
    assert clock.steps == 1
    # Stamps are early by the step until step_confirm_s (1 s) has confirmed it.
    assert min(errors) > -0.4 - 0.001
    assert max(abs(e) for e in errors[int(1.2 / 0.05):]) < link.d_min + 0.003


def test_idle_rate_samples_suffice():
    # 1 Hz idle ENC only: one sample per bucket, so the envelope rests on single
    # draws of the delay (mean 2 ms here) and the drift from two of them >= 2 s apart
    # errs by up to ~2 x 2 ms / 2 s; extrapolated a few seconds that stays within 10 ms.
    clock = cs.FirmwareClock()
    link = FakeLink(jitter=0.002)
    errors = link.stream(clock, 0.0, 60.0, period=1.0)
    assert min(errors) >= -0.01
    assert max(errors[10:]) < link.d_min + 0.01


def test_to_host_near_newest_sample_and_errors():
    clock = cs.FirmwareClock()
    with pytest.raises(RuntimeError):
        clock.to_host(0)
    link = FakeLink(t0_us=WRAP - 10_000)
    link.stream(clock, 0.0, 2.0)
    # 20 ms before and after the newest sample, across the wrap boundary.
    newest = clock.firmware_s
    for dt in (-0.02, 0.02):
        raw = (link.t0_us + round((newest - link.t0_us * US + dt) / US)) % WRAP
        assert clock.to_host(raw) == pytest.approx(clock.fw_to_host(newest + dt))
    with pytest.raises(ValueError):
        cs.FirmwareClock(bucket_s=10.0, window_s=20.0)


def test_garbled_t_us_is_ignored_not_taken_for_a_reset():
    clock = cs.FirmwareClock()
    link = FakeLink()
    link.stream(clock, 0.0, 5.0)
    good_t, read_at, true = link.sample(5.0)
    # A digit lost on the wire: "t_us:5000000" read as "t_us:500000".
    assert clock.observe(good_t // 10, read_at, ENC_BYTES) is None
    errors = link.stream(clock, 5.05, 2.0)
    assert clock.outliers == 1 and clock.restarts == 0 and clock.epochs == 1
    assert len(errors) == 40 and max(abs(e) for e in errors) < link.d_min + 0.003


def test_two_garbled_lines_in_step_are_no_reset():
    # Digits dropped at the same place in two lines in a row: both a tenth of the true
    # t_us, 5 ms apart, as a clock after a reset would be. Still no reset: it takes three.
    clock = cs.FirmwareClock()
    link = FakeLink()
    link.stream(clock, 0.0, 5.0)
    for fw_s in (5.0, 5.05):
        t_us, read_at, _ = link.sample(fw_s)
        assert clock.observe(t_us // 10, read_at, ENC_BYTES) is None
    link.stream(clock, 5.1, 1.0)
    assert clock.restarts == 0 and clock.outliers == 2 and clock.epochs == 1


def test_garbled_t_us_ahead_is_dropped_by_the_next_line():
    # A flipped digit puts one t_us 300 ms ahead (within what a late read allows): it is
    # mapped no later than it arrived, never enters the envelope, and the next line,
    # which follows the one before it, drops it. No restart, no step.
    clock = cs.FirmwareClock()
    link = FakeLink()
    link.stream(clock, 0.0, 5.0)
    t_us, read_at, _ = link.sample(5.0)
    stamp = clock.observe(t_us + 300_000, read_at, ENC_BYTES)
    assert stamp <= read_at - cs.line_time_s(ENC_BYTES)
    errors = link.stream(clock, 5.05, 3.0)
    assert clock.outliers == 1 and clock.restarts == 0 and clock.steps == 0
    assert len(errors) == 60 and max(abs(e) for e in errors) < link.d_min + 0.003


# Fresh epochs seen on the simulated robot (a rig 2-3 s after connecting, a busy test
# process): (firmware s, read this much late) of the boot's ENC and the 1 Hz idle ones.
LATE_FIRST_LINES = {
    # Both idle lines late, then the drive: halves of the window's buckets made those two
    # the older half (-1.2 %: stamps 25 ms early within 2 s).
    'two late idle lines': [(0.022, 0.035), (1.022, 0.026)],
    # Two late, one prompt: halves of the window's samples, four of them, still made the
    # two late ones the older half (-2.8 %).
    'two late then one prompt': [(0.022, 0.060), (1.122, 0.083), (2.122, 0.0)],
}


@pytest.mark.parametrize('history', sorted(LATE_FIRST_LINES))
def test_late_first_lines_do_not_tilt_the_clock(history):
    # Then the drive's 20 Hz ENCs, read promptly. A drift fitted to a few early lines
    # tilted the envelope; stamps once the drive began must stay within 0.5 ms early
    # and 3 ms late (as in the tests above). The drive is read a little later than a
    # prompt idle line (a busier reader): 1 ms in its first second, 0.3 ms after, so the
    # quickest of the newer lines is a prompt idle one, or lies over 2 s after the idle
    # ones.
    clock = cs.FirmwareClock()
    link = FakeLink(jitter=0.0001)

    def feed(fw_s, extra=0.0):
        t_us, read_at, true = link.sample(fw_s)
        return clock.observe(t_us, read_at + extra, ENC_BYTES) - true
    for fw_s, late in LATE_FIRST_LINES[history]:
        feed(fw_s, extra=late)
    start = LATE_FIRST_LINES[history][-1][0] + 1.0
    errors = [feed(fw, extra=0.001 if fw < start + 1.1 else 0.0003)
              for fw in (start + 0.05 * i for i in range(100))]  # 5 s of driving
    assert min(errors) >= -0.0005, 'stamps %.1f ms early' % (-min(errors) * 1e3)
    assert max(errors) < link.d_min + 0.003
    assert abs(clock.drift) < 1e-3

"""Map the firmware's ``micros()`` (ENC ``t_us``) to the host's monotonic clock (no ROS).

What is measured
----------------
Every ENC line carries ``t_us``: the firmware's microsecond clock when the
counts were read (uint32, wraps every 2^32 us = 71.6 min, restarts at 0 on
every firmware reset). The host knows when it *read* the line. For sample i

    offset_i = read_i - line_time_i - f_i = true_offset(f_i) + delay_i

where f_i is t_us unwrapped to seconds, line_time_i the time the line itself
takes on the wire (bytes x 10 bits / baud: it cannot be read before its last
byte arrived) and delay_i >= d_min >= 0 everything else (formatting, the
firmware's TX ring, USB or pty, the reader thread waking up). Delays are
never negative, so the best estimate of the offset is the *lower envelope*
of the samples, not their mean: the mean would carry the average delay and
every burst of host load.

The estimator
-------------
* **Unwrapping.** The forward difference ``(t_us - last) mod 2^32`` plus as
  many whole wraps as the host's elapsed time says fits, so a long quiet
  stretch (reconnect) is unwrapped by the host clock. A step the host clock
  cannot explain (the firmware clock ran more than ``restart_tolerance_s``
  ahead of the host) is a garbled line or an unannounced restart (a reset
  whose ``READY`` was lost): the line is ignored (``outliers``); when three
  lines in a row are behind the clock and follow each other as a clock would,
  the filter starts a new epoch at the third and counts it in ``restarts``.
  A t_us garbled *ahead* by less than that passes; so a sample enters the
  envelope only once the next line follows it, and a next line that follows
  the one before drops it (``outliers``). A stamp is never later than the
  line's arrival.
* **Lower envelope with drift.** Samples are kept as the minimum offset per
  ``bucket_s`` of firmware time over the last ``window_s``. The drift rate
  (firmware clock against host clock: a ceramic resonator is off by up to
  0.5 %, a loaded simulator runs slower than real time) is the slope between
  the lowest point of the older and of the newer half of the window's samples
  (halves by count, each of 8 samples at least, so that neither rests on a
  fresh epoch's first idle lines; lowest after removing the current drift
  estimate, so it converges). The
  offset is the lowest line of that slope under every kept sample, so no
  sample ever maps to a time after it was read.
* **Steps.** If every sample of the last ``step_confirm_s`` (at least three)
  lies more than ``step_threshold_s`` above the envelope, the firmware clock
  has fallen behind for good (a simulator that stalled and re-anchored; a host clock
  step is impossible, the host side is monotonic): older buckets are dropped.
  Host load alone does not do that: one quiet moment in ``step_confirm_s``
  keeps the envelope.
* **Restarts.** :meth:`restart` (``READY``) starts a new epoch: t_us begins
  again near 0. The drift rate is kept (same crystal); the offset is learnt
  again from the next sample on, so the first stamps after a reset carry that
  sample's delay until a quicker one arrives.

Error of the mapping
--------------------
``to_host`` gives the host time at which the counts were read, late by d_min
(not observable from one-way samples: sub-millisecond for USB full speed and
for the simulator's pty) plus the envelope error: how far the lowest kept
sample lies above d_min (on an idle host well under a millisecond, 20 samples
a second) plus drift error times the age of that sample (200 ppm x 10 s =
2 ms at worst). msg_docs/odometry.md gives the figures measured on the
simulated robot.
"""

from __future__ import annotations

import collections
import dataclasses

UINT32_MOD = 2 ** 32
US = 1e-6
BITS_PER_BYTE_8N1 = 10


@dataclasses.dataclass
class _Bucket:
    index: int       # floor(firmware seconds / bucket_s)
    fw_s: float      # firmware seconds of the lowest sample in it
    offset_s: float  # its offset (read - line time - firmware time)
    count: int = 1   # samples that fell in it


def line_time_s(line_bytes: int, baud: int = 115200) -> float:
    """Return how long a line of line_bytes bytes (terminator included) takes on the wire."""
    return line_bytes * BITS_PER_BYTE_8N1 / float(baud)


class FirmwareClock:
    """Lower-envelope offset filter from firmware ``t_us`` to host monotonic seconds.

    Feed every ENC through :meth:`observe`; call :meth:`restart` on READY.
    """

    STEP_CONFIRM_SAMPLES = 3  # and step_confirm_s: one late line never moves the envelope
    # Samples each half of the window needs before a drift is fitted between their minima:
    # the minimum of a few lines is no floor when a busy host read them late (a fresh
    # epoch: 35-83 ms). Eight: 8 s of 1 Hz idle lines, 0.4 s of driving.
    RATE_HALF_SAMPLES = 8
    RESTART_CONFIRM_LINES = 3  # lines behind the clock, in step, that make a restart

    def __init__(self, window_s: float = 20.0, bucket_s: float = 0.5,
                 max_drift: float = 0.2, min_rate_span_s: float = 2.0,
                 step_threshold_s: float = 0.03, step_confirm_s: float = 1.0,
                 restart_tolerance_s: float = 1.0, baud: int = 115200):
        """Create a filter with no epoch yet (the first sample starts one).

        max_drift bounds the drift rate (0.2 = the firmware clock may run 20 %
        slow or fast against the host: far beyond a resonator, but a
        simulator under load runs that much slower than real time).
        """
        if not 0 < bucket_s <= window_s / 4:
            raise ValueError('need 0 < bucket_s <= window_s / 4')
        if not 0 <= max_drift < 1:
            raise ValueError('need 0 <= max_drift < 1')
        self.window_s = window_s
        self.bucket_s = bucket_s
        self.max_drift = max_drift
        self.min_rate_span_s = min_rate_span_s
        self.step_threshold_s = step_threshold_s
        self.step_confirm_s = step_confirm_s
        self.restart_tolerance_s = restart_tolerance_s
        self.baud = baud
        self.drift = 0.0       # d(offset)/d(firmware time): host rate / firmware rate - 1
        self.restarts = 0      # unannounced restarts detected
        self.epochs = 0        # epochs started (first sample, READY, unannounced restarts)
        self.steps = 0         # accepted steps of the firmware clock behind the host
        self.samples = 0
        self.outliers = 0      # lines whose t_us no clock explains (garbled), ignored
        self._candidates = []   # lines in a row behind the clock (a restart if enough)
        self._unconfirmed = None  # the newest sample: (fw s, offset, state before it)
        self._buckets: collections.deque[_Bucket] = collections.deque()
        self._raw: int | None = None
        self._fw_us = 0        # unwrapped firmware microseconds in this epoch
        self._last_read: float | None = None
        self._above_since: float | None = None  # firmware s since samples lie above
        self._late_samples = 0
        self._anchor_fw = self._anchor_offset = 0.0

    # ---- epochs -----------------------------------------------------------------

    def restart(self) -> None:
        """Start a new epoch (READY: the firmware clock restarted near 0)."""
        self._buckets.clear()
        self._raw = None
        self._last_read = None
        self._candidates = []
        self._unconfirmed = None
        self._above_since, self._late_samples = None, 0

    @property
    def synchronised(self) -> bool:
        """Return True once the current epoch has at least one sample."""
        return bool(self._buckets) or self._unconfirmed is not None

    # ---- samples -----------------------------------------------------------------

    def observe(self, t_us: int, read_at: float, line_bytes: int = 0) -> float | None:
        """Take one sample (t_us read at host time read_at); return its host time.

        line_bytes is the line's length including its terminator. Returns None
        for a line whose t_us no clock explains (see ``outliers``): use nothing
        of that line. A sample enters the envelope only once the next line
        follows it, so one garbled t_us never moves the mapping.
        """
        t_us = int(t_us) % UINT32_MOD
        self.samples += 1
        arrived = read_at - line_time_s(line_bytes, self.baud)  # its last byte came then
        before = None
        if self._raw is not None:
            step = self._step(t_us, read_at)
            if step is None and self._roll_back_if_last_was_garbled(t_us, read_at):
                step = self._step(t_us, read_at)
            if step is None:
                if not self._restart_follows(t_us, read_at):
                    self.outliers += 1
                    return None
                self.restarts += 1  # three lines agree: micros() restarted near 0
                self.restart()
            else:
                before = (self._raw, self._last_read, self._fw_us)
                self._fw_us += step
        self._candidates = []
        if self._raw is None:
            self.epochs += 1
            self._fw_us = t_us  # the new epoch's clock starts where micros() is
        self._raw, self._last_read = t_us, read_at
        self._commit_unconfirmed()  # this line follows it: it was no garbled one
        fw_s = self._fw_us * US
        self._unconfirmed = (fw_s, arrived - fw_s, before)
        # Never after the line arrived: no sample is read before it is taken.
        return min(self.fw_to_host(fw_s), arrived)

    def _commit_unconfirmed(self) -> None:
        if self._unconfirmed is None:
            return
        fw_s, offset, _ = self._unconfirmed
        self._unconfirmed = None
        if self._buckets:
            self._check_step(fw_s, offset)
        self._add(fw_s, offset)
        self._fit()

    def _roll_back_if_last_was_garbled(self, t_us: int, read_at: float) -> bool:
        """Return True (state restored) when this line follows the one before the last.

        Then the last line's t_us was garbled ahead: it is dropped unused.
        """
        if self._unconfirmed is None or self._unconfirmed[2] is None:
            return False
        raw, last_read, fw_us = self._unconfirmed[2]
        step = (t_us - raw) % UINT32_MOD
        host_us = max(0.0, read_at - last_read) / US
        if step > host_us + self.restart_tolerance_s / US + self.max_drift * host_us:
            return False
        self._raw, self._last_read, self._fw_us = raw, last_read, fw_us
        self._unconfirmed = None
        self.outliers += 1
        return True

    def _step(self, t_us: int, read_at: float) -> int | None:
        """Return the microseconds from the last sample to t_us, or None if no clock does that."""
        step = (t_us - self._raw) % UINT32_MOD
        host_us = max(0.0, read_at - self._last_read) / US
        # Whole wraps the host's elapsed time allows (a link quiet for > 71 min).
        step += max(0, round((host_us - step) / UINT32_MOD)) * UINT32_MOD
        # The firmware clock cannot run ahead of the host by more than a late read. A
        # garbled digit can make it; so does a reset (micros() back near 0 looks like a
        # step of nearly 2^32).
        if step > host_us + self.restart_tolerance_s / US + self.max_drift * host_us:
            return None
        return step

    def _restart_follows(self, t_us: int, read_at: float) -> bool:
        """Return True when this line, behind the last accepted one, confirms a restart.

        A reset puts micros() back near 0; a garbled digit also makes a t_us
        smaller. Only RESTART_CONFIRM_LINES such lines in a row, each following
        the one before as a clock would, are a restart.
        """
        backwards = (self._raw - t_us) % UINT32_MOD < UINT32_MOD // 2
        if not backwards:
            self._candidates = []
            return False
        if self._candidates:
            last_t, last_read = self._candidates[-1]
            step = (t_us - last_t) % UINT32_MOD
            host_us = max(0.0, read_at - last_read) / US
            if step > host_us + self.restart_tolerance_s / US + self.max_drift * host_us:
                self._candidates = []
        self._candidates.append((t_us, read_at))
        if len(self._candidates) < self.RESTART_CONFIRM_LINES:
            return False
        self.outliers -= len(self._candidates) - 1  # they were the reset's lines
        return True

    def _check_step(self, fw_s: float, offset: float) -> None:
        excess = offset - self._envelope(fw_s)
        if excess <= self.step_threshold_s:
            self._above_since, self._late_samples = None, 0
            return
        if self._above_since is None:
            self._above_since = fw_s
        self._late_samples += 1
        if (fw_s - self._above_since >= self.step_confirm_s
                and self._late_samples >= self.STEP_CONFIRM_SAMPLES):
            # Every sample for step_confirm_s was late: the firmware clock fell behind.
            keep_from = self._above_since
            while self._buckets and self._buckets[0].fw_s < keep_from:
                self._buckets.popleft()
            self._above_since, self._late_samples = None, 0
            self.steps += 1

    def _add(self, fw_s: float, offset: float) -> None:
        index = int(fw_s // self.bucket_s)
        if self._buckets and self._buckets[-1].index == index:
            last = self._buckets[-1]
            # Lowest after removing the drift, or a fast drift would always pick
            # the bucket's last sample instead of its quickest.
            if offset - self.drift * fw_s < last.offset_s - self.drift * last.fw_s:
                last.fw_s, last.offset_s = fw_s, offset
            last.count += 1
        else:
            self._buckets.append(_Bucket(index, fw_s, offset))
        while self._buckets and self._buckets[0].fw_s < fw_s - self.window_s:
            self._buckets.popleft()

    def _fit(self) -> None:
        buckets = self._buckets
        if len(buckets) >= 4 and buckets[-1].fw_s - buckets[0].fw_s >= self.min_rate_span_s:
            slope = self._floor_slope()
            if slope is not None:
                self.drift = max(-self.max_drift, min(self.max_drift, slope))
        # The line of that slope under every kept sample, anchored at the newest one.
        self._anchor_fw = buckets[-1].fw_s
        self._anchor_offset = min(b.offset_s - self.drift * (b.fw_s - self._anchor_fw)
                                  for b in buckets)

    def _floor_slope(self) -> float | None:
        """Return the slope between the lowest sample of the older and of the newer half.

        Halves by samples, not by time, each of RATE_HALF_SAMPLES at least, so neither
        minimum rests on one or two lines. (Halves of the buckets let a fresh epoch's
        first idle lines be the older half: two lines read 26-83 ms late tilted the line
        by 1-3 % in 2 s.) None: too few samples, or the two minima lie under
        min_rate_span_s apart.
        """
        items = list(self._buckets)
        samples = sum(b.count for b in items)
        if samples < 2 * self.RATE_HALF_SAMPLES:
            return None
        half, seen, split = samples / 2.0, 0, 1
        for split, b in enumerate(items[:-1], start=1):
            seen += b.count
            if seen >= half:
                break
        detrended = lambda b: b.offset_s - self.drift * b.fw_s  # noqa: E731
        old = min(items[:split], key=detrended)
        new = min(items[split:], key=detrended)
        if new.fw_s - old.fw_s < self.min_rate_span_s:
            return None
        return (new.offset_s - old.offset_s) / (new.fw_s - old.fw_s)

    def _envelope(self, fw_s: float) -> float:
        return self._anchor_offset + self.drift * (fw_s - self._anchor_fw)

    # ---- mapping ---------------------------------------------------------------------

    @property
    def firmware_s(self) -> float:
        """Return the unwrapped firmware time of the newest sample, seconds."""
        return self._fw_us * US

    def fw_to_host(self, fw_s: float) -> float:
        """Return the host time of unwrapped firmware seconds fw_s (needs a sample)."""
        offsets = [self._envelope(fw_s)] if self._buckets else []
        if self._unconfirmed is not None:  # the newest line, if it was quicker
            u_fw, u_offset, _ = self._unconfirmed
            offsets.append(u_offset + self.drift * (fw_s - u_fw))
        if not offsets:
            raise RuntimeError('no sample in this epoch yet')
        return fw_s + min(offsets)

    def to_host(self, t_us: int) -> float:
        """Return the host time of a raw t_us near the newest sample (within half a wrap)."""
        if self._raw is None:
            raise RuntimeError('no sample in this epoch yet')
        step = (int(t_us) - self._raw) % UINT32_MOD
        if step >= UINT32_MOD // 2:
            step -= UINT32_MOD
        return self.fw_to_host((self._fw_us + step) * US)

    def current_offset(self) -> float:
        """Return host - firmware seconds at the newest sample (for diagnostics)."""
        return self.fw_to_host(self.firmware_s) - self.firmware_s

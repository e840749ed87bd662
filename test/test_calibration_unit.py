"""The calibration run followed line by line (no ROS, no simulator): phases, values, progress.

The lines are the firmware's (msg_docs/protocol.md 10), at the times of its
timeline on a fake clock.
"""

from ros2_mecbot import calibration
from ros2_mecbot import protocol as proto


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


# (seconds after CALIB,start, line) as the compiled timings print them (dead zones ~40).
TIMELINE = [
    (0.0, 'CALIB,start,phase:deadzone'),
    (1.6, 'CALIB,dz,FL:38'), (3.8, 'CALIB,dz,RL:35'), (6.0, 'CALIB,dz,RR:39'),
    (8.2, 'CALIB,dz,FR:40'), (8.7, 'CALIB,phase:forward'),
    (12.7, 'CALIB,fwd,1/3,FL:120,RL:121,RR:119,FR:122'),
    (17.7, 'CALIB,fwd,2/3,FL:121,RL:121,RR:120,FR:122'),
    (22.7, 'CALIB,fwd,3/3,FL:120,RL:121,RR:120,FR:121'),
    (22.7, 'CALIB,fwd,done,FL:155,RL:153,RR:157,FR:159'), (22.74, 'CALIB,phase:reverse'),
    (27.7, 'CALIB,rev,1/3,FL:119,RL:120,RR:119,FR:121'),
    (32.7, 'CALIB,rev,2/3,FL:119,RL:120,RR:119,FR:121'),
    (37.7, 'CALIB,rev,3/3,FL:119,RL:120,RR:119,FR:121'),
    (37.7, 'CALIB,rev,done,FL:154,RL:152,RR:156,FR:158'), (37.8, 'CALIB,saved'),
]


def run_timeline(until=None):
    clock = Clock()
    run = calibration.CalibrationRun(clock=clock)
    seen = []
    over = False
    for t, line in TIMELINE:
        if until is not None and t > until:
            break
        while clock.t + 0.25 < t:  # feedback every 0.25 s in between
            clock.t += 0.25
            seen.append((clock.t, run.phase, run.progress()))
        clock.t = t
        over = run.on_event(proto.parse_line(line))
        seen.append((t, run.phase, run.progress()))
    return run, seen, over


def test_a_whole_run_walks_the_phases_and_keeps_the_values_in_wheel_order():
    run, seen, over = run_timeline()
    assert over and isinstance(run.ended_by, proto.CalibSaved)
    phases = [p for i, (_, p, _) in enumerate(seen) if i == 0 or p != seen[i - 1][1]]
    assert phases == ['dead zone', 'forward', 'reverse', 'checking']
    values = run.values()
    assert list(values.dead_zone) == [38, 40, 35, 39]        # FL FR RL RR, not CALIB's order
    assert list(values.forward_rate) == [155, 159, 153, 157]
    assert list(values.reverse_rate) == [154, 158, 152, 156]
    assert run.session == 3 and run.session_rate == (119, 121, 120, 119)


def test_progress_never_goes_back_and_follows_the_timeline():
    _, seen, _ = run_timeline()
    progress = [p for _, _, p in seen]
    assert all(b >= a for a, b in zip(progress, progress[1:]))
    assert progress[0] == 0.0 and progress[-1] == 1.0
    for t, _, p in seen[:-1]:  # within 10 % of the time elapsed, before the end
        assert abs(p - t / calibration.TOTAL_S) < 0.1, (t, p)


def test_progress_waits_below_a_line_that_is_late():
    run, _, _ = run_timeline(until=9.0)  # the forward phase has begun
    clock = run._clock
    clock.t = 40.0  # the first session's line never comes
    assert run.progress() < (calibration.DEAD_ZONE_S + calibration.SESSION_S) / \
        calibration.TOTAL_S


def test_abort_refusal_and_stall_end_the_run():
    for lines, kind in ((['CALIB,start,phase:deadzone', 'CALIB,aborted'], proto.CalibAborted),
                        (['CALIB,start,phase:deadzone', 'CALIB,failed,RR,dz:128',
                          'ERROR: Calibration failed'], proto.FirmwareError),
                        (['BUSY'], proto.Busy), (['READY'], proto.Ready)):
        run = calibration.CalibrationRun()
        ends = [run.on_event(proto.parse_line(line)) for line in lines]
        assert ends[-1] and not any(ends[:-1]) and isinstance(run.ended_by, kind), lines
    run = calibration.CalibrationRun()
    run.on_event(proto.parse_line('CALIB,start,phase:deadzone'))
    assert not run.on_event(proto.parse_line('BUSY'))  # not CALIB's answer once it runs
    assert not run.on_event(proto.parse_line('ERROR: Unknown'))


def enc(fl, t_us, others=0):
    return proto.Enc(fl=fl, fr=others, rl=others, rr=others, t_us=t_us)


def test_rest_is_judged_on_counts_read_after_the_stop_and_the_settle_time():
    clock = Clock()
    rest = calibration.RestAfterStop(settle_s=0.3, clock=clock)
    # Idle counts from before the stop, twice the same: that rest predates the STOP.
    assert not rest(enc(0, 1000000))
    assert not rest(enc(0, 2000000))
    assert not rest(proto.Done(), stop_reply=True)  # the STOP's DONE, at t = 0
    # The wheel spun up under the VEL the STOP cut short, and brakes.
    for i, fl in enumerate((40, 70, 85, 90)):
        clock.t = 0.05 * (i + 1)
        assert not rest(enc(fl, 2050000 + 50000 * i))
    clock.t = 0.25
    assert not rest(enc(90, 2250000)), 'at rest, but only 0.25 s after the DONE'
    clock.t = 1.25
    assert rest(enc(90, 3250000))  # the 1 Hz ENC: same counts, settle time past


def test_rest_needs_the_stops_done_and_a_motion_after_a_rest_tick_starts_over():
    clock = Clock()
    rest = calibration.RestAfterStop(settle_s=0.3, clock=clock)
    assert not rest(proto.Done())  # a DONE that is not the STOP's (a move's) counts not
    clock.t = 1.0
    assert not rest(enc(5, 1))
    assert not rest(enc(5, 2)), 'no STOP reply seen yet'
    assert not rest(proto.Done(), stop_reply=True)
    clock.t = 1.4
    assert not rest(enc(6, 3)), 'a count changed: still turning'
    clock.t = 1.45
    assert rest(enc(6, 4))

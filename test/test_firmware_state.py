"""The firmware-state tracker and the reply futures, on a fake clock (no simulator, no ROS).

Event sequences are the firmware's documented replies (msg_docs/protocol.md,
msg_docs/states.md).
"""

import threading

import pytest

from ros2_mecbot import protocol as proto
from ros2_mecbot.firmware_state import (ACK_EXPIRY_S, command_kind, FirmwareState,
                                        FirmwareTracker, ReplyWaiters)


class FakeClock:
    def __init__(self, t=50.0):
        self.t = t

    def __call__(self):
        return self.t


@pytest.fixture
def tracker():
    clock = FakeClock()
    return FirmwareTracker(clock=clock, watchdog_recent_s=30.0), clock


def feed(tracker, clock, *events, driving=False, dt=0.001):
    results = []
    for event in events:
        clock.t += dt
        results.append(tracker.on_event(event, clock.t, driving))
    return results


def test_states_follow_replies(tracker):
    tr, clock = tracker
    assert tr.state is FirmwareState.UNKNOWN
    feed(tr, clock, proto.Ready())
    assert tr.state is FirmwareState.IDLE and tr.state == 'idle'
    feed(tr, clock, proto.Ok(), driving=True)
    assert tr.state is FirmwareState.VELOCITY
    feed(tr, clock, proto.Done())
    assert tr.state is FirmwareState.IDLE
    feed(tr, clock, proto.EncReset(), proto.MoveAck('FWD', 100, 1000), proto.Ok())
    assert tr.state is FirmwareState.MOVING
    feed(tr, clock, proto.Done(), proto.EncReset(), proto.TmotorAck('FL', 150))
    assert tr.state is FirmwareState.TESTING
    feed(tr, clock, proto.Done(), proto.CalibStart(), proto.CalibDeadZone('FL', 30))
    assert tr.state is FirmwareState.CALIBRATING
    feed(tr, clock, proto.Ok())  # an OK during calibration does not leave it
    assert tr.state is FirmwareState.CALIBRATING
    feed(tr, clock, proto.FirmwareError('I2C fault', 'I2C fault'))
    assert tr.state is FirmwareState.ERROR and tr.last_error == 'I2C fault'
    tr.link_lost()
    assert tr.state is FirmwareState.UNKNOWN
    assert str(FirmwareState.MOVING) == 'moving'


def test_counters_and_recent_watchdog_trips(tracker):
    tr, clock = tracker
    feed(tr, clock, proto.Ready(), proto.Busy(), proto.FirmwareError('Unknown', 'Unknown'))
    assert tr.state is FirmwareState.IDLE  # ERROR: Unknown does not latch
    feed(tr, clock, proto.FirmwareError('Watchdog', 'Watchdog'))
    assert tr.counters['watchdog_trips'] == 1 and tr.counters['firmware_errors'] == 1
    assert tr.counters['busy'] == 1 and tr.counters['firmware_resets'] == 1
    assert tr.recent_watchdog_trips() == 1
    clock.t += 29.0
    assert tr.recent_watchdog_trips() == 1
    clock.t += 2.0
    assert tr.recent_watchdog_trips() == 0  # no longer recent
    assert tr.counters['watchdog_trips'] == 1  # but still counted


def test_stop_reply_is_the_done_read_after_the_stop(tracker):
    tr, clock = tracker
    feed(tr, clock, proto.Ready())
    clock.t += 0.01
    tr.command_written(proto.stop(), clock.t)
    assert feed(tr, clock, proto.Done()) == [True]
    assert feed(tr, clock, proto.Done()) == [False]  # answered already
    assert tr.counters['stop_replies'] == 1


def test_done_read_before_the_stop_was_written_is_not_its_answer(tracker):
    tr, clock = tracker
    feed(tr, clock, proto.Ready())
    tr.command_written(proto.stop(), clock.t + 0.005)
    assert feed(tr, clock, proto.Done(), dt=0.001) == [False]  # read at +1 ms: in flight
    assert feed(tr, clock, proto.Done(), dt=0.01) == [True]


def test_preempted_moves_done_in_flight_is_not_the_stops_answer(tracker):
    tr, clock = tracker
    feed(tr, clock, proto.Ready(), proto.Ok())            # move A running
    tr.command_written(proto.move('FWD', 100, 5000), clock.t)   # move B preempts A
    clock.t += 0.001
    tr.command_written(proto.stop(), clock.t)             # and the operator stops at once
    # The firmware's replies in order: DONE (A preempted), B's start, then STOP's DONE.
    results = feed(tr, clock, proto.Done(), proto.EncReset(),
                   proto.MoveAck('FWD', 100, 5000), proto.Ok(), proto.Done())
    assert results == [False, False, False, False, True]


def test_lost_acknowledgement_expires(tracker):
    tr, clock = tracker
    feed(tr, clock, proto.Ready())
    tr.command_written(proto.move('FWD', 100, 5000), clock.t)  # its OK is lost on the wire
    clock.t += 0.001
    tr.command_written(proto.stop(), clock.t)
    assert feed(tr, clock, proto.Done(), dt=ACK_EXPIRY_S + 0.05) == [True]


def test_first_vel_owes_one_ok_however_many_vels(tracker):
    tr, clock = tracker
    feed(tr, clock, proto.Ready())
    for _ in range(3):  # VELs written before the OK of the first arrives
        tr.command_written(proto.vel(100, 0, 0), clock.t)
    feed(tr, clock, proto.Ok(), driving=True)
    tr.command_written(proto.stop(), clock.t + 0.0005)
    assert feed(tr, clock, proto.Done()) == [True]


def test_command_kinds():
    assert command_kind(proto.stop()) == 'stop'
    assert command_kind(proto.vel(1, 2, 3)) == 'vel'
    assert command_kind(proto.move('DIAGFL', 100, 10)) == 'move'
    assert command_kind(proto.tmotor('FL', 10)) == 'tmotor'
    assert command_kind(proto.tenc()) == 'tenc'
    assert command_kind(proto.calib()) == 'calib'
    assert command_kind(proto.read()) is None


def test_reply_waiters_match_time_out_and_give_up():
    waiters = ReplyWaiters()
    done = waiters.expect_stop_reply()
    enc = waiters.expect(lambda e, _stop: isinstance(e, proto.EncReset))
    slow = waiters.expect(lambda e, _stop: False, timeout=0.05)
    waiters.offer(proto.Done(), stop_reply=False)
    assert not done.done()
    waiters.offer(proto.EncReset())
    assert enc.result(0) == proto.EncReset()
    waiters.offer(proto.Done(), stop_reply=True)
    assert done.result(0) == proto.Done()
    assert slow.result(2.0) is None  # timed out
    lost = waiters.expect(lambda e, _stop: True)
    waiters.give_up_all()
    assert lost.result(0) is None
    assert len(waiters) == 0


def test_reply_waiters_are_thread_safe():
    waiters = ReplyWaiters()
    futures = []

    def register():
        for _ in range(200):
            futures.append(waiters.expect(lambda e, _stop: isinstance(e, proto.Ok)))

    threads = [threading.Thread(target=register) for _ in range(4)]
    for thread in threads:
        thread.start()
    for _ in range(50):
        waiters.offer(proto.Ok())
    for thread in threads:
        thread.join()
    waiters.offer(proto.Ok())
    assert all(f.result(0) == proto.Ok() for f in futures)


def test_motion_is_owed_from_the_write_to_the_acknowledgement(tracker):
    # The driver holds no pose meanwhile (driver_node._fill_odometry): the firmware may
    # already drive while its reply waits unread.
    tr, clock = tracker
    feed(tr, clock, proto.Ready())
    tr.command_written(proto.stop(), clock.t)
    assert not tr.motion_owed()  # STOP moves nothing
    for command, reply in ((proto.vel(100, 0, 0), proto.Ok()),
                           (proto.move('FWD', 100, 5000), proto.Ok()),
                           (proto.tmotor('FL', 120), proto.TmotorAck('FL', 120)),
                           (proto.calib(), proto.CalibStart())):
        tr.command_written(command, clock.t)
        assert tr.motion_owed(), command
        feed(tr, clock, reply, driving=command.startswith(b'VEL'))
        assert not tr.motion_owed(), command
        feed(tr, clock, proto.Done())
    tr.command_written(proto.vel(100, 0, 0), clock.t)  # its OK lost on the wire
    assert tr.motion_owed(clock.t + ACK_EXPIRY_S - 0.01)
    assert not tr.motion_owed(clock.t + ACK_EXPIRY_S + 0.01)

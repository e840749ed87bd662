"""Tests for ros2_mecbot.link over a pseudo-terminal with a scripted fake peer.

The peer here only exercises the link's mechanics (handshake, reconnect,
coalescing, callback isolation); the real firmware is tested in the simulator.
"""

import threading
import time

import pytest

from harness.pty_peer import PtyPeer
from harness.waiting import poll_until
from ros2_mecbot import protocol as p
from ros2_mecbot.link import SerialLink


def wait_for(predicate, timeout=5.0):
    return poll_until(predicate, timeout)


@pytest.fixture
def port_path(tmp_path):
    return str(tmp_path / 'ttyMECBOT')


class Recorder:
    def __init__(self):
        self.events = []
        self.states = []

    def on_event(self, event):
        self.events.append(event)

    def on_state(self, state):
        self.states.append(state)


def make_link(path, rec, **kwargs):
    kwargs.setdefault('reconnect_interval', 0.1)
    kwargs.setdefault('handshake_timeout', 0.3)
    return SerialLink(path, on_event=rec.on_event, on_state=rec.on_state, **kwargs)


def test_handshake_and_events(port_path):
    peer = PtyPeer(port_path)
    rec = Recorder()
    link = make_link(port_path, rec)
    try:
        assert not link.send(p.stop())  # not started: disconnected
        link.start()
        assert wait_for(lambda: link.state == 'connected')
        assert peer.received[0] == 'STOP'
        assert rec.states == ['connected']
        peer.write('ENC,FL:1,FR:2,RL:3,RR:4,t_us:5', 'garbage!', 'ODOM,1,2,3')
        peer.write_raw(b'OK\r')
        assert wait_for(lambda: len(rec.events) >= 5)
        assert rec.events[0] == p.Done()
        assert rec.events[1:] == [p.Enc(1, 2, 3, 4, 5), p.Unrecognised('garbage!'),
                                  p.Odom(1, 2, 3), p.Ok()]
        assert link.send(p.vel(100, 0, 0))
        assert wait_for(lambda: 'VEL,100,0,0' in peer.received)
        stats = link.stats
        assert stats.lines == 5 and stats.unrecognised == 1
        assert stats.bytes_out == len(b'STOP\nVEL,100,0,0\n')
        assert stats.bytes_in > 0 and stats.reconnects == 0
    finally:
        link.close()
        peer.unplug()
    assert rec.states[-1] == 'disconnected'
    assert not link.send(p.stop())


def test_handshake_waits_through_boot_banner(port_path):
    peer = PtyPeer(port_path, answer_stop=False)
    rec = Recorder()
    link = make_link(port_path, rec, handshake_timeout=2.0)
    try:
        link.start()
        assert wait_for(lambda: peer.received == ['STOP'])
        # The board was booting: it prints its banner, then answers the resent STOP.
        peer.answer_stop = True
        peer.write('CALIB,defaults', 'READY', 'ENC_RESET', 'Robot initialized')
        # Well before the 2 s handshake timeout: the banner itself triggers the resend.
        assert wait_for(lambda: link.state == 'connected', timeout=1.0)
        assert len(peer.received) >= 2 and peer.received[1] == 'STOP'
        assert 'firmware_reset' in rec.states
        assert rec.states[-1] == 'connected'
        assert p.CalibDefaults() in rec.events and p.Ready() in rec.events
        assert link.stats.firmware_resets == 1
    finally:
        link.close()
        peer.unplug()


def test_unresponsive_then_alive(port_path):
    peer = PtyPeer(port_path, answer_stop=False)
    rec = Recorder()
    link = make_link(port_path, rec, handshake_timeout=0.1, handshake_attempts=2)
    try:
        link.start()
        assert wait_for(lambda: link.state == 'unresponsive')
        assert peer.received == ['STOP', 'STOP']
        assert link.stats.handshake_failures == 1
        assert link.send(p.read())  # writes still allowed
        peer.write('DONE')
        assert wait_for(lambda: link.state == 'connected')
    finally:
        link.close()
        peer.unplug()


def test_ready_any_time_is_a_firmware_reset(port_path):
    peer = PtyPeer(port_path)
    rec = Recorder()
    link = make_link(port_path, rec)
    try:
        link.start()
        assert wait_for(lambda: link.state == 'connected')
        peer.write('READY')
        assert wait_for(lambda: 'firmware_reset' in rec.states)
        assert link.state == 'connected'
        assert wait_for(lambda: p.Ready() in rec.events)
    finally:
        link.close()
        peer.unplug()


def test_reconnect_when_port_disappears_and_reappears(port_path):
    peer = PtyPeer(port_path)
    rec = Recorder()
    link = make_link(port_path, rec)
    try:
        link.start()
        assert wait_for(lambda: link.state == 'connected')
        peer.unplug()
        assert wait_for(lambda: link.state == 'disconnected')
        assert not link.send(p.stop())
        time.sleep(0.35)  # several failed reopen attempts while the path is gone
        assert link.state == 'disconnected'
        peer = PtyPeer(port_path)  # a new pty behind the same path
        assert wait_for(lambda: link.state == 'connected')
        assert peer.received[0] == 'STOP'
        assert rec.states == ['connected', 'disconnected', 'connected']
        assert link.stats.reconnects == 1 and link.stats.disconnects == 1
        assert link.send(p.vel(1, 2, 3))
        assert wait_for(lambda: 'VEL,1,2,3' in peer.received)
    finally:
        link.close()
        peer.unplug()


def test_path_repointed_to_other_device(port_path):
    peer = PtyPeer(port_path)
    rec = Recorder()
    link = make_link(port_path, rec)
    other = None
    try:
        link.start()
        assert wait_for(lambda: link.state == 'connected')
        other = PtyPeer(port_path)  # same path, new pty; the old one stays open
        assert wait_for(lambda: other.received[:1] == ['STOP'], timeout=3.0)
        assert wait_for(lambda: link.state == 'connected')
        assert link.stats.reconnects == 1
    finally:
        link.close()
        peer.close()  # leaves the path, which now belongs to the other pty
        if other is not None:
            other.unplug()


def test_starts_without_port_and_connects_later(port_path):
    rec = Recorder()
    link = make_link(port_path, rec)
    peer = None
    try:
        link.start()
        assert wait_for(lambda: rec.states == ['disconnected'])
        time.sleep(0.3)
        assert rec.states == ['disconnected']  # reported once, not per retry
        peer = PtyPeer(port_path)
        assert wait_for(lambda: link.state == 'connected')
        assert link.stats.reconnects == 0
    finally:
        link.close()
        if peer is not None:
            peer.unplug()


def test_writer_sleeps_while_unplugged_with_commands_flowing(port_path):
    # Teleop publishing at 10 Hz into a driver whose port is gone: each command
    # wakes the writer once or twice, it must not spin on the overdue keep-alive.
    rec = Recorder()
    link = make_link(port_path, rec)
    try:
        link.start()
        assert wait_for(lambda: rec.states == ['disconnected'])
        before = link.stats.writer_wakeups
        for _ in range(10):
            link.arbiter.command_velocity((100, 0, 0))
            time.sleep(0.1)
        wakeups = link.stats.writer_wakeups - before
        assert wakeups <= 40, wakeups  # 10 commands + the deadman, with room to spare
        assert link.stats.writes == 0
    finally:
        link.close()


def test_callback_exceptions_do_not_kill_reader(port_path):
    peer = PtyPeer(port_path)
    seen = []

    def on_event(event):
        seen.append(event)
        raise RuntimeError('callback bug')

    def on_state(state):
        raise KeyError(state)

    link = SerialLink(port_path, on_event=on_event, on_state=on_state,
                      reconnect_interval=0.1, handshake_timeout=0.3)
    try:
        link.start()
        assert wait_for(lambda: link.state == 'connected')
        peer.write('OK', 'BUSY')
        assert wait_for(lambda: len(seen) == 3)
        assert link.stats.callback_errors >= 4  # 3 events + 1 state
        assert link.send(p.stop())
        assert wait_for(lambda: len(seen) == 4)  # DONE still arrives
    finally:
        link.close()
        peer.unplug()


def test_overlong_lines_are_counted_and_skipped(port_path):
    peer = PtyPeer(port_path)
    rec = Recorder()
    link = make_link(port_path, rec, max_line=64)
    try:
        link.start()
        assert wait_for(lambda: link.state == 'connected')
        peer.write_raw(b'X' * 1000 + b'\r\nOK\r\n')
        assert wait_for(lambda: p.Ok() in rec.events)
        assert link.stats.overflowed == 1
    finally:
        link.close()
        peer.unplug()


def test_send_never_raises_on_bad_input(port_path):
    link = SerialLink(port_path)
    assert link.send('STOP\n') is False
    assert link.send_latest_velocity(None) is False


def hold_first_vel_write(link):
    """Make the link's port block inside the write of VEL,1,... until release is set.

    Returns (entered, release): entered is set once that write has begun.
    """
    port = link._serial
    real_write = port.write
    entered = threading.Event()
    release = threading.Event()

    def slow_write(data):
        if data.startswith(b'VEL,1,'):
            entered.set()
            release.wait(2)
        return real_write(data)

    port.write = slow_write
    return entered, release


def test_velocity_coalescing_newest_wins(port_path):
    peer = PtyPeer(port_path)
    rec = Recorder()
    link = make_link(port_path, rec)
    try:
        link.start()
        assert wait_for(lambda: link.state == 'connected')
        entered, release = hold_first_vel_write(link)
        first = threading.Thread(target=link.send_latest_velocity, args=(p.vel(1, 0, 0),))
        first.start()
        assert entered.wait(2)
        for vx in range(2, 20):  # all while the first write is in progress
            assert link.send_latest_velocity(p.vel(vx, 0, 0))
        release.set()
        first.join(2)
        assert wait_for(lambda: 'VEL,19,0,0' in peer.received)
        time.sleep(0.1)
        vels = [line for line in peer.received if line.startswith('VEL')]
        assert vels == ['VEL,1,0,0', 'VEL,19,0,0']
        assert link.stats.velocity_coalesced == 17
    finally:
        link.close()
        peer.unplug()


def test_stop_supersedes_pending_velocity(port_path):
    peer = PtyPeer(port_path)
    rec = Recorder()
    link = make_link(port_path, rec)
    try:
        link.start()
        assert wait_for(lambda: link.state == 'connected')
        entered, release = hold_first_vel_write(link)
        first = threading.Thread(target=link.send_latest_velocity, args=(p.vel(1, 0, 0),))
        first.start()
        assert entered.wait(2)
        assert link.send_latest_velocity(p.vel(5, 0, 0))  # pending
        stopper = threading.Thread(target=link.send, args=(p.stop(),))
        stopper.start()  # drops the pending VEL at once, then waits for the lock
        time.sleep(0.1)
        release.set()
        first.join(2)
        stopper.join(2)
        assert wait_for(lambda: peer.received.count('STOP') == 2)
        time.sleep(0.1)
        assert peer.received[1:] == ['VEL,1,0,0', 'STOP']
        assert link.stats.velocity_superseded == 1
    finally:
        link.close()
        peer.unplug()


def test_write_error_triggers_reconnect(port_path):
    peer = PtyPeer(port_path)
    rec = Recorder()
    link = make_link(port_path, rec)
    try:
        link.start()
        assert wait_for(lambda: link.state == 'connected')

        def broken_write(data):
            raise OSError(5, 'Input/output error')

        link._serial.write = broken_write
        assert link.send(p.stop()) is False
        assert link.stats.write_errors == 1
        assert wait_for(lambda: rec.states[-2:] == ['disconnected', 'connected'])
        assert link.send(p.stop())
    finally:
        link.close()
        peer.unplug()


def test_close_joins_thread_quickly(port_path):
    peer = PtyPeer(port_path)
    link = SerialLink(port_path, reconnect_interval=0.1, handshake_timeout=0.3)
    link.start()
    assert wait_for(lambda: link.state == 'connected')
    thread = link._thread
    started = time.monotonic()
    link.close()
    assert time.monotonic() - started < 1.0
    assert not thread.is_alive()
    peer.unplug()


def test_reader_tick_runs_on_its_period_without_input(port_path):
    peer = PtyPeer(port_path)
    rec = Recorder()
    ticks = []
    link = make_link(port_path, rec, on_reader_tick=ticks.append, reader_tick_period=0.05)
    try:
        link.start()
        assert wait_for(lambda: link.state == 'connected')
        first = len(ticks)
        time.sleep(1.0)                      # the peer sends nothing meanwhile
        count = len(ticks) - first
        # 20 per second on the 50 ms grid (select waits no longer than the next tick)
        assert 15 <= count <= 21, count
        assert all(b > a for a, b in zip(ticks, ticks[1:]))
    finally:
        link.close()
        peer.unplug()
    closed = len(ticks)
    time.sleep(0.2)
    assert len(ticks) == closed              # no tick once the port is closed


def test_reader_tick_exception_is_counted_not_fatal(port_path):
    peer = PtyPeer(port_path)
    rec = Recorder()

    def broken(_now):
        raise RuntimeError('bug in a tick')

    link = make_link(port_path, rec, on_reader_tick=broken)
    try:
        link.start()
        assert wait_for(lambda: link.state == 'connected')
        assert wait_for(lambda: link.stats.callback_errors >= 3)
        peer.write('ODOM,1,2,3')
        assert wait_for(lambda: p.Odom(1, 2, 3) in rec.events)
    finally:
        link.close()
        peer.unplug()


def test_pty_peer_in_its_own_process_stamps_and_answers(port_path):
    peer = PtyPeer(port_path, answer_first_vel=True, own_process=True)
    rec = Recorder()
    link = make_link(port_path, rec)
    try:
        link.start()
        assert wait_for(lambda: link.state == 'connected')   # the child answered DONE
        assert link.send(p.vel(100, 0, 0))
        assert wait_for(lambda: 'VEL,100,0,0' in peer.received)
        assert wait_for(lambda: p.Ok() in rec.events)        # first VEL answered OK
        assert peer.stops == 1
        assert peer.vel_lines()[0][1] == (100, 0, 0)
        stamps = [t for t, _, _ in peer.lines]
        assert stamps == sorted(stamps) and stamps[-1] <= time.monotonic()
    finally:
        link.close()
        peer.unplug()
    assert peer._child.poll() is not None

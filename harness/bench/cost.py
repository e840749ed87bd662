"""Benchmarks of cost: the driver's CPU and memory, and the firmware on the simulated chip.

* :func:`run_cost`: the real driver as a subprocess on the simulated robot,
  VELOCITY mode (ODOM and ENC at 20 Hz), /cmd_vel at 10 Hz; CPU from
  /proc/PID/stat over the window, RSS from /proc/PID/status, processed lines
  from the link counters the driver publishes on /diagnostics. Beside it, in
  the same window, :mod:`harness.bench.minimal_node` publishes the same
  topics at the same rates: the driver's CPU is reported as a ratio of it.
* :func:`run_firmware`: the simulated chip at full speed on all wheels
  (VEL at the top wheel speed written straight to the pty, no ROS);
  interrupt CPU share, cycles per encoder edge, control period, peak RAM
  and UART use from the simulator's ``stats``, flash and RAM from avr-size.

Run alone: ``python -m harness.bench cost`` (or ``firmware``).
"""

import subprocess
import time

from harness.paths import FIRMWARE_ELF
from harness.processes import (ChildProcess, cpu_seconds, memory_kib, realtime_process,
                               start_driver)
from harness.ros_client import RosClient
from harness.simulator import SimulatedRobot
from harness.stats import BAUD, BITS_PER_BYTE, fmt, table
from harness.waiting import wait_for
from ros2_mecbot import protocol as proto

CPU_RATIO_TARGET = 1.5  # driver CPU / minimal node CPU, measured in the same window
ENC_SHARE_TARGET_PCT = 15.0
FLASH_BUDGET = 24576
RAM_BUDGET = 1100
SRAM_BYTES = 2048


def _diag_lines(messages, key='lines'):
    """Return the newest link counter `key` seen on /diagnostics (or None)."""
    for msg in reversed(messages):
        for status in msg.status:
            for kv in status.values:
                if kv.key == key:
                    return int(kv.value)
    return None


def run_cost(workdir, seconds=60.0, warmup=5.0):
    """Measure the driver's CPU share and RSS at full telemetry; return a report section."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry

    sim = SimulatedRobot(workdir=workdir / 'sim-cost', speed=1.0)
    sim.start()
    # Full telemetry needs the simulated MCU at real time however busy the host is.
    sim_realtime = realtime_process(sim.process.pid, 1)
    driver = start_driver(sim.link, namespace='/bench_cost',
                          log_path=str(workdir / 'driver-cost.log'))
    minimal = ChildProcess('harness.bench.minimal_node',
                           ['--ros-args', '-r', '__ns:=/bench_minimal'],
                           log_path=str(workdir / 'minimal-node.log'))
    ros = RosClient('bench_cost')
    diags, odoms, minimal_odoms = [], [], []
    ros.node.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 10)
    # Both nodes' /odom has one subscriber: a publish that is delivered costs more
    # than one nobody reads, so the yardstick must be read too.
    ros.node.create_subscription(Odometry, '/bench_cost/odom',
                                 lambda m: odoms.append(time.monotonic()), 10)
    ros.node.create_subscription(Odometry, '/bench_minimal/odom',
                                 lambda m: minimal_odoms.append(time.monotonic()), 10)
    pub = ros.node.create_publisher(Twist, '/bench_cost/cmd_vel', 10)
    minimal_pub = ros.node.create_publisher(Twist, '/bench_minimal/cmd_vel', 10)
    msg = Twist()
    msg.linear.x, msg.angular.z = 0.2, 0.5
    try:
        wait_for(lambda: pub.get_subscription_count() >= 1, 30.0, 'the driver')
        wait_for(lambda: minimal_pub.get_subscription_count() >= 1, 30.0, 'the minimal node')

        def drive(duration):
            end = time.monotonic() + duration
            next_t = time.monotonic()
            while time.monotonic() < end:
                pub.publish(msg)
                minimal_pub.publish(msg)
                next_t += 0.1
                time.sleep(max(0.0, next_t - time.monotonic()))

        drive(warmup)
        if not diags:
            drive(1.5)
        lines0, reads0, st0 = _diag_lines(diags), _diag_lines(diags, 'reads'), sim.stats()
        c0, m0, w0 = cpu_seconds(driver.pid), cpu_seconds(minimal.pid), time.monotonic()
        odom0, minimal_odom0 = len(odoms), len(minimal_odoms)
        drive(seconds)
        c1, m1, w1 = cpu_seconds(driver.pid), cpu_seconds(minimal.pid), time.monotonic()
        st1 = sim.stats()
        rss, hwm = memory_kib(driver.pid)
        minimal_rss, _ = memory_kib(minimal.pid)
        time.sleep(1.1)  # one more diagnostics message covers the window's end
        lines1, reads1 = _diag_lines(diags), _diag_lines(diags, 'reads')
        odom_n = len(odoms) - odom0
        minimal_odom_n = len(minimal_odoms) - minimal_odom0
    finally:
        driver.stop()
        minimal.stop()
        ros.close()
        sim.cleanup()
    wall = w1 - w0
    cpu = c1 - c0
    share = 100.0 * cpu / wall
    minimal_share = 100.0 * (m1 - m0) / wall
    ratio = share / minimal_share if minimal_share > 0 else None
    sim_s = st1['sim_seconds'] - st0['sim_seconds']
    tx = st1['uart']['tx_bytes'] - st0['uart']['tx_bytes']
    rx = st1['uart']['rx_bytes'] - st0['uart']['rx_bytes']
    lines = None
    if lines0 is not None and lines1 is not None:
        lines = lines1 - lines0
    per_line_us = 1e6 * cpu / lines if lines else None
    reads = reads1 - reads0 if reads0 is not None and reads1 is not None else None
    rows = [['driver CPU (user+sys) share of one core', '%.2f %%' % share],
            ['CPU seconds over the window', '%.2f s in %.1f s' % (cpu, wall)],
            ['RSS at the end / peak (VmHWM)', '%.1f / %.1f MiB' % (rss / 1024.0, hwm / 1024.0)],
            ['lines processed (link counter on /diagnostics)',
             '%s (%s per s)' % (fmt(lines), fmt(lines / wall if lines else None, 1))],
            ['serial reads per s (select + one read of all waiting bytes)',
             fmt(reads / wall if reads is not None else None, 1)],
            ['CPU per processed line (all driver work / lines)', '%s us' % fmt(per_line_us, 0)],
            ['firmware -> host bytes/s (sim UART)', fmt(tx / sim_s, 0)],
            ['host -> firmware bytes/s (VEL, sim UART)', fmt(rx / sim_s, 0)],
            ['/odom messages received per s (minimal node: same subscriber)',
             '%s (%s)' % (fmt(odom_n / wall, 1), fmt(minimal_odom_n / wall, 1))],
            ['simulated time / wall time (simulator at %s)'
             % ('SCHED_FIFO 1' if sim_realtime else 'normal priority'),
             fmt(sim_s / wall, 2)]]
    text = ['The real driver (`python -m ros2_mecbot.driver_node`) as its own process on the '
            'simulated robot in VELOCITY mode (ODOM and ENC at 20 Hz), /cmd_vel at 10 Hz '
            '(vx 0.2 m/s, wz 0.5 rad/s), so VEL goes out on each command and from the '
            '10 Hz keep-alive; one /odom subscriber and one /diagnostics subscriber '
            '(this benchmark). Window %.0f s after %.0f s warm-up. "CPU per line" charges '
            'all the CPU of the driver (timers, publishing, DDS) to the lines it read.'
            % (seconds, warmup), '']
    text += table(['quantity', 'value'], rows)
    text += ['', 'The same window, beside a minimal rclpy node (`harness/bench/minimal_node.py`:'
             ' SingleThreadedExecutor, /odom + /tf + /joint_states from one 20 Hz timer, '
             '/diagnostics at 1 Hz with %d key/values, a cmd_vel subscription at 10 Hz) '
             'that publishes the same topics at the same rates and does nothing else; this '
             'benchmark subscribes to the /odom of both. '
             'Target: driver <= %.1fx the minimal node.' % (40, CPU_RATIO_TARGET), '']
    text += table(['process', 'CPU % of one core', 'RSS MiB', 'CPU ratio'], [
        ['driver (serial link, parsing, odometry, publishing)', '%.2f' % share,
         '%.1f' % (rss / 1024.0), fmt(ratio, 2)],
        ['minimal rclpy node, same topics and rates', '%.2f' % minimal_share,
         '%.1f' % (minimal_rss / 1024.0), '1.00']])
    misses = []
    if ratio is None or not ratio <= CPU_RATIO_TARGET:
        misses.append('Driver CPU is %.2f %% of a core at full telemetry, %sx the minimal '
                      'node (%.2f %%) in the same window (target <= %.1fx): %s us per '
                      'processed line at %s lines/s, with %s /odom messages/s published.'
                      % (share, fmt(ratio, 2), minimal_share, CPU_RATIO_TARGET,
                         fmt(per_line_us, 0), fmt(lines / wall if lines else None, 1),
                         fmt(odom_n / wall, 1)))
    return {'title': 'Driver cost at full telemetry', 'lines': text, 'misses': misses,
            'share': share, 'per_line_us': per_line_us, 'minimal_share': minimal_share,
            'ratio': ratio}


def elf_size(elf=FIRMWARE_ELF):
    """Return (flash bytes, static RAM bytes, sections dict) from avr-size -A."""
    out = subprocess.run(['avr-size', '-A', str(elf)], capture_output=True, text=True,
                         check=True).stdout
    sections = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith('.') and parts[1].isdigit():
            sections[parts[0]] = int(parts[1])
    flash = sections.get('.text', 0) + sections.get('.data', 0)
    ram = sections.get('.data', 0) + sections.get('.bss', 0) + sections.get('.noinit', 0)
    return flash, ram, sections


def _open_serial(path):
    import serial
    port = serial.Serial(path, BAUD, timeout=0.05)
    return port


def run_firmware(workdir, seconds=15.0, ramp=2.0):
    """Run the simulated chip with all wheels at full speed; return a report section."""
    sim = SimulatedRobot(workdir=workdir / 'sim-firmware', speed=1.0)
    sim.start()
    try:
        port = _open_serial(sim.link)
        try:
            deadline = time.monotonic() + 10.0
            seen = b''
            while b'Robot initialized' not in seen and time.monotonic() < deadline:
                seen += port.read(256)
            port.write(proto.stop())
            top = int(round(proto.MAX_WHEEL_SPEED_M_S * 1000))
            command = proto.vel(top, 0, 0)

            def drive(duration):
                end = time.monotonic() + duration
                while time.monotonic() < end:
                    port.write(command)
                    port.read(port.in_waiting or 1)
                    time.sleep(0.05)

            drive(ramp)
            st0 = sim.stats()
            drive(seconds)
            st1 = sim.stats()
            truth = sim.truth()
            port.write(proto.stop())
        finally:
            port.close()
    finally:
        sim.cleanup()
    cycles = st1['cycles'] - st0['cycles']
    sim_s = st1['sim_seconds'] - st0['sim_seconds']

    def isr_cycles(st, name):
        return st['isr'].get(name, {}).get('cycles', 0)

    enc_names = ('PCINT0', 'PCINT1', 'PCINT2')
    enc_cycles = sum(isr_cycles(st1, n) - isr_cycles(st0, n) for n in enc_names)
    edges = st1['encoder_edges'] - st0['encoder_edges']
    enc_share = 100.0 * enc_cycles / cycles
    isr_rows = []
    for name in sorted(st1['isr'], key=lambda n: isr_cycles(st0, n) - isr_cycles(st1, n)):
        d = isr_cycles(st1, name) - isr_cycles(st0, name)
        calls = st1['isr'][name]['calls'] - st0['isr'].get(name, {}).get('calls', 0)
        if d:
            isr_rows.append([name, calls, d, '%.2f %%' % (100.0 * d / cycles)])
    cp = st1['control_period_ms']
    flash, ram, _ = elf_size()
    tx_bps = (st1['uart']['tx_bytes'] - st0['uart']['tx_bytes']) / sim_s
    rx_bps = (st1['uart']['rx_bytes'] - st0['uart']['rx_bytes']) / sim_s
    line_rate = BAUD / BITS_PER_BYTE
    rates = truth.get('wheel_rate', [])
    rows = [
        ['wheel rates at the end (ticks/s, FL FR RL RR)', ' '.join('%.0f' % r for r in rates)],
        ['encoder edges per s (all wheels)', '%.0f' % (edges / sim_s)],
        ['encoder interrupt CPU share (window)', '%.2f %% (target <= %.0f %%)'
         % (enc_share, ENC_SHARE_TARGET_PCT)],
        ['encoder interrupt CPU share, peak 1 s window (whole run)',
         '%.2f %%' % (100.0 * st1['encoder_isr_share_peak_1s'])],
        ['cycles per encoder edge', fmt(enc_cycles / edges if edges else None, 1)],
        ['all interrupts CPU share (window)', '%.2f %%' % (100.0 * sum(
            isr_cycles(st1, n) - isr_cycles(st0, n) for n in st1['isr']) / cycles)],
        ['control period (heartbeat, whole run)',
         'n=%d mean %.4f ms, min %.4f, max %.4f, stddev %.4f ms; %d outside 20 +- 0.5 ms'
         % (cp['count'], cp['mean'], cp['min'], cp['max'], cp['stddev'],
            cp['out_of_tolerance'])],
        ['control period jitter (max - min)', '%.4f ms' % (cp['max'] - cp['min'])],
        ['peak RAM (static + deepest stack)', '%d B of %d (static %d + stack %d)'
         % (st1['peak_ram_bytes'], SRAM_BYTES, st1['static_bytes'], st1['stack_bytes'])],
        ['flash (avr-size .text + .data)', '%d B of %d budget (%.1f %%)'
         % (flash, FLASH_BUDGET, 100.0 * flash / FLASH_BUDGET)],
        ['static RAM (avr-size .data + .bss + .noinit)', '%d B of %d budget (%.1f %%)'
         % (ram, RAM_BUDGET, 100.0 * ram / RAM_BUDGET)],
        ['serial firmware -> host', '%.0f B/s = %.1f %% of 115200 Bd'
         % (tx_bps, 100.0 * tx_bps / line_rate)],
        ['serial host -> firmware (VEL at 20 Hz)', '%.0f B/s = %.1f %% of 115200 Bd'
         % (rx_bps, 100.0 * rx_bps / line_rate)],
    ]
    text = ['The real firmware ELF in simavr (`mecbot-sim --speed 1`), `%s` written to the '
            'pty every 50 ms (all four wheels at the top speed the firmware allows), '
            'window of %.0f s simulated after a %.0f s ramp; figures per window are '
            'differences of two `stats` snapshots.'
            % (command.decode().strip(), sim_s, ramp), '']
    text += table(['quantity', 'value'], rows)
    text += ['', 'Interrupt vectors in the window:', '']
    text += table(['vector', 'calls', 'cycles', 'CPU share'], isr_rows)
    misses = []
    if not enc_share <= ENC_SHARE_TARGET_PCT:
        misses.append('Encoder interrupts take %.2f %% of the CPU at full speed (target <= '
                      '%.0f %%), %.1f cycles per edge at %.0f edges/s.'
                      % (enc_share, ENC_SHARE_TARGET_PCT, enc_cycles / max(edges, 1),
                         edges / sim_s))
    return {'title': 'Firmware on the simulated chip at full speed', 'lines': text,
            'misses': misses, 'enc_share': enc_share}

"""mecbot-teleop: drive a holonomic base from the keyboard in a terminal.

Key layout and speed steps are those of teleop_twist_keyboard, so users who know it
can drive straight away; the driver works the same with either tool.

    mecbot-teleop [--ros-args -p speed:=0.3 -p turn:=1.5 -p stamped:=true ...]
"""

import os
import select
import signal
import sys
import termios
import time

from geometry_msgs.msg import Twist, TwistStamped
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

HELP = """
Reading from the keyboard and publishing to cmd_vel (mecbot-teleop).
---------------------------
Moving around:
   u    i    o
   j    k    l
   m    ,    .

For holonomic mode (strafing), hold down the shift key:
---------------------------
   U    I    O
   J    K    L
   M    <    >

t : up (+z)
b : down (-z)

k or space : stop (any other key stops too)

q/z : increase/decrease max speeds by 10%
w/x : increase/decrease only linear speed by 10%
e/c : increase/decrease only angular speed by 10%

CTRL-C to quit
"""

#: key -> (x, y, z, th) direction factors, as in teleop_twist_keyboard.
MOVE_BINDINGS = {
    'i': (1, 0, 0, 0),
    'o': (1, 0, 0, -1),
    'j': (0, 0, 0, 1),
    'l': (0, 0, 0, -1),
    'u': (1, 0, 0, 1),
    ',': (-1, 0, 0, 0),
    '.': (-1, 0, 0, 1),
    'm': (-1, 0, 0, -1),
    'O': (1, -1, 0, 0),
    'I': (1, 0, 0, 0),
    'J': (0, 1, 0, 0),
    'L': (0, -1, 0, 0),
    'U': (1, 1, 0, 0),
    '<': (-1, 0, 0, 0),
    '>': (-1, -1, 0, 0),
    'M': (-1, 1, 0, 0),
    't': (0, 0, 1, 0),
    'b': (0, 0, -1, 0),
}

#: key -> (linear factor, angular factor).
SPEED_BINDINGS = {
    'q': (1.1, 1.1),
    'z': (0.9, 0.9),
    'w': (1.1, 1.0),
    'x': (0.9, 1.0),
    'e': (1.0, 1.1),
    'c': (1.0, 0.9),
}

QUIT_KEYS = ('\x03',)  # Ctrl-C arrives as a byte: the terminal does not turn it into SIGINT
STOP = (0, 0, 0, 0)


def apply_key(key, motion, speed, turn):
    """Return the new ``(motion, speed, turn)`` after one key press.

    ``motion`` is the (x, y, z, th) direction tuple; speed keys keep the motion.
    Unknown keys (and k, space) stop, like teleop_twist_keyboard.
    """
    if key in MOVE_BINDINGS:
        return MOVE_BINDINGS[key], speed, turn
    if key in SPEED_BINDINGS:
        lin, ang = SPEED_BINDINGS[key]
        return motion, speed * lin, turn * ang
    return STOP, speed, turn


def fill_twist(twist, motion, speed, turn):
    """Write the velocities for ``motion`` at ``speed``/``turn`` into a Twist."""
    x, y, z, th = motion
    twist.linear.x = float(x * speed)
    twist.linear.y = float(y * speed)
    twist.linear.z = float(z * speed)
    twist.angular.x = 0.0
    twist.angular.y = 0.0
    twist.angular.z = float(th * turn)
    return twist


class RawTerminal:
    """Context manager: unbuffered, no-echo keys from a tty, always restored on exit.

    Output processing stays on so ``print`` works; ISIG is off so Ctrl-C is a key.
    """

    def __init__(self, fd):
        """Remember the terminal file descriptor."""
        self.fd = fd
        self._saved = None

    def __enter__(self):
        """Switch the terminal to raw-ish key mode."""
        self._saved = termios.tcgetattr(self.fd)
        mode = termios.tcgetattr(self.fd)
        mode[0] &= ~(termios.IXON | termios.ICRNL)  # iflag: no flow control, keep \r
        mode[3] &= ~(termios.ICANON | termios.ECHO | termios.ISIG | termios.IEXTEN)
        mode[6][termios.VMIN] = 1
        mode[6][termios.VTIME] = 0
        termios.tcsetattr(self.fd, termios.TCSAFLUSH, mode)
        return self

    def read_key(self, timeout):
        """Return one key (str) or None if none arrived within ``timeout`` seconds."""
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return None
        data = os.read(self.fd, 1)
        if not data:
            raise EOFError('terminal closed')
        return data.decode('latin-1')

    def __exit__(self, *exc):
        """Restore the saved terminal settings, whatever happened."""
        if self._saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
        return False


class TeleopNode(Node):
    """Publishes Twist/TwistStamped on ``cmd_vel`` from key presses; repeats it by timer."""

    def __init__(self, out=sys.stdout):
        """Declare parameters, create the publisher and the repeat timer."""
        super().__init__('mecbot_teleop')
        non_negative = FloatingPointRange(from_value=0.0, to_value=1e9, step=0.0)
        self.speed = self.declare_parameter(
            'speed', 0.2, ParameterDescriptor(
                type=ParameterType.PARAMETER_DOUBLE, description='linear speed step (m/s)',
                floating_point_range=[non_negative])).value
        self.turn = self.declare_parameter(
            'turn', 1.0, ParameterDescriptor(
                type=ParameterType.PARAMETER_DOUBLE, description='angular speed step (rad/s)',
                floating_point_range=[non_negative])).value
        self.stamped = self.declare_parameter(
            'stamped', False, ParameterDescriptor(
                type=ParameterType.PARAMETER_BOOL, read_only=True,
                description='publish TwistStamped instead of Twist')).value
        self.frame_id = self.declare_parameter(
            'frame_id', 'base_link', ParameterDescriptor(
                type=ParameterType.PARAMETER_STRING, read_only=True,
                description='header.frame_id of TwistStamped')).value
        repeat_rate = self.declare_parameter(
            'repeat_rate', 10.0, ParameterDescriptor(
                type=ParameterType.PARAMETER_DOUBLE, read_only=True,
                description='Hz to re-publish a moving command (0: only on key presses)',
                floating_point_range=[non_negative])).value
        self.key_timeout = self.declare_parameter(
            'key_timeout', 0.0, ParameterDescriptor(
                type=ParameterType.PARAMETER_DOUBLE,
                description='stop after this many seconds without a key (0: never)',
                floating_point_range=[non_negative])).value
        self._out = out
        self.motion = STOP
        self._last_key = time.monotonic()
        self._publisher = self.create_publisher(
            TwistStamped if self.stamped else Twist, 'cmd_vel', 10)
        if repeat_rate > 0.0:
            self.create_timer(1.0 / repeat_rate, self._on_repeat)
        if self.key_timeout > 0.0:
            self.create_timer(min(0.05, self.key_timeout / 2.0), self._on_key_timeout)

    def publish_command(self):
        """Publish the current command once."""
        if self.stamped:
            msg = TwistStamped()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = self.frame_id
            fill_twist(msg.twist, self.motion, self.speed, self.turn)
        else:
            msg = fill_twist(Twist(), self.motion, self.speed, self.turn)
        self._publisher.publish(msg)

    def stop(self):
        """Command zero velocity and publish it."""
        self.motion = STOP
        self.publish_command()

    def handle_key(self, key):
        """Apply one key press and publish the resulting command."""
        self._last_key = time.monotonic()
        motion, speed, turn = apply_key(key, self.motion, self.speed, self.turn)
        if (speed, turn) != (self.speed, self.turn):
            self.speed, self.turn = speed, turn
            self.print_speeds()
        self.motion = motion
        self.publish_command()

    def print_speeds(self):
        """Show the current speed steps."""
        self._out.write(f'currently:\tspeed {self.speed:.3f}\tturn {self.turn:.3f}\n')
        self._out.flush()

    def _on_repeat(self):
        """Keep the driver's deadman fed while a moving command is active."""
        if self.motion != STOP:
            self.publish_command()

    def _on_key_timeout(self):
        """Stop when no key came for ``key_timeout`` seconds."""
        if self.motion != STOP and time.monotonic() - self._last_key > self.key_timeout:
            self.stop()


def main(args=None):
    """Run the keyboard teleop on the controlling terminal; return the exit status."""
    fd = sys.stdin.fileno()
    if not os.isatty(fd):
        print('mecbot-teleop: standard input is not a terminal', file=sys.stderr)
        return 2
    quit_signals = []

    def request_quit(signum, _frame):
        quit_signals.append(signum)

    old_handlers = {s: signal.signal(s, request_quit) for s in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = TeleopNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        sys.stdout.write(HELP)
        node.print_speeds()
        with RawTerminal(fd) as terminal:
            try:
                while not quit_signals:
                    key = terminal.read_key(0.02)
                    if key in QUIT_KEYS:
                        break
                    if key is not None:
                        node.handle_key(key)
                    executor.spin_once(timeout_sec=0.0)
            finally:
                node.stop()
                # Give the middleware a moment to deliver the zero command.
                end = time.monotonic() + 0.3
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.05)
    except EOFError:
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
    return 0


if __name__ == '__main__':
    sys.exit(main())

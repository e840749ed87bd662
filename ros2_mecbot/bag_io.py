"""Shared helpers for rosbag2 files: types, hashes, QoS, reading, and test plumbing.

Everything here works with the PyPI wheels only (rclpy + ``rosbags``); nothing needs
rosbag2 itself. The recorder, the plotter and the tests use it.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness
from rosbags.interfaces import QosReliability, QosTime
from rosbags.typesys import get_types_from_msg, get_typestore, Stores

#: Topics the driver publishes / listens to, recorded by default.
DEFAULT_TOPICS = ('/odom', '/joint_states', '/tf', '/cmd_vel', '/diagnostics')

#: rosbag2 metadata version that Jazzy writes.
JAZZY_BAG_VERSION = 9

_NS_PER_S = 1_000_000_000


def jazzy_typestore():
    """Return a fresh ``rosbags`` typestore holding the ROS 2 Jazzy message types."""
    return get_typestore(Stores.ROS2_JAZZY)


def _ament_msg_file(msgtype):
    """Find ``share/<pkg>/msg/<Name>.msg`` for ``pkg/msg/Name`` on AMENT_PREFIX_PATH."""
    pkg, _, name = msgtype.split('/')
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if not prefix:
            continue
        candidate = Path(prefix) / 'share' / pkg / 'msg' / f'{name}.msg'
        if candidate.is_file():
            return candidate
    return None


def ensure_type(typestore, msgtype, _depth=0):
    """Make sure ``msgtype`` (and what it uses) is known to ``typestore``.

    Types that the Jazzy store lacks are read from the ``.msg`` files installed with
    their package (found via AMENT_PREFIX_PATH). Raises ``KeyError`` when that fails.
    """
    if msgtype in typestore.fielddefs:
        return
    if _depth > 16:
        raise KeyError(f'type nesting too deep at {msgtype}')
    path = _ament_msg_file(msgtype)
    if path is None:
        raise KeyError(f'message type {msgtype} is unknown and no .msg file was found')
    types = get_types_from_msg(path.read_text(encoding='utf-8'), msgtype)
    for _, fields in types.values():
        for _, desc in fields:
            for sub in _referenced_types(desc):
                if sub not in typestore.fielddefs and sub not in types:
                    ensure_type(typestore, sub, _depth + 1)
    typestore.register(types)


def _referenced_types(desc):
    """Yield the message type names a parsed field description refers to."""
    if isinstance(desc, tuple):
        if len(desc) == 2 and isinstance(desc[1], str) and '/msg/' in desc[1]:
            yield desc[1]
        for item in desc:
            yield from _referenced_types(item)


def type_definition(typestore, msgtype):
    """Return ``(msgdef_text, rihs01_hash)`` for ``msgtype`` as rosbag2 stores them."""
    ensure_type(typestore, msgtype)
    msgdef, _ = typestore.generate_msgdef(msgtype, ros_version=2)
    return msgdef, typestore.hash_rihs01(msgtype)


def _duration_to_qostime(duration):
    """Split an rclpy Duration (infinite = INT64_MAX ns) into rosbag2's sec/nsec."""
    nanoseconds = int(duration.nanoseconds)
    return QosTime(nanoseconds // _NS_PER_S, nanoseconds % _NS_PER_S)


def qos_to_rosbags(profile):
    """Convert an rclpy QoSProfile (e.g. an offered one) to a ``rosbags`` Qos record.

    The enum values of rmw and rosbags agree, so values are mapped one to one.
    """
    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_duration_to_qostime(profile.deadline),
        lifespan=_duration_to_qostime(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_duration_to_qostime(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def recorder_qos(offered, depth=1000):
    """Pick a subscription QoS that matches every offered profile, as rosbag2 does.

    Reliable only if all publishers are reliable; transient-local only if all are.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = bool(offered) and all(
        p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(
        p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def read_messages(bagdir, topics=None):
    """Read a bag (MCAP or sqlite3) with rosbags' AnyReader.

    Returns a list of ``(topic, msgtype, log_time_ns, message)`` in log-time order.
    """
    from rosbags.highlevel import AnyReader

    out = []
    with AnyReader([Path(bagdir)], default_typestore=jazzy_typestore()) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, stamp, raw in reader.messages(connections=conns):
            out.append((conn.topic, conn.msgtype, stamp, reader.deserialize(raw, conn.msgtype)))
    return out


def read_mcap_messages(bagdir, topics=None):
    """Read a bag's MCAP files with the independent ``mcap`` + ``mcap-ros2-support`` readers.

    Returns a list of ``(topic, schema_name, log_time_ns, decoded_message, raw_bytes)``.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = []
    for path in find_mcap_files(bagdir):
        with open(path, 'rb') as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for schema, channel, message, decoded in reader.iter_decoded_messages(
                    topics=None if topics is None else list(topics), log_time_order=True):
                out.append((channel.topic, schema.name, message.log_time, decoded,
                            bytes(message.data)))
    return out


def find_mcap_files(bagdir):
    """Return the ``.mcap`` files of a bag directory, sorted by name."""
    return sorted(Path(bagdir).glob('*.mcap'))


# ---------------------------------------------------------------------------
# Process helpers for tests and demos (reusable: import from ros2_mecbot.bag_io)
# ---------------------------------------------------------------------------

def isolated_ros_env(domain_id=None, base=None):
    """Return an environment dict for a ROS process isolated on this host.

    ``domain_id`` defaults to one derived from the pid (20..219), so parallel test
    runs don't talk to each other; discovery is kept on localhost.
    """
    env = dict(os.environ if base is None else base)
    if domain_id is None:
        domain_id = os.getpid() % 200 + 20
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    env['PYTHONUNBUFFERED'] = '1'
    return env


def start_recorder(bagdir, topics=(), env=None, extra_args=(), python=None):
    """Start ``python -m ros2_mecbot.record -o BAGDIR TOPICS...`` as a subprocess.

    stderr (status lines, logs) is captured; stop it with :func:`stop_recorder`.
    """
    cmd = [python or sys.executable, '-m', 'ros2_mecbot.record', '-o', str(bagdir),
           *extra_args, *topics]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def wait_for_subscription(node, topic, timeout=10.0):
    """Spin ``node`` until someone subscribes to ``topic``; return True if it happened."""
    import rclpy

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if node.count_subscribers(topic) > 0:
            return True
        rclpy.spin_once(node, timeout_sec=0.05)
    return False


def stop_recorder(proc, sig=signal.SIGINT, timeout=15.0):
    """Signal the recorder, wait for it and return ``(returncode, stdout, stderr)``."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, out, err

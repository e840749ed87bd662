"""mecbot: ROS 2 driver for a 4-wheel mecanum robot on an ATmega328P.

The lower layers are ROS-free and importable without rclpy:
``protocol`` (codec), ``odometry`` (integrators) and ``link`` (serial link).
"""

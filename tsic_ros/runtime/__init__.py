"""The joint's real-time loop without ROS (SPEC §2, §6): cycle, timing, real-time settings.

It drives a :class:`~tsic_ros.hal.drive.DriveLink` with a
:class:`~tsic_ros.control.JointController`; the controller node, the benchmark and the
calibration run the same loop.
"""

"""Recording I/O (SPEC §2, §7): rosbag2 directories of MCAP files, and the CDR fast path.

Used by the recorder node and by the offline analysis alike; no rclpy at import time.
"""

"""ROS 2 nodes only (SPEC §6): controller, plant, recorder, and their message helpers."""

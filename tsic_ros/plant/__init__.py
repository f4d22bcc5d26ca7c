"""The virtual actuator (SPEC §4): standard library only, no rclpy, no python-can."""

from tsic_ros.plant.actuator import Actuator, GroundTruth
from tsic_ros.plant.params import PlantParams, Scenario

__all__ = ['Actuator', 'GroundTruth', 'PlantParams', 'Scenario']

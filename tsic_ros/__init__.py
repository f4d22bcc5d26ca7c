"""tsic_ros: torque-sensorless impedance control of one robot joint (see SPEC.md)."""

__version__ = '0.1.0'

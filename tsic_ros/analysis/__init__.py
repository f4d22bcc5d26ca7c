"""tsic_ros.analysis layer (SPEC §2)."""

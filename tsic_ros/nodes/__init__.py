"""tsic_ros.nodes layer (SPEC §2)."""

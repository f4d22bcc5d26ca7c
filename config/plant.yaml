# Parameters of the `plant` node: the virtual actuator behind the CAN contract.
plant:
  ros__parameters:
    can:
      interface: virtual
      channel: tsic0
      node_id: 1
    rate_hz: 1000.0           # must equal the controller's loop.rate_hz
    publish_every: 1
    plant:
      ks_nm_rad: 3000.0
      ds_nms_rad: 1.0
      backlash_arcmin: 20.0
    scenario:
      gravity: false
      wall: false
      wall_angle_rad: 0.6
      wall_stiffness_nm_rad: 20000.0
    drive:
      tau_m_max_nm: 0.64
      command_timeout_cycles: 50

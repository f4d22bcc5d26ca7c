# Parameters of the `plant` node: the virtual actuator behind the CAN contract.
plant:
  ros__parameters:
    can:
      interface: virtual
      channel: tsic0
      node_id: 1
    rate_hz: 1000.0           # must equal the controller's loop.rate_hz
    publish_every: 1
    realtime: false           # SCHED_FIFO bus thread, publisher and executor (no
    priority: 70              #  use_sim_time; tsic-rig sets it in timer mode)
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
      # Watchdog: enabled and no torque command for this many periods (SYNCs), or with
      # no SYNC at all (the controller gone) for command_timeout_s of wall time (never
      # less than those periods; 0: off, e.g. 0.5 to see a killed controller's drive
      # fault): torque off, EMCY and a latched COMMAND_TIMEOUT.
      command_timeout_cycles: 50
      command_timeout_s: 0.0
      heartbeat_every: 100    # DRIVE_STATUS every N periods (and on every state change)
    # Fault injection, live (`ros2 param set /plant inject.mode emcy`); below are the
    # defaults (hal.virtual_drive.InjectConfig). Commented out: `inject` is the plant
    # node's own section, not one of the joint's, and the offline tools that read this
    # file refuse a section they do not know.
    # inject:
    #   mode: none            # none | encoder_slip | emcy | silent | garbage | stale
    #                         #  encoder_slip: the motor encoder reports slip_counts more
    #                         #    each period (the plant is untouched); the offset stays
    #                         #  emcy: on entering it (or on a new emcy_code), one EMCY with
    #                         #    emcy_code and FAULT, torque off; latched until the
    #                         #    controller's fault reset
    #                         #  silent: nothing sent, nothing heard (a cut cable); the
    #                         #    plant goes on, the last torque held until the drive's
    #                         #    watchdog takes it off; DRIVE_STATUS at once when back
    #                         #  garbage: after the replies, garbage_per_period random
    #                         #    frames (random ids 0..0x7FF and lengths 0..8, never
    #                         #    SYNC nor this node's TORQUE_CMD; every other one on
    #                         #    this node's reply ids with a random payload)
    #                         #  stale: the replies carry the counter of the SYNC before
    #                         #    the mode began (a drive repeating an old SYNC)
    #   emcy_code: 2          # faults.FaultCode 1..9: 1 command_timeout, 2 overcurrent,
    #                         #  3 overvoltage, 4 undervoltage, 5 overtemperature,
    #                         #  6 motor_encoder, 7 load_encoder, 8 hardware, 9 protocol
    #   slip_counts: 50       # motor-encoder counts per period while slipping (±100000)
    #   garbage_per_period: 1 # 0..100
    #   seed: 0               # the garbage's; reseeded on entering the mode

# Parameters of the `controller` node (ROS 2 parameter file). Defaults of the control law
# are the paper's Tables I and II; see README "Controller parameters" for each entry.
controller:
  ros__parameters:
    autostart: true
    joint_name: tsic_joint
    can:
      interface: virtual      # socketcan on can0 / vcan0 in production and the vcan tests
      channel: tsic0
      node_id: 1
      bitrate: 0              # 0: leave the interface's bitrate alone
    encoder:
      counts_per_rev_m: 65536
      counts_per_rev_l: 1048576
      direction_m: 1          # +1, or -1 for an encoder that counts against the joint's
      direction_l: 1          # positive sense (tsic-calibrate checks both)
      max_speed_rad_s: 100.0  # rad/s (load): an encoder step faster than this is not believed
    loop:
      mode: timer             # timer (absolute deadlines) | free_run (lockstep, tests)
      rate_hz: 1000.0
      reply_timeout_s: 0.0    # 0: 0.6 period on a timer, 1 s in free_run
      max_missed_cycles: 10   # a silent drive → zero torque and fault after this many
      heartbeat_timeout_cycles: 500   # no DRIVE_STATUS for this many cycles → fault (0: off)
      max_encoder_disagreement_rad: 0.05  # |θm/n − θl| drifting beyond → fault (0: off)
      max_overrun_cycles: 500 # timer: cycles in a row past their deadline → fault (0: off)
      boot_cycles: 100        # timer: the drive answers this many cycles in a row, its state
      boot_timeout_s: 5.0     # known, before the joint is controlled; else fault after this
      publish_every: 1
      expect_sensor: true
      realtime: true          # SCHED_FIFO + mlockall where the OS allows it
      priority: 80
      cpu: -1
      cpu_latency_us: 0       # with realtime: idle CPUs wake within this, µs (-1: no request)
    # Each output topic every N loop cycles (cycle index k % N == 0, so rates and stamps
    # are exact), 1..100000; may change while active. In timer mode the loop hands its
    # samples to a publisher thread through a mailbox that never blocks it (a full one
    # drops and counts: /diagnostics samples_dropped); in free_run the loop publishes
    # them itself.
    publish:
      joint_states_every: 1       # /joint_states
      torque_sensor_every: 1      # /tsic/torque_sensor: the recorder's reference, keep 1
      external_torque_every: 1    # /tsic/external_torque, the MEDOB estimate
      controller_state_every: 1   # /tsic/controller_state, the internals
    # Collision reflex (control/collision.py): |τ̂| (τ̂ext, + τ̂bl with the ATE on) above
    # torque_nm for `cycles` periods in a row → reaction: none | comply (the command becomes
    # the present position, Kf held at Jc_min until a new command) | stop (the command
    # becomes the present position) | fault (torque zero, drive disabled). Live.
    collision:
      reaction: none
      torque_nm: 2.0
      cycles: 3
    # Joint limits (control/limits.py), load side. A setpoint or trajectory point outside
    # [position_min_rad, position_max_rad] is rejected or clipped to the limit (at rest
    # there), per on_violation; each cycle the command is clamped to them, so the joint
    # stops at a limit with the impedance still active. Trajectories are checked on
    # arrival: their quintics' peak |v| and |a| beyond the limits are rejected (either
    # mode). A setpoint more than setpoint_step_max_rad from the command in force is
    # rejected (reject) or joined by the shortest quintic within the velocity and
    # acceleration limits (clip). Live, within the hard_* values; those are fixed at
    # configure (change them while unconfigured), and bound control.tau_m_max_nm too.
    limits:
      position_min_rad: -10.0         # rad
      position_max_rad: 10.0          # rad
      on_violation: reject            # reject | clip
      velocity_max_rad_s: 10.0        # rad/s
      acceleration_max_rad_s2: 1000.0 # rad/s², trajectories and setpoint joins
      setpoint_step_max_rad: 0.1      # rad, largest step on ~/setpoint taken at once
      hard_position_min_rad: -10.0    # rad, lowest position_min_rad
      hard_position_max_rad: 10.0     # rad, highest position_max_rad
      hard_velocity_max_rad_s: 10.0   # rad/s, highest velocity_max_rad_s
      hard_tau_m_max_nm: 0.64         # N·m (motor), highest control.tau_m_max_nm
    control:
      n: 75.8
      jm_kgm2: 3.33e-6
      jl_kgm2: 1.03e-2
      g_pd_rad_s: 1000.0
      g_dob_rad_s: 300.0
      g_medob_rad_s: 300.0
      tau_fc_nm: 0.0011
      dv_nms_rad: 2.0e-5
      omega_dz_rad_s: 3.0
      kp: 150.0
      kd: 30.0
      jc_max_kgm2: 1000.0
      jc_min_kgm2: 0.0225
      a_per_nm: 17.0
      omega_tau_rad_s: 3.0
      zeta_tau: 1.0
      kf_mode: schedule
      ate_compensation: true  # τ̂bl (backlash) into the Kf schedule ...
      ate_in_impedance: true  # ... and into the impedance input: what lowers the contact peak
      ate_gate_nm: 0.2
      tau_m_max_nm: 0.64
      # What the position loop closes on (README "Rest without hunting"): paper (eq. 11:
      # the load encoder; hunts at rest through the backlash), dual_loop (damping from the
      # motor encoder), blend (θm/n + LPF(θl − θm/n)), dual_hold | blend_hold (the same,
      # and in position the motor side is held).
      feedback: dual_hold
      blend_rad_s: 2.0        # blend cross-over (blend, blend_hold), rad/s
      hold_window_rad: 0.0002 # in position: |θcmd − θl − θc| below this ...
      hold_settle_s: 0.2      # ... for this long; the hold ends at twice the window
      hold_kd_scale: 3.0      # damping factor while held (motor friction at rest)
      # Gravity model: τ̂ext excludes g·(m·r_com + m_payload·r_payload)·cos(θl − θh).
      # Off for a balanced link, as in the paper; payload_* may change while active.
      gravity_model: false
      link_mass_kg: 0.5
      link_com_m: 0.1
      horizontal_rad: 0.0     # load angle at which the link is horizontal
      payload_mass_kg: 0.0
      payload_radius_m: 0.2

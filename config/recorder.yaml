# Parameters of the `recorder` node (ROS 2 parameter-file format):
#   ros2 run tsic_ros recorder --ros-args --params-file config/recorder.yaml
#   tsic-recorder --ros-args --params-file config/recorder.yaml -p bag:=runs/contact_1
# All parameters are read-only once the node runs.
recorder:
  ros__parameters:
    # Topics to record. The five below have known types and are subscribed at start;
    # any other topic is subscribed once a publisher tells its type.
    topics:
      - /joint_states
      - /tsic/torque_sensor
      - /tsic/external_torque
      - /tsic/controller_state
      - /tsic/plant/ground_truth
    # Also record /diagnostics (diagnostic_msgs/DiagnosticArray).
    record_diagnostics: false
    # A bag named by the start time (YYYY_MM_DD-HH_MM_SS) is created in output_dir,
    # unless `bag` names the bag directory (which must not exist).
    output_dir: runs/
    bag: ''
    # Split into <bag>_1.mcap, <bag>_2.mcap, ... (0 = off).
    max_bag_size_bytes: 0
    max_bag_duration_s: 0.0
    # MCAP chunk compression: zstd, lz4 or none.
    compression: zstd
    # A crash (SIGKILL) loses at most the chunk in progress: at most chunk_size_bytes
    # (uncompressed) or chunk_max_duration_s of messages, whichever comes first.
    chunk_size_bytes: 1048576
    chunk_max_duration_s: 2.0
    # Subscription history depth; 0 = keep all (reliable, nothing dropped).
    qos_depth: 0

"""Topic and label names of the ROS interface (SPEC §6), in one place.

The nodes publish and subscribe by these names, the recorder records them, the analysis
and the benchmark look them up; nothing else spells them.
"""

__all__ = [
    'CLOCK', 'CONTROLLER_STATE', 'CONTROLLER_STATE_LABELS', 'DIAGNOSTICS',
    'EXTERNAL_TORQUE', 'GROUND_TRUTH', 'GROUND_TRUTH_LABELS', 'JOINT_STATES', 'RECORDED',
    'RESET_FAULT', 'SETPOINT', 'TORQUE_SENSOR', 'TRAJECTORY',
]

JOINT_STATES = '/joint_states'
TORQUE_SENSOR = '/tsic/torque_sensor'
EXTERNAL_TORQUE = '/tsic/external_torque'
CONTROLLER_STATE = '/tsic/controller_state'
GROUND_TRUTH = '/tsic/plant/ground_truth'
DIAGNOSTICS = '/diagnostics'
CLOCK = '/clock'
# The controller's inputs, relative to its node name (`/controller/joint_trajectory`).
TRAJECTORY = '~/joint_trajectory'
SETPOINT = '~/setpoint'
RESET_FAULT = '~/reset_fault'
"""std_srvs/Trigger: leave the controller's fault, refused while its cause persists."""

# What the recorder records by default: the controller's outputs and the plant's truth.
RECORDED = (JOINT_STATES, TORQUE_SENSOR, EXTERNAL_TORQUE, CONTROLLER_STATE, GROUND_TRUTH)

# /tsic/controller_state and /tsic/plant/ground_truth: sensor_msgs/JointState used as a
# labelled record (name[i] labels position[i]); it carries a stamp, and every ROS tool can
# plot it.
CONTROLLER_STATE_LABELS = ('theta_cmd_rad', 'omega_cmd_rad_s', 'theta_l_rad', 'theta_m_rad',
                           'Kf', 'theta_c_rad', 'tau_dis_nm', 'tau_bl_nm', 'tau_ext_nm',
                           'tau_m_nm', 'collision', 'fault')
GROUND_TRUTH_LABELS = ('theta_m_rad', 'theta_l_rad', 'omega_l_rad_s', 'tau_ext_true_nm',
                       'tau_contact_nm', 'tau_s_nm')

# The ego at t0 (its rear-axle pose is the frame origin) and its logged past.
# Frame: the ego frame at t0 (x forward, y left). Mirrors navscore_ros.core.scene.EgoStatus.

uint8 COMMAND_LEFT=0
uint8 COMMAND_STRAIGHT=1
uint8 COMMAND_RIGHT=2
uint8 COMMAND_UNKNOWN=3

# (vx, vy) [m/s] and (ax, ay) [m/s^2] at t0, in the ego frame.
float64[2] velocity
float64[2] acceleration
# NAVSIM driving command, one of COMMAND_* (LEFT/STRAIGHT/RIGHT/UNKNOWN).
uint8 driving_command

# Logged history of H states (NAVSIM: H = 4 at t = -1.5, -1.0, -0.5, 0.0 s); H may be 0.
# history_times: H times [s], increasing, the last one 0.0.
float64[] history_times
# history_poses: row-major H x (x [m], y [m], heading [rad]) rear-axle poses in the ego frame at t0.
float64[] history_poses
# history_velocities / history_accelerations: row-major H x (vx, vy) [m/s] / (ax, ay) [m/s^2],
# each in that state's own ego frame.
float64[] history_velocities
float64[] history_accelerations

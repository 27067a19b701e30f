# One NAVSIM-style scene: the unit of labeling, planning, rungs, training and evaluation.
# Frame: everything geometric is in the ego frame at t0 (origin at the ego rear axle, x forward, y left,
# heading counter-clockwise) [m, rad, s, m/s]. Mirrors navscore_ros.core.scene.Scene field by field.

# header.stamp = t0 (same instant as timestamp_us); header.frame_id = "ego_t0".
std_msgs/Header header

# Identity. token: unique scene id; log_name: the log it was cut from; previous_token: the scene 0.5 s
# earlier in the same log ("" when none; the EC metric needs it); split: "train" | "val" | "test" | "".
string token
string log_name
string previous_token
string split
string map_name
# t0 [microseconds since the log's epoch] (exact; header.stamp may round).
uint64 timestamp_us
# (x [m], y [m], heading [rad]) of the ego frame's origin in the map frame.
float64[3] ego_pose_global

# Ego state at t0, its history and the driving command.
EgoStatus ego

# The logged human future (8 poses); only meaningful when has_human_trajectory (otherwise no human filter).
bool has_human_trajectory
Trajectory human_trajectory

# Other objects, 10 Hz states t = 0.0 .. 4.0 s.
AgentTrack[] agents

# Map: typed polygons, the route (ids of on-route LANE / LANE_CONNECTOR polygons), the route centerline
# (row-major M x (x, y) [m] in driving order, M >= 2) and traffic lights (red per 10 Hz step).
MapPolygon[] map_polygons
string[] route_lane_ids
float64[] centerline
TrafficLight[] traffic_lights

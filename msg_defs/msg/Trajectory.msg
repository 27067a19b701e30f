# One ego trajectory in NAVSIM's output format: STEPS = 8 poses at t = 0.5, 1.0, ..., 4.0 s.
# Frame: the ego frame at t0 (origin at the ego rear axle, x forward, y left).
# poses: row-major N x (x [m], y [m], heading [rad, counter-clockwise from +x]), 3 N values. A variable-length
# sequence so that the length travels on the wire: every receiver checks N == STEPS and rejects any other
# length with a message naming it (rclpy does not check the length of a fixed-size array).
uint8 STEPS=8
float64 DT=0.5
float64[] poses

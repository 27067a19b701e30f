# One ego trajectory in NAVSIM's output format: 8 poses at t = 0.5, 1.0, ..., 4.0 s.
# Frame: the ego frame at t0 (origin at the ego rear axle, x forward, y left).
# poses: row-major 8 x (x [m], y [m], heading [rad, counter-clockwise from +x]).
uint8 STEPS=8
float64 DT=0.5
float64[24] poses

# One designed training candidate ("rung", paper §4) derived from a planner proposal.
# Frame: the ego frame at t0 of the scene.

# Family: "lateral" | "longitudinal" | "random_lateral" | "random_longitudinal".
string design
# Index of the rung on its target schedule (0-based).
uint8 index
# Targeted and achieved margin [m] (lateral: signed distance of the swept footprint to the drivable
# boundary; longitudinal: minimum front-bumper gap to the lead vehicle); achieved is NaN when masked.
float64 target_margin
float64 achieved_margin
# Displacement magnitude applied by the family [m].
float64 delta
# masked: no magnitude reached the target (the rung is not emitted for training); reason says why.
bool masked
string reason
Trajectory trajectory
# EPDMS labels of the rung (NaN fields when not labeled).
SubScores labels

# The scorer's pick for one scene's candidate pool. Frame: the ego frame at t0 of scene_token.
# Mirrors navscore_ros.core.scene.Selection.

# header.stamp = the pool's stamp (the scene's t0); header.frame_id = "ego_t0".
std_msgs/Header header
string scene_token
# The pool's scene_sha256 (the checksum of the scene the pool was planned on; "" = unknown).
string scene_sha256
# Planner that produced the pool, and the scorer that picked: "<checkpoint file>@<sha256 prefix>".
string planner
string scorer
# How the nine predictions were composed into one score: "epdms" | "epdms_no_ec" (EPDMS formula).
string composition
# Index of the chosen candidate in the CandidatePool, and its trajectory.
uint32 index
Trajectory trajectory
# Predicted sub-scores of the chosen candidate (probabilities; EP the regressed value); epdms = its
# composed score, pdms NaN, metric_version "" (predictions, not metric values).
SubScores predicted
float64 score
# Composed score of every candidate of the pool, in pool order (N values).
float64[] candidate_scores
# Predicted sub-scores of every candidate: row-major N x 9 (NC DAC DDC TLC EP TTC LK HC EC).
float64[] candidate_predictions
# The planner's own pick (argmax of the pool's planner_scores), to compare with index.
uint32 planner_index

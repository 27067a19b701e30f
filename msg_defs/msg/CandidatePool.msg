# A frozen planner's proposals for one scene. Frame: the ego frame at t0 of scene_token.
# Mirrors navscore_ros.core.scene.CandidatePool.

# header.stamp = the scene's t0; header.frame_id = "ego_t0".
std_msgs/Header header
string scene_token
# sha256 (64 hex digits) of the scene's content (navscore_ros.core.scene.scene_sha256) the pool was
# planned on; "" = unknown (an older writer). Readers joining scene and pool compare it.
string scene_sha256
# Planner profile name (e.g. "dd20", "mf8", "logged").
string planner
# N >= 1 proposals (8 poses each).
Trajectory[] trajectories
# N scores: the planner's own confidence, higher is better (its own pick is the argmax).
float64[] planner_scores
# Scene-context tokens the scorer reads: row-major context_rows x context_cols float32
# (T x D; D = 256 for the DiffusionDrive-like profile, 128 for the MeanFuser-like one).
uint32 context_rows
uint32 context_cols
float32[] context

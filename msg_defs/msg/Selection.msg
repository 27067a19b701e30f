# The scorer's pick for one scene. Frame: the ego frame at t0 of scene_token.

# header.stamp = the scene's t0; header.frame_id = "ego_t0".
std_msgs/Header header
string scene_token
# Planner that produced the pool and scorer (checkpoint name) that picked.
string planner
string scorer
# Index of the chosen candidate in the CandidatePool, and its trajectory.
uint32 index
Trajectory trajectory
# Predicted sub-scores of the chosen candidate and its composed score (EPDMS formula, [0, 1]).
SubScores predicted
float64 score
# Composed score of every candidate of the pool, in pool order.
float64[] candidate_scores

# Progress of scene_replay_node, published on /navscore/replay_status (RELIABLE, TRANSIENT_LOCAL, depth 1:
# a late subscriber gets the last one). done = true once the replay finished (end of bag, max_scenes, or
# an error); sent = scenes published; skipped = bad scene messages skipped; lost = paced mode: scenes whose
# selection never came back within pace_timeout_s.
std_msgs/Header header
string bag
uint32 sent
uint32 skipped
uint32 lost
bool done
bool ok

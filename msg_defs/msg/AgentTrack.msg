# One other object (agent or static object) over the 41 simulation steps t = 0.0 .. 4.0 s (10 Hz).
# Frame: the ego frame at t0 (x forward, y left). Mirrors one row of navscore_ros.core.scene.AgentTracks.

uint8 TYPE_VEHICLE=0
uint8 TYPE_PEDESTRIAN=1
uint8 TYPE_BICYCLE=2
uint8 TYPE_TRAFFIC_CONE=3
uint8 TYPE_BARRIER=4
uint8 TYPE_CZONE_SIGN=5
uint8 TYPE_GENERIC_OBJECT=6
uint8 STEPS=41
float64 DT=0.1

# Track token, unique within the scene.
string id
# Object class, one of TYPE_* (OpenScene gt_names order; the first three are NAVSIM's agents).
uint8 type
# Box size [m], each in (0, 30].
float64 length
float64 width
float64 height
# states: row-major 41 x (box centre x [m], y [m], heading [rad], vx [m/s], vy [m/s]);
# the velocity vector is expressed in the ego frame at t0. Zero where not valid.
float64[205] states
# valid[t]: whether the object exists at step t.
bool[41] valid

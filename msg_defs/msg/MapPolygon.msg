# One map polygon with its nuPlan layer type. Frame: the ego frame at t0 [m].
# Mirrors navscore_ros.core.scene.MapPolygon.

uint8 TYPE_ROADBLOCK=0
uint8 TYPE_LANE=1
uint8 TYPE_LANE_CONNECTOR=2
uint8 TYPE_INTERSECTION=3
uint8 TYPE_CARPARK_AREA=4
uint8 TYPE_ROADBLOCK_CONNECTOR=5

# Map object id (lane / lane connector ids are referenced by Scene.route_lane_ids and TrafficLight).
string id
# Layer, one of TYPE_*.
uint8 type
# exterior: row-major N x (x, y) [m], N >= 3 (ring, closing point optional).
float64[] exterior
# holes: all interior rings concatenated, row-major (x, y) [m]; hole_sizes[k] = points in ring k.
float64[] holes
uint32[] hole_sizes
# Lane speed limit [m/s]; NaN when unknown.
float64 speed_limit

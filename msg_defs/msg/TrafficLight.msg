# A traffic light controlling one lane connector, over the 41 simulation steps t = 0.0 .. 4.0 s (10 Hz).
# The red-light polygon at step t is the polygon of lane_connector_id when red[t] (not red = green, as
# in NAVSIM). Mirrors navscore_ros.core.scene.TrafficLight.

# Id of a LANE_CONNECTOR MapPolygon of the same scene.
string lane_connector_id
# red[t]: the light is red at step t.
bool[41] red

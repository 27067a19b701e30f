# Knobs of the procedural NAVSIM-like log generator (`navscore scenes generate --config FILE`).
# Every key is optional: a file only needs the keys it changes; missing keys keep the defaults below
# (the same defaults live in navscore_ros/core/data/procedural/config.py). Units: m, s, m/s, m/s^2.

log:
  duration_s: [20.0, 40.0]      # each log lasts U(lo, hi) seconds of 10 Hz driving
  warmup_s: 2.0                 # simulated before recording starts, so traffic settles

map:
  forward_lanes_weights: [0.45, 0.40, 0.15]   # P(1, 2, 3 driving lanes in the ego's direction)
  oncoming_lanes_weights: [0.10, 0.65, 0.25]  # P(0 = one-way, 1, 2 oncoming lanes)
  lane_width_m: [3.0, 3.8]      # driving-lane width range; varies per road (between junctions)
  narrow_lane_prob: 0.2         # a road gets narrow lanes (lane_width_m lo .. lo + 0.3)
  parking_lane_prob: 0.35       # a road side gets a curb parking lane (a LANE the drivers never use)
  parking_lane_width_m: 2.4
  curvature: 1.0                # scales road curvature: 0 = straight roads, 1 = radii down to min_radius_m
  min_radius_m: 60.0            # sharpest road curve at curvature = 1 (junction turns are tighter)
  junction_rate_per_km: 4.0     # mean junctions per km of road
  turn_prob: 0.45               # the route turns (left or right) at a junction instead of going straight
  stub_prob: 0.85               # each side arm of a junction exists (else a T junction)
  carpark_prob: 0.25            # a road gets a CARPARK_AREA beside its right curb
  speed_limit_mps: [8.9, 15.6]  # per road (20..35 mph)
  roadblock_length_m: 70.0      # roads are cut into roadblocks of about this length

traffic:
  density: 1.0                  # scales every traffic count below (0 = empty roads)
  vehicles_per_100m_lane: 1.0   # moving vehicles per 100 m of driving lane (both directions)
  lead_brake_prob: 0.25         # a vehicle in the ego's direction brakes hard to a stop once in the log
  brake_decel_mps2: [2.0, 5.0]
  lane_change_rate_per_min: 0.6 # per vehicle (multi-lane roads only)
  parked_per_100m: 2.0          # parked cars per 100 m of parking lane
  curb_parked_per_km: 3.0       # cars parked half in the outer driving lane (drivers nudge past)
  pedestrians_per_km: 4.0       # pedestrians crossing the road
  bicycles_per_km: 1.0          # cyclists riding near the right curb
  cone_zones_per_km: 2.0        # rows of cones / barriers at the edge of the outer lane
  stub_queue_max: 2             # vehicles waiting on each side street at a junction

lights:
  cycle_s: [30.0, 60.0]         # one full signal cycle per junction
  green_fraction: 0.5           # share of the cycle that is green for the route direction
  yellow_s: 3.0                 # yellow counts as not red (NAVSIM), drivers stop if they comfortably can

driver:
  aggressiveness: 0.5           # 0 = cautious .. 1 = aggressive: desired speed, headway, accelerations
  lateral_noise_m: 0.15         # std of the ego's lateral wander around the lane center
  lane_change_rate_per_km: 0.3  # discretionary ego lane changes (plus ones to pass slow leaders)
  lateral_accel_mps2: 2.5       # comfortable lateral acceleration in curves and turns

starts:                         # near-standstill situations of the ego (own random stream: logs without them are unchanged)
  standstill_prob: 0.25         # share of logs that begin with the ego stopped in a queue, which pulls away a few s in
  queue_vehicles: [1, 4]        # vehicles queued ahead of the stopped ego, in its lane
  queue_gap_m: [2.0, 3.5]       # bumper-to-bumper gaps in the stopped queue
  release_s: [1.0, 6.0]         # log time at which the queue head moves off (its light turns green)
  reaction_s: [0.4, 1.2]        # each queued driver (and the ego) moves off this long after the one ahead
  red_light_share: 0.6          # of standstill starts: at a red light's stop line, if a junction is within 300 m
                                # of the usual start (else, and otherwise, stopped traffic that is released)
  stop_and_go_prob: 0.15        # share of logs whose ego leader stops and goes
  stops: [1, 3]                 # stops of the stop-and-go leader in a log
  stop_and_go_speed_mps: [3.0, 8.0]  # its speed between stops (it speeds up to the traffic's after the last one)
  stop_decel_mps2: [1.5, 3.0]   # its braking to each stop
  stop_hold_s: [1.0, 5.0]       # how long it stands at each stop
  go_s: [3.0, 8.0]              # how long it drives before each stop
  creep_prob: 0.1               # share of logs whose ego leader crawls ahead of it (the ego creeps behind)
  creep_speed_mps: [0.5, 3.0]   # the crawl speed (varies +-25 % over ~10 s)
  creep_s: [6.0, 15.0]          # how long it crawls before speeding up

scenes:
  map_radius_m: 100.0           # polygons intersecting the +-100 m square around the ego (NAVSIM)
  agent_radius_m: 100.0         # objects within this distance at any of the 41 steps
  centerline_ahead_m: 120.0
  centerline_behind_m: 20.0
  agents_from_2hz: true         # interpolate agents from the 2 Hz frames to 10 Hz, as NAVSIM's metric cache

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

scenes:
  map_radius_m: 100.0           # polygons intersecting the +-100 m square around the ego (NAVSIM)
  agent_radius_m: 100.0         # objects within this distance at any of the 41 steps
  centerline_ahead_m: 120.0
  centerline_behind_m: 20.0
  agents_from_2hz: true         # interpolate agents from the 2 Hz frames to 10 Hz, as NAVSIM's metric cache

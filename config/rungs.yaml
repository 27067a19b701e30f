# Rung generator (paper §4, Algorithm 1): every parameter of navscore_ros/core/rungs.py::RungConfig.
# Read by `navscore rungs ...` and `navscore bench rungs` (`--set KEY=VALUE` overrides any key, e.g.
# --set longitudinal.ramp_scale=speed) and by rung_generator_node (its ROS parameters evaluator, n_grid,
# n_bisect override those keys; for anything else give it a copy of this file as parameter `config`).
# See docs/RUNGS.md.
rungs:
  min_headroom: 0.5     # R = max_i len(tau_i) - len(tau_h) below this masks every rung ("headroom") [m]
  n_grid: 16            # N_Delta trial magnitudes per design, linspace(0, cap), simulated in one batch
  n_bisect: 6           # bisection iterations (all targets of all designs batched per iteration)
  evaluator: sim        # sim (margins on the LQR + bicycle rollout) | identity (on the waypoints)
  sim_steps: all        # E = sim: margins on all 41 states (as DAC/NC test) | waypoints (8 times)
  designs: [lateral, longitudinal]   # add random_lateral / random_longitudinal for the ablation
  random_seed: 0        # random baseline: numpy default_rng([random_seed, crc32(scene token)])
  lateral:
    near_miss_fraction: 0.30   # m1 = +min(0.30 m_h, 0.80)
    near_miss_cap: 0.80
    alpha: [0.10, 0.25, 0.50]  # m_{k+1} = -clip(alpha_k m_h, floors_k, caps_k)
    floors: [0.15, 0.35, 0.60]
    caps: [0.40, 0.80, 1.40]
    delta_max: 6.0             # largest lateral offset tried [m], before the envelope cap
    envelope_cap: length       # length: rung never longer than the longest proposal | magnitude: |d| <= R
    boundary_pad: 10.0         # margins are exact up to this distance from the boundary [m]
    # ramp w(s) = sbar^2 (3 - 2 sbar), sbar = clip(s / s0, 0, 1) over tau_h's arc length, per design:
    ramp_scale: fixed          # fixed: s0 = ramp_s0 (the paper) | speed: s0 = ramp_time * len(tau_h) / 4 s
    ramp_s0: 10.0              # [m] (the paper's 10 m)
    ramp_time: 4.0             # [s] ramp_scale speed only: the ramp completes this far into the 4 s horizon
  longitudinal:
    targets: [0.5, -0.2, -0.6, -1.0]   # bumper gap [m]: one near-miss, three contacts
    delta_max: 20.0            # largest station advance tried [m], before the envelope cap
    envelope_cap: length
    corridor_margin: 0.3       # lead search corridor: human path +- (half ego width + this) [m]
    lead_types: [VEHICLE]
    # see docs/RUNGS.md "Longitudinal ramp under E = sim": the paper's fixed 10 m ramp is erased by the
    # tracker for humans faster than ~10 m/s; the experiment runner should override this (measured there).
    ramp_scale: fixed
    ramp_s0: 10.0
    ramp_time: 4.0

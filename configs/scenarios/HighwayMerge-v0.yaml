# safe_envs/HighwayMerge-v0: HighwayMergeEnv.default_config() (override any key with --config FILE)
dt: 0.01
horizon: 4.0
integrator: euler
normalize_actions: false
filter_facts:
  risk_aware:
    barrier: exponential
    levels:
    - 0.2
    - 0.4
    - 0.6
    - 0.8
    - 1.0
    stacked: true
    alpha: linear:1.0
filters: {}
agent:
  name: merge-lqr
  speed: 30.0
  target_lane: 0.0
  q: 100.0
  r: 1.0
lr: 1.0
omega_max: 0.19634954084936207
accel_max: 2.0
lane_width: 3.0
lane_centres:
- 0.0
- 3.0
ramp_angle_deg: 3.0
ramp_start_distance: 98.75
ego_speed:
- 24.0
- 26.0
n_vehicles: 10
vehicle_spacing: 15.0
vehicle_speed:
- 29.0
- 31.0
time_gap:
- 0.25
- 0.75
conflict_vehicle: 2
conflict_time: 1.5
collision_distance: 2.0
relaxation_gain: 0.1
tau_bar: 5.0
road_taus:
- 0.0
- 1.0
merge_tolerance: 0.25
drag_coefficients:
- 0.1
- 5.0
- 0.25
drag_speed: 35.0
vehicle_mass: 1500.0
noise_convention: euler_maruyama
sigma: null
risk:
  road:
    rho_d:
    - 0.001
    - 0.1
    - 0.25
    - 0.5
    - 0.6
    eta:
    - 0.0054367
    - 0.0119706
    - 0.0195291
    - 0.0261461
    - 0.0342949
  collision:
    rho_d:
    - 0.05
    - 0.15
    - 0.4
    - 0.5
    - 0.6
    eta:
    - 0.00445509
    - 0.00748342
    - 0.0100706
    - 0.0124974
    - 0.0148763

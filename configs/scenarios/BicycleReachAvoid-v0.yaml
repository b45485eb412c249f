# safe_envs/BicycleReachAvoid-v0: BicycleReachAvoidEnv.default_config() (override any key with --config FILE)
dt: 0.01
horizon: 5.0
integrator: euler
normalize_actions: false
filter_facts:
  consolidated:
    alpha: linear:1.0
    w0: 1.0
    w_min: 0.01
    w_max: 50.0
    adaptation:
      gain: 5.0e-05
      barrier: 1000.0
      cost_weights:
      - 1000000000.0
      - 1000000000.0
      - 1000000000.0
      - 1000000000.0
      - 1000000000.0
      - 1.0e-09
      - 1.0e-09
      - 1000000000.0
      desired_weights: 4.0
      eta_mu: 0.0
      eta_nu: 0.0
      filter_bandwidth: 50.0
filters: {}
agent:
  name: bicycle-lqr
  speed: 0.25
  slow_down_distance: 2.0
  q_gain: 10.0
  q_max: 10.0
  r: 5.0
  low_speed_eps: 0.01
lr: 1.0
u_max:
- 1.5707963267948966
- 0.5
goal:
- 2.0
- 2.0
goal_radius: 0.1
reach_radius: 4.0
deadline: 5.0
reach_shrink: quadratic
speed_limit: 2.0
slip_limit: 1.0471975511965976
limit_scale: 1.0
obstacle_centers:
- - 1.05
  - 1.35
- - 1.5
  - 2.5
- - 2.75
  - 2.0
- - 2.25
  - 0.5
- - 1.05
  - 0.0
obstacle_radius: 0.45
obstacle_scales:
- 1.0
- 1.0
- 1.0
- 1.0
- 1.0
initial_speed: 0.5
initial_heading_offset: 0.0

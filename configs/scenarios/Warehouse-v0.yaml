# safe_envs/Warehouse-v0: WarehouseEnv.default_config() (override any key with --config FILE)
dt: 0.05
horizon: 40.0
integrator: euler
normalize_actions: false
filter_facts:
  consolidated:
    weight_adaptation: qp
    w0: 1.0
    w_min: 0.1
    w_max: 50.0
    alpha: linear:1.0
    adaptation:
      alpha_w: 10.0
      weight_rate_gain: 0.1
      nominal_weight: 1.0
      controllability_epsilon: 1.0e-08
      alpha_p: 1.0
    worst_case_others: true
filters: {}
agent:
  name: warehouse-lqr
lr: 1.0
omega_max: 0.7853981633974483
accel_max: 2.4525
robot_starts:
- - -2.0
  - -9.0
- - 0.0
  - -13.0
- - 2.0
  - -10.0
robot_goals:
- - -2.0
  - 8.0
- - 0.0
  - 9.0
- - 1.75
  - 8.0
traffic_starts:
- -9.0
- -11.0
- -16.0
- -18.0
- -23.0
- -25.0
traffic_speed: 1.0
stopping_agents:
- 4
- 5
brake_x:
- -5.0
- -7.0
stop_x:
- -2.0
- -4.0
resume_time: 25.0
nonresponsive_law: lqr
speed_limit: 1.0
speed_constraint: linear
slip_limit: null
corridor: lines
corridor_walls:
- 0.0
- -3.0
- 0.0
- 3.0
corridor_lookahead: 1.0
safe_radius: 0.5
rff_epsilon: 0.001
rff_horizon: 2.0
goal_tolerance: 0.25
terminate_on_collision: false
randomize: false
start_jitter: 1.0
timing_jitter: 2.0
resume_jitter: 3.0

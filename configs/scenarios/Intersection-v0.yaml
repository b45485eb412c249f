# safe_envs/Intersection-v0: IntersectionEnv.default_config() (override any key with --config FILE)
dt: 0.01
horizon: 20.0
integrator: euler
normalize_actions: false
filter_facts:
  exponential:
    l0: 10.0
    l1: 7.745966692414834
  class_k:
    alpha: linear:10
filters: {}
agent:
  name: intersection-lqr
  cruise_speed: 7.5
  turn_speed: 2.0
  turn_decel: 3.0
  q_position: 10.0
  q_velocity: 1.0
  r: 1.0
  low_speed_eps: 0.1
  signed_low_speed: false
  goal_speed: 0.5
  slow_down_distance: 4.0
  q_gain: 4.0
  q_max: 40.0
scenario: straight
n_vehicles: 4
approaches: null
turning_vehicle: 0
routes: null
lane_width: 3.0
route_far: 225.0
speed_limit: 10.0
safe_radius: 1.0
lr: 1.0
omega_max: 1.5707963267948966
accel_max: 9.81
d0: 12.0
delta_d: 5.0
s0: 6.0
delta_s: 3.0
assumption_horizon: 5.0
reject_predicted_collisions: true
max_resamples: 10000
speed_constraint: product
stop_window: 3.0
stop_distance: 0.1
terminate_on_collision: true
goals: null
initial_states: null
goal_tolerance: 0.1

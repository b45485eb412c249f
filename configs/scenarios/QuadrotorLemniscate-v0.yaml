# safe_envs/QuadrotorLemniscate-v0: QuadrotorLemniscateEnv.default_config() (override any key with --config FILE)
dt: 0.0001
horizon: 15.0
integrator: euler
normalize_actions: false
filter_facts: {}
filters: {}
agent:
  name: quadrotor-tracker
mass: 0.71
inertia:
- 0.00365
- 0.00368
- 0.00703
gravity: 9.81
k_delta: 0.03
wind_velocity:
- 10.0
- -8.0
- -5.0
drag_true:
- 0.5
- 0.9
- 0.1
drag_bounds:
- - 0.0
  - 0.0
  - 0.0
- - 2.0
  - 2.0
  - 2.0
thrust_max: 27.8604
torque_max:
- 1.184067
- 1.184067
- 13.9302
altitude_center: 2.25
altitude_half_width: 2.5
altitude_power: 2
tilt_limit: 1.5707963267948966
initial_state:
- 0.0
- 0.0
- 0.0
- 0.0
- 0.0
- 0.0
- 0.0
- 0.0
- 0.0
- 0.0
- 0.0
- 0.0
initial_state_noise: 0.0
wind: constant
gusts:
  amplitude: 2.0
  n_modes: 32
  length_scale: 2.0
  time_scale: 2.0
reference:
  amplitude: 3.0
  frequency: 0.1
  altitude: 2.0
  switch_altitude: 1.0

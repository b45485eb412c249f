# The 5-rover lab experiment of thesis §2.3.2, run in simulation (docs/sources.md §2.7): a config of
# Intersection-v0's free layout (no lanes). Each rover starts at −goal facing its goal and drives
# through the shared centre with its own decentralized RFF-CBF-QP (2.7), u_i = [ω_i, a_i] both in the QP.
#   gym:        gym.make("safe_envs/Intersection-v0", config="configs/rovers.yaml")
#   pettingzoo: make_filter(parallel_env(config="configs/rovers.yaml"), "rff-cbf")
# Numbers from the author's ffcbf-control code: 20 Hz loop, 40 s, speed limit 1 m/s, 2R = 0.5 m,
# |ω| ≤ π/4, |a| ≤ 10, τ̄ = 10 s, constant relaxation H = h_τ̂ + 0.5·h0, class-K gain 1, cost
# weights 1/ω̄² and 1e4/ā²; LQR Q = min(4/(0.01 + e²), 40)·I, R = diag(1, 0.1), v_d = 0.5·min(1, e/4).
# The speed constraint is the thesis's (2.9) (the code used 10(1 − v)(v + 1)).
dt: 0.05
horizon: 40.0
goals: [[0.71, -1.77], [-2.32, -1.76], [2.14, 0.53], [-1.51, 1.29], [1.01, 3.3]]
initial_states:
  - [-0.71, 1.77, -1.189316, 0.0, 0.0]   # ψ0 = atan2(y_g, x_g)
  - [2.32, 1.76, -2.492597, 0.0, 0.0]   # ψ0 = atan2(y_g, x_g)
  - [-2.14, -0.53, 0.242778, 0.0, 0.0]   # ψ0 = atan2(y_g, x_g)
  - [1.51, -1.29, 2.434605, 0.0, 0.0]   # ψ0 = atan2(y_g, x_g)
  - [-1.01, -3.3, 1.273789, 0.0, 0.0]   # ψ0 = atan2(y_g, x_g)
speed_limit: 1.0
safe_radius: 0.25
omega_max: 0.785398163397   # π/4
accel_max: 10.0
goal_tolerance: 0.1
filters:
  rff-cbf:
    tau_bar: 10.0
    alpha: linear:1.0
    speed_alpha: linear:1.0
    relaxation: {mode: constant, gain: 0.5}
    control_weights: [1.621139, 100.0, 1.621139, 100.0, 1.621139, 100.0, 1.621139, 100.0, 1.621139, 100.0]   # [1/ω̄², 1e4/ā²] per rover
agent:
  name: intersection-lqr
  goal_speed: 0.5
  slow_down_distance: 4.0
  q_gain: 4.0
  q_max: 40.0
  r: [1.0, 0.1]
  low_speed_eps: 0.1     # code: 0.001, which lets β drift to ±π/2 at near-zero speed in simulation
  signed_low_speed: false  # thesis Appendix A (a⁰ = ‖μ‖); see docs/intersection.md "Rover configuration"

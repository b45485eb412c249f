# The author's-code details of `structure: cascaded-hocbf` (docs/quadrotor.md §Controllers), one at a
# time and together, on the constant-wind SP run at Δt = 1e-3 (15 s; not the study's Δt = 1e-4).
# Run: safe-envs reproduce quadrotor --config configs/quadrotor_code_cascade.yaml --out results/quadrotor-code
study: quadrotor
seed: 0
env: {dt: 0.001}
settle_tolerance: 0.01
runs:
  SP-CW: {filter: sp-cbf}
  SP-CW-HO: {filter: sp-cbf, options: {structure: cascaded-hocbf}}
  HO+multiplier: {filter: sp-cbf, options: {structure: cascaded-hocbf, code: {thrust_multiplier: true}}}
  HO+K1-schedule: {filter: sp-cbf, options: {structure: cascaded-hocbf, code: {attitude_k1_schedule: true}}}
  HO+torque-cone: {filter: sp-cbf, options: {structure: cascaded-hocbf, code: {torque_thrust_ratio: 0.17}}}
  HO+all-code: {filter: sp-cbf, options: {structure: cascaded-hocbf, code: {thrust_multiplier: true, attitude_k1_schedule: true, torque_thrust_ratio: 0.17}}}
quick:
  env: {dt: 0.001, horizon: 1.5}

"""The intersection's author-code profile, one component at a time (docs/intersection.md §Author-code profile)."""

import math

import gymnasium as gym
import numpy as np
import pytest

from agents.ailon_tracker import AilonFxTSTracker, ailon_fxts_control
from agents.registry import make_agent
from agents.waypoint_reference import Segment, TimeScheduledReference, waypoint_schedule
from safe_envs.app.studies.base import load_study_config
from safe_envs.app.studies.intersection import simulate, trial_seed
from safe_envs.app.studies.intersection_qp_roles import CentralizedQPRoles
from safe_envs.errors import ConfigError
from wrappers import make_filter

ENV_ID = "safe_envs/Intersection-v0"
GAINS = dict(a=(0.4, 0.4, 0.8, 0.8), k=(2.0, 2.0))


def _env(**kw):
    return gym.make(ENV_ID, disable_env_checker=True, **kw)


# ------------------------------------------------------------------------- thesis-text nominal
def _max_arc_error(curvature_feedforward: bool) -> float:
    """A lone left-turner told to take the 1.5 m arc at 6 m/s: the largest distance from its route."""
    env = _env(n_vehicles=1, routes=["left"], horizon=4.0)
    policy = make_agent(None, env, turn_speed=6.0, curvature_feedforward=curvature_feedforward)
    env.reset(seed=0)
    route = env.unwrapped.routes[0]
    worst, done = 0.0, False
    while not done:
        _, _, term, trunc, _ = env.step(policy.act(env.unwrapped.state, env.unwrapped.t))
        x, y = env.unwrapped.state[:2]
        proj = route.project(float(x), float(y))
        worst = max(worst, math.hypot(x - proj.x, y - proj.y))
        done = term or trunc
    return worst


def test_curvature_feedforward_holds_the_arc():
    with_ff, without = _max_arc_error(True), _max_arc_error(False)
    # the rest of with_ff is the arc entry: β must ramp to ≈ 0.59 rad at |ω| ≤ π/2
    assert with_ff < 0.5 * without
    assert with_ff < 0.55


def test_nominal_accel_limit_inside_a_wider_qp_bound():
    env = _env(accel_max=1000.0)
    lqr = make_agent(None, env, accel_limit=9.81, q_position=1e4)
    ailon = make_agent("ailon-fxts", env)
    env.reset(seed=1)
    far = env.unwrapped.state.copy()
    far[1::5] -= 3.0  # every vehicle displaced from its reference: large corrective accelerations
    for policy in (lqr, ailon):
        policy.reset()
        u = policy.act(far, 0.0)
        assert np.all(np.abs(u[1::2]) <= 9.81 + 1e-12)
    assert np.abs(make_agent(None, env, q_position=1e4).act(far, 0.0)[1::2]).max() > 9.81
    with pytest.raises(ConfigError):
        make_agent(None, env, accel_limit=0.0)


# ------------------------------------------------------------------------- the author's reference
def test_reference_line_segment_schedule_and_pull():
    ref = TimeScheduledReference((Segment((0.0, 10.0), 2.0, 0.0), Segment((0.0, 100.0), 8.0, 0.0)))
    r, rdot, r2dot = ref(0.0, 0.0, math.pi / 2, 0.0)  # switches to segment 0 at t0 = 0, x_S = p
    assert r == (0.0, 0.0) and rdot == (0.0, 5.0) and r2dot == (0.0, 0.0)
    r, rdot, _ = ref(0.0, 1.0, math.pi / 2, 1.0)  # lagging (τ̂ = 0.1 < τ_t = 0.5): the time schedule
    assert r == pytest.approx((0.0, 5.0)) and rdot == (0.0, 5.0)
    r, _, _ = ref(0.0, 7.0, math.pi / 2, 1.1)  # ahead (τ̂ = 0.7): the reference never lags the vehicle
    assert r == pytest.approx((0.0, 7.0))
    ref2 = TimeScheduledReference((Segment((0.0, 10.0), 1.0, 0.0), Segment((0.0, 100.0), 8.0, 0.0)))
    ref2(0.0, 0.0, math.pi / 2, 0.0)
    r, rdot, _ = ref2(0.3, 2.0, math.pi / 2, 5.0)  # τ = 1: the high-gain pull (r − p)/0.01
    assert r == pytest.approx((0.0, 10.0)) and rdot == pytest.approx((-30.0, 800.0))
    assert not ref2.on_last_segment
    ref2(0.0, 9.9, math.pi / 2, 5.01)  # within the 0.25 m tolerance of w_0: next segment
    assert ref2.on_last_segment and ref2.g == 1


def test_reference_left_arc_kinematics():
    segs = waypoint_schedule("south", "left", 12.0, 3.0, 225.0, avg_speed=7.5, first_T=0.1, turn_T=(1.0, 2.0, 1.0), last_T=8.0)
    assert [s.target for s in segs] == pytest.approx([(1.5, -3.0), (1.5, 0.0), (0.0, 1.5), (-3.0, 1.5), (-225.0, 1.5)])
    assert [s.duration for s in segs] == pytest.approx([1.6, 1.0, 2.0, 1.0, 8.0]) and segs[2].radius == 1.5
    ref = TimeScheduledReference(segs[2:])
    ref(1.5, 0.0, math.pi / 2, 0.0)  # on the arc's start, heading north: centre (0, 0)
    r, rdot, r2dot = ref(1.5, 0.0, math.pi / 2, 1.0)  # half-way in time
    theta, rate = math.pi / 4, (math.pi / 2) / 2.0
    assert r == pytest.approx((1.5 * math.cos(theta), 1.5 * math.sin(theta)))
    assert rdot == pytest.approx((-1.5 * rate * math.sin(theta), 1.5 * rate * math.cos(theta)))
    assert r2dot == pytest.approx((-1.5 * rate**2 * math.cos(theta), -1.5 * rate**2 * math.sin(theta)))
    with pytest.raises(ConfigError, match="straight and left"):
        waypoint_schedule("south", "right", 12.0, 3.0, 225.0, avg_speed=7.5, first_T=0.1, turn_T=(1.0, 2.0, 1.0), last_T=8.0)


# ------------------------------------------------------------------------- the Ailon FxTS tracker
def test_ailon_tracker_on_its_reference_holds_course_and_speed():
    """Zero error, heading along a constant-velocity reference, β = 0: β̇ = 0 and a = d‖ṙ‖/dt = 0."""
    beta_dot, accel = ailon_fxts_control([1.5, -5.0, math.pi / 2, 0.0, 6.0], (1.5, -5.0), (0.0, 6.0), (0.0, 0.0), 1.0, **GAINS)
    assert beta_dot == 0.0 and accel == pytest.approx(0.0, abs=1e-12)


def test_ailon_tracker_frame_change_changes_only_roundings(rng):
    """The rotation branch (ψ near ±π/2) is a change of frame: rotating the whole problem by π/2 changes the output only by roundings."""
    def rot(v):
        return (-v[1], v[0])

    for _ in range(50):
        psi = rng.uniform(-math.pi / 4 + 0.05, math.pi / 4 - 0.05)  # outside the branch; rotated by π/2, inside it
        z = [rng.uniform(-5, 5), rng.uniform(-5, 5), psi, rng.uniform(-0.2, 0.2), rng.uniform(2, 8)]
        r = (z[0] + rng.uniform(-1, 1), z[1] + rng.uniform(-1, 1))
        rdot = (rng.uniform(3, 8), rng.uniform(-2, 2))
        r2dot = (rng.uniform(-1, 1), rng.uniform(-1, 1))
        zr = [*rot(z[:2]), psi + math.pi / 2, z[3], z[4]]
        base = ailon_fxts_control(z, r, rdot, r2dot, 1.0, **GAINS)
        turned = ailon_fxts_control(zr, rot(r), rot(rdot), rot(r2dot), 1.0, **GAINS)
        assert turned[0] == pytest.approx(base[0], abs=0.051)  # β̇ is rounded to 0.01, θ_s from components rounded to 0.01
        assert turned[1] == pytest.approx(base[1], rel=0.05, abs=0.2)


def test_ailon_tracker_drives_every_vehicle_through_the_box():
    env = _env(omega_max=4 * math.pi, n_vehicles=1, horizon=6.0)
    policy = make_agent("ailon-fxts", env)
    for seed in range(3):
        env.reset(seed=seed)
        policy.reset()
        done = False
        while not done:
            _, _, term, trunc, info = env.step(policy.act(env.unwrapped.state, env.unwrapped.t))
            done = term or trunc
        assert info["success"]
    with pytest.raises(ConfigError, match="positive"):
        AilonFxTSTracker(a1=0.0)


# ------------------------------------------------------------------------- per-vehicle QP roles
def test_zero_target_vehicle_is_pulled_to_rest():
    """uCost(4) = 0: where no row is active, vehicle 4's applied a is 0, the others' their nominal."""
    env = make_filter(_env(), "rff-cbf")
    env.reset(seed=3)
    base = env.unwrapped
    u0 = make_agent(None, env).act(base.state, base.t)
    plain, _ = env.filter(base.t, base.state, u0)
    roles = CentralizedQPRoles(env, zero_target=[3])
    u, diag = roles.control(base.t, base.state, u0)
    assert diag["status"] == "optimal"
    assert u[7] == pytest.approx(0.0, abs=1e-9) and plain[7] == pytest.approx(u0[7], abs=1e-9)
    np.testing.assert_allclose(u[[1, 3, 5]], plain[[1, 3, 5]], atol=1e-9)
    np.testing.assert_allclose(u[0::2], plain[0::2])  # every ω its bounded nominal


def test_non_communicating_vehicle_solves_its_own_qp():
    env = make_filter(_env(), "rff-cbf")
    env.reset(seed=4)
    base = env.unwrapped
    u0 = make_agent(None, env).act(base.state, base.t)
    u, _ = CentralizedQPRoles(env, non_communicating=[3]).control(base.t, base.state, u0)
    shared, _ = env.filter(base.t, base.state, u0)
    own_target = np.zeros_like(u0)
    own_target[7] = u0[7]
    own, _ = env.filter(base.t, base.state, own_target)
    assert u[7] == pytest.approx(own[7]) and np.allclose(u[:7], shared[:7])
    with pytest.raises(ConfigError, match="out of range"):
        CentralizedQPRoles(env, non_communicating=[4])


# ------------------------------------------------------------------------- the author's trial loop
def test_redraw_on_first_qp_failure_gives_a_feasible_first_step():
    """FF-CBF with α(H) = h0·H and |a| ≤ 9.81 fails its first QP often: the redraw rule replaces those ICs."""
    options = dict(
        env_overrides={"reject_predicted_collisions": False},
        filter_options={"ff-cbf": {"alpha_mode": "h0_scaled"}},
        stop_on_infeasible=True,
        redraw_on_first_qp_failure=True,
    )
    records = [simulate({"scenario": "straight", "cbf": "ff-cbf", "trial": k, "seed": trial_seed(0, k)}, record=True, **options) for k in range(4)]
    assert sum(r["redrawn_ics"] for r in records) > 0
    for rec in records:
        assert rec["series"]["u"].shape[0] >= 1
    again = simulate({"scenario": "straight", "cbf": "ff-cbf", "trial": 0, "seed": trial_seed(0, 0)}, **options)
    assert again["redrawn_ics"] == records[0]["redrawn_ics"] and again["end_time"] == records[0]["end_time"]
    without = simulate({"scenario": "straight", "cbf": "ff-cbf", "trial": 0, "seed": trial_seed(0, 0)}, **dict(options, redraw_on_first_qp_failure=False))
    assert without["redrawn_ics"] == 0


def test_deadlock_as_timeout_runs_a_stopped_trial_to_the_horizon():
    stopped = _env(n_vehicles=1, horizon=5.0)
    timeout = _env(n_vehicles=1, horizon=5.0, terminate_on_deadlock=False)
    for env, expect_deadlock in ((stopped, True), (timeout, False)):
        env.reset(seed=0, options={"initial_state": [1.5, -12.0, math.pi / 2, 0.0, 0.0]})
        done, steps = False, 0
        while not done:
            _, _, term, trunc, info = env.step(np.zeros(2))
            done, steps = term or trunc, steps + 1
        assert info["deadlock"] == expect_deadlock
        assert (steps == 500) != expect_deadlock


def test_profiles_default_to_the_thesis_text_and_the_author_file_switches_each_setting():
    thesis = load_study_config("intersection")
    author = load_study_config("intersection-author")
    assert thesis["agent"] is None and not thesis["stop_on_infeasible"] and thesis["deadlock_rule"] == "stopped"
    assert not thesis["redraw_on_first_qp_failure"] and thesis["qp_zero_target_vehicles"] == [] and thesis["non_communicating_vehicles"] == []
    assert author["agent"]["name"] == "ailon-fxts" and author["stop_on_infeasible"] and author["deadlock_rule"] == "timeout"
    assert author["redraw_on_first_qp_failure"] and author["qp_zero_target_vehicles"] == [3]
    assert author["env"]["accel_max"] == 1000.0 and author["env"]["omega_max"] == pytest.approx(4 * math.pi)
    assert author["filters"]["ff-cbf"]["alpha_mode"] == "h0_scaled"
    assert author["filters"]["rff-cbf"]["relaxation"]["saturated_rate"] == "kept"
    assert all(author["filters"][c]["speed_slack"]["max"] == 1.0 for c in author["controllers"])


def test_ablation_switches_one_setting_per_row(tmp_path):
    from safe_envs.app.studies.base import reproduce
    from safe_envs.app.studies.intersection_ablation import SETTINGS

    result = reproduce("intersection-ablation", out_dir=tmp_path, quick=True)
    assert [(r["setting"], r["cbf"]) for r in result.rows] == [(s, c) for s in ("baseline", "vehicle4_cost") for c in ("cbf", "ff-cbf", "rff-cbf")]
    assert (tmp_path / "baseline" / "trials.jsonl").exists() and (tmp_path / "vehicle4_cost" / "trials.jsonl").exists()
    assert "Ablation, straight" in result.table
    author = load_study_config("intersection-author")
    # every author-code setting of the profile file is one ablation row
    assert SETTINGS["vehicle4_cost"]["qp_zero_target_vehicles"] == author["qp_zero_target_vehicles"]
    assert SETTINGS["ff_alpha_h0"]["filters"]["ff-cbf"]["alpha_mode"] == author["filters"]["ff-cbf"]["alpha_mode"]
    assert SETTINGS["qp_accel_bound"]["env"]["accel_max"] == author["env"]["accel_max"]

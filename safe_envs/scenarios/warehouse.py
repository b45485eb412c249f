"""``safe_envs/Warehouse-v0``: 3 robots cross a corridor amid 6 non-responsive agents (thesis §6.4.2.1).

Plant: 9 dynamic bicycles (6.55), z = [z_1 … z_9], z_i = [x, y, ψ, β, v], l_r = l_f = 1, forward
Euler at Δt = 0.05 s, ψ wrapped to (−π, π], t_f = 40 s (docs/warehouse.md §Parameters). Agents
0–2 are the robots (the action: u = [ω_0, a_0, ω_1, a_1, ω_2, a_2], the centralized view of the
three robots; the PettingZoo env of the same id gives one agent per robot); agents 3–8 are the
non-responsive agents, driven by the env (:mod:`safe_envs.scenarios.warehouse_traffic`).
|ω| ≤ ω̄ = π/4, |a| ≤ ā = 0.25g for everyone.

Known model (published to the filters): the 45-state joint bicycle model with the robots' six
controls as its input; the non-responsive agents' drift enters with zero input, their (unknown)
inputs are bounded by the same box, given per agent in ``spec.metadata["agent_input_bounds"]``
with the all-agent input matrix ``spec.metadata["agents_model"]`` — what a non-communicating robot
needs to take the others' inputs at their worst case (§6.4.2.1, docs/warehouse.md §Filter).

Safety spec, per robot i (its 10 constituents, ``metadata["robot_constraints"][i]``):

* speed (6.56) h_v = s_M − v_i, s_M = 1 (``speed_constraint="linear"``; the author's
  10(1 − v)(1 + v) is ``"code"``);
* corridor (6.57) on the predicted point (x + ẋ, y + ẏ): ``corridor="lines"`` — walls
  x = m_L y + b_L, x = m_R y + b_R (default x = ±3) with the sign that makes h_c > 0 between them
  (:class:`~safe_envs.constraints.corridor.CorridorBarrier`); ``"funnel"`` — the author's switched
  funnel/corridor (:class:`~safe_envs.constraints.corridor.FunnelCorridorBarrier`);
* collision (6.58) h_r = D(t + τ̂)² + εD(t)² − (1 + ε)(2R)² with every other agent (ε = 1e-3,
  2R = 1 m, τ̄ = 2 s), which is the relaxed FF-CBF h_τ̂ + ε·h0 of (2.17), (2.23) with a constant
  relaxation (:class:`~safe_envs.constraints.pair_rff.BicyclePairRFF`).

``slip_limit=B`` (not in the thesis's warehouse) adds h_β = B² − β_i² per robot, the slip CBF of
the reach-avoid study §6.4.1.2, keeping |β| < π/2 where (6.55) is regular (docs/warehouse.md §Study).

Robot–robot pairs are one constraint each (h_r is symmetric) that belongs to both robots.

Scene (docs/warehouse.md §Parameters): robots start at (−2, −9), (0, −13), (2, −10) at rest, heading
ψ0 = π + atan2(y0, x0) (at the origin), goals (−2, 8), (0, 9), (1.75, 8); the non-responsive agents
start at x = −9, −11, −16, −18, −23, −25 on y = 0, eastbound at 1 m/s; the last pair stops at the
crossing until t = 25 s. ``randomize=True`` (the Monte Carlo study) draws the robots' starts within
±``start_jitter`` m, the traffic's start x within ±``timing_jitter`` m and the resume time within
±``resume_jitter`` s, from ``np_random``.

Episode: terminated when every robot is within ``goal_tolerance`` of its goal (success), or on a
collision (centres closer than 2R) if ``terminate_on_collision``; truncated at t_f. Reward: the
robots' summed progress towards their goals (m) over the step. ``info``: ``reached``,
``reach_times``, ``success``, ``collision``.
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.constraints.collision import BicycleBody, PairDistance
from safe_envs.constraints.corridor import CorridorBarrier, FunnelCorridorBarrier
from safe_envs.constraints.future_focused import Horizon, Relaxation
from safe_envs.constraints.pair_rff import BicyclePairRFF
from safe_envs.constraints.speed import SpeedLimit
from safe_envs.constraints.state_bounds import SquaredLimit
from safe_envs.dynamics.bicycle import BETA, PSI, V
from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.dynamics.multi_bicycle import AGENT_CONTROL_DIM, AGENT_STATE_DIM, MultiBicycle
from safe_envs.env import SafeControlEnv
from safe_envs.errors import ConfigError
from safe_envs.scenarios.warehouse_traffic import Crossing, NonResponsiveTraffic
from safe_envs.spec import InputBounds, SafetySpec

CORRIDORS = ("lines", "funnel")
SPEED_CONSTRAINTS = ("linear", "code")
GRAVITY = 9.81


class ActuatedAgents(ControlAffineModel):
    """N bicycles (6.55) of which only ``actuated`` take the model's input; the rest drift with zero input."""

    def __init__(self, agents: MultiBicycle, actuated: list[int]) -> None:
        self.agents = agents
        self.actuated = list(actuated)
        self.columns = np.concatenate([np.arange(AGENT_CONTROL_DIM * i, AGENT_CONTROL_DIM * (i + 1)) for i in self.actuated])
        self.state_dim = agents.state_dim
        self.control_dim = len(self.columns)
        self._g = agents.g(np.zeros(agents.state_dim))[:, self.columns]
        self._g.setflags(write=False)

    def f(self, x):
        return self.agents.f(x)

    def g(self, x):
        shape = np.shape(x)[:-1]
        return np.broadcast_to(self._g, shape + self._g.shape).copy() if shape else self._g.copy()

    def f_jacobian(self, x):
        return self.agents.f_jacobian(x)

    def g_jacobian(self, x):
        return np.zeros(np.shape(x)[:-1] + (self.state_dim, self.control_dim, self.state_dim))

    def full_control(self, u: np.ndarray) -> np.ndarray:
        """The all-agent control with the actuated agents' entries set to u and the others zero."""
        out = np.zeros(self.agents.control_dim)
        out[self.columns] = u
        return out


class WarehouseEnv(SafeControlEnv):
    """3 robots (the action) and 6 env-driven non-responsive agents; see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    task_outcome_keys = ("success", "collision")

    @classmethod
    def default_config(cls):
        config = super().default_config()
        config.update(
            {
                "dt": 0.05,  # Δt (docs/warehouse.md §Parameters)
                "horizon": 40.0,  # t_f (docs/warehouse.md §Parameters)
                "lr": 1.0,  # l_r = l_f = 1 (docs/warehouse.md §Parameters)
                "omega_max": math.pi / 4,  # ω̄ (docs/warehouse.md §Parameters)
                "accel_max": 0.25 * GRAVITY,  # ā = 0.25g (docs/warehouse.md §Parameters)
                "robot_starts": [[-2.0, -9.0], [0.0, -13.0], [2.0, -10.0]],
                "robot_goals": [[-2.0, 8.0], [0.0, 9.0], [1.75, 8.0]],
                "traffic_starts": [-9.0, -11.0, -16.0, -18.0, -23.0, -25.0],  # x on the passageway y = 0
                "traffic_speed": 1.0,  # m/s, eastbound
                "stopping_agents": [4, 5],  # the last pair (indices into the traffic list)
                "brake_x": [-5.0, -7.0],  # "code" law: where the stopping pair starts braking
                "stop_x": [-2.0, -4.0],  # "lqr" law: where it comes to rest (brake_x + v·T_b of the code's law)
                "resume_time": 25.0,  # s
                "nonresponsive_law": "lqr",  # thesis "a similar LQR" | "code": constant speed / brake-and-resume
                "speed_limit": 1.0,  # s_M of (6.56)
                "speed_constraint": "linear",  # (6.56) s_M − v | "code": 10(1 − v)(1 + v)
                "slip_limit": None,  # B: adds h_β = B² − β² per robot (the reach-avoid slip CBF of §6.4.1.2); thesis: none
                "corridor": "lines",  # (6.57) between two walls | "funnel": the author's switched funnel/corridor
                "corridor_walls": [0.0, -3.0, 0.0, 3.0],  # m_L, b_L, m_R, b_R: walls x = m y + b
                "corridor_lookahead": 1.0,  # τ of the predicted point (x + τẋ, y + τẏ) in (6.57)
                "safe_radius": 0.5,  # R of (6.58): 2R = 1 m
                "rff_epsilon": 1e-3,  # ε of (6.58)
                "rff_horizon": 2.0,  # τ̄ of τ̂ in (6.58)
                "goal_tolerance": 0.25,  # m (the author's "complete" radius)
                "terminate_on_collision": False,
                "randomize": False,  # Monte Carlo draws (see the module docstring)
                "start_jitter": 1.0,
                "timing_jitter": 2.0,
                "resume_jitter": 3.0,
                "filter_facts": {
                    # read by c-cbf (docs/warehouse.md §Filter; the thesis gives no numbers but w(0))
                    "consolidated": {
                        "weight_adaptation": "qp",  # the QP weight law (6.21)/(6.25)
                        "w0": 1.0,  # w(0) = 1₁₀ (§6.4.2.1)
                        "w_min": 0.1,
                        "w_max": 50.0,  # upper bound of (6.21c)
                        "alpha": "linear:1.0",  # α(H) = H in (6.46)
                        "adaptation": {
                            "alpha_w": 10.0,  # α_w(s) = 10s of (6.21b)-(6.21c)
                            "weight_rate_gain": 0.1,  # v₀ = −0.1(w − 1), the author's nominal weight dynamics
                            "nominal_weight": 1.0,
                            "controllability_epsilon": 1e-8,  # ε of h_p (6.26)
                            "alpha_p": 1.0,  # α_p(h_p) = h_p of (6.21d)
                        },
                        "worst_case_others": True,  # non-communicating: the others' inputs at their worst case
                    },
                },
                "agent": {"name": "warehouse-lqr"},
            }
        )
        return config

    # ------------------------------------------------------------------ construction
    def _build_spec(self) -> SafetySpec:
        c = self.config
        for key, allowed in (("corridor", CORRIDORS), ("speed_constraint", SPEED_CONSTRAINTS)):
            if c[key] not in allowed:
                raise ConfigError(f"{key} must be one of {allowed}, got {c[key]!r}")
        starts, goals = np.asarray(c["robot_starts"], float), np.asarray(c["robot_goals"], float)
        if starts.ndim != 2 or starts.shape[1] != 2 or goals.shape != starts.shape:
            raise ConfigError(f"robot_starts and robot_goals must be equal-length lists of (x, y), got {starts.shape}, {goals.shape}")
        traffic = [float(x) for x in c["traffic_starts"]]
        stopping = [int(k) for k in c["stopping_agents"]]
        if not all(0 <= k < len(traffic) for k in stopping) or len(c["brake_x"]) != len(stopping) or len(c["stop_x"]) != len(stopping):
            raise ConfigError("stopping_agents must index traffic_starts, with one brake_x and stop_x each")
        self.goals = goals
        self.n_robots, self.n_traffic = len(starts), len(traffic)
        n = self.n_agents = self.n_robots + self.n_traffic
        self.robot_names = [f"robot_{i}" for i in range(self.n_robots)]
        self.traffic_names = [f"agent_{k}" for k in range(self.n_traffic)]
        names = self.robot_names + self.traffic_names
        lr = float(c["lr"])
        agents = MultiBicycle(n, lr)
        model = ActuatedAgents(agents, list(range(self.n_robots)))
        bodies = [BicycleBody(name, AGENT_STATE_DIM * i, lr) for i, name in enumerate(names)]
        limits = np.array([float(c["omega_max"]), float(c["accel_max"])])
        constraints, own = [], [[] for _ in range(self.n_robots)]
        for i in range(self.n_robots):
            for h in (self._speed(i), self._corridor(i, bodies[i], agents.state_dim), *self._slip(i)):
                constraints.append(h)
                own[i].append(h.name)
        horizon = Horizon(tau_bar=float(c["rff_horizon"]))
        relaxation = Relaxation(gain=float(c["rff_epsilon"]), mode="constant")
        self.pairs = [(i, j) for i in range(self.n_robots) for j in range(i + 1, n)]
        for i, j in self.pairs:
            base = PairDistance(f"h0_{names[i]}_{names[j]}", bodies[i], bodies[j], 2.0 * float(c["safe_radius"]), agents.state_dim)
            h = BicyclePairRFF(base, horizon, relaxation, name=f"rff_{names[i]}_{names[j]}")
            constraints.append(h)
            own[i].append(h.name)
            if j < self.n_robots:
                own[j].append(h.name)
        self.robot_constraints = own
        self.bodies = bodies
        self._traffic_starts, self._stopping = traffic, stopping
        self.traffic = NonResponsiveTraffic(
            c["nonresponsive_law"], self._schedules(float(c["resume_time"])), lr, float(c["omega_max"]), float(c["accel_max"])
        )
        return SafetySpec(
            model=model,
            constraints=tuple(constraints),
            input_bounds=InputBounds.symmetric(np.tile(limits, self.n_robots)),
            metadata={
                "n_agents": n,
                "robots": list(range(self.n_robots)),
                "agent_state_dim": AGENT_STATE_DIM,
                "agents_model": agents,
                "agent_input_bounds": np.tile(limits, n),
                "robot_constraints": [list(o) for o in own],
            },
        )

    def _speed(self, i: int):
        c = self.config
        idx, s_max = AGENT_STATE_DIM * i + V, float(c["speed_limit"])
        if c["speed_constraint"] == "linear":
            return SpeedLimit(f"speed_robot_{i}", idx, s_max)  # (6.56)
        return SquaredLimit(f"speed_robot_{i}", idx, s_max, scale=10.0)  # the author's 10(s_M − v)(s_M + v) (docs/sources.md §9)

    def _slip(self, i: int) -> list:
        """[h_β = B² − β_i²] if ``slip_limit`` B is set (keeps |β| < π/2, where (6.55) is regular), else []."""
        limit = self.config["slip_limit"]
        if limit is None:
            return []
        if not 0 < float(limit) < math.pi / 2:
            raise ConfigError(f"slip_limit must be in (0, π/2), got {limit}")
        return [SquaredLimit(f"slip_robot_{i}", AGENT_STATE_DIM * i + BETA, float(limit))]  # h₇ of §6.4.1.2

    def _corridor(self, i: int, body: BicycleBody, state_dim: int):
        c = self.config
        name, tau = f"corridor_robot_{i}", float(c["corridor_lookahead"])
        if c["corridor"] == "funnel":
            return FunnelCorridorBarrier(name, body, state_dim, lookahead=tau)
        walls = [float(w) for w in c["corridor_walls"]]
        if len(walls) != 4:
            raise ConfigError(f"corridor_walls must be [m_L, b_L, m_R, b_R], got {c['corridor_walls']}")
        # walls x = m y + b: (6.57) with x and y exchanged, signed positive between the walls
        return CorridorBarrier(name, body, state_dim, *walls, axis="y", sign=-1.0, lookahead=tau)

    def _schedules(self, resume: float) -> list[Crossing]:
        """Each non-responsive agent's crossing schedule, the stopping pair resuming at ``resume``."""
        c = self.config
        traffic, stopping = self._traffic_starts, self._stopping
        speed = float(c["traffic_speed"])
        out = []
        for k in range(len(traffic)):
            if k in stopping:
                s = stopping.index(k)
                out.append(Crossing(speed, True, float(c["brake_x"][s]), float(c["stop_x"][s]), resume))
            else:
                out.append(Crossing(speed))
        return out

    # ------------------------------------------------------------------ episode
    def _initial_state(self, options):
        c = self.config
        rng = self.np_random
        n, nr = self.n_agents, self.n_robots
        z = np.zeros((n, AGENT_STATE_DIM))
        starts = np.asarray(c["robot_starts"], float)
        traffic = np.asarray(c["traffic_starts"], float)
        resume = float(c["resume_time"])
        if c["randomize"]:
            starts = starts + rng.uniform(-1.0, 1.0, size=starts.shape) * float(c["start_jitter"])
            traffic = traffic + rng.uniform(-1.0, 1.0, size=traffic.shape) * float(c["timing_jitter"])
            resume += float(rng.uniform(-1.0, 1.0)) * float(c["resume_jitter"])
        z[:nr, :2] = starts
        z[:nr, PSI] = [math.pi + math.atan2(y, x) for x, y in starts]
        z[nr:, 0] = traffic
        z[nr:, V] = float(c["traffic_speed"])
        self.traffic.schedules = self._schedules(resume)
        if options and "initial_state" in options:
            z = np.asarray(options["initial_state"], dtype=float)
            if z.shape != (n * AGENT_STATE_DIM,):
                raise ConfigError(f"initial_state must have {n * AGENT_STATE_DIM} entries, got shape {z.shape}")
        z = np.asarray(z, dtype=float).reshape(-1)
        self.reached = [False] * nr
        self.reach_times: list[float | None] = [None] * nr
        self.collision = False
        self._distances = self._goal_distances(z)
        self._update_reached(z, 0.0)
        return z

    def traffic_controls(self, t: float, x: np.ndarray) -> np.ndarray:
        """The non-responsive agents' [ω, a] at (t, x), (n_traffic, 2)."""
        blocks = np.asarray(x, dtype=float).reshape(self.n_agents, AGENT_STATE_DIM)
        return self.traffic.controls(t, blocks[self.n_robots :])

    def plant_derivative(self, x, u):
        model = self.safety_spec.model
        full = model.full_control(u)
        full[AGENT_CONTROL_DIM * self.n_robots :] = self.traffic_controls(self.t, x).reshape(-1)
        return model.agents.xdot(x, full)

    def _post_step(self, x):
        for k in range(PSI, self.n_agents * AGENT_STATE_DIM, AGENT_STATE_DIM):  # wrap ψ to (−π, π]
            if x[k] > math.pi:
                x[k] -= 2 * math.pi
            elif x[k] <= -math.pi:
                x[k] += 2 * math.pi
        return x

    def _goal_distances(self, z: np.ndarray) -> list[float]:
        return [math.hypot(z[AGENT_STATE_DIM * i] - g[0], z[AGENT_STATE_DIM * i + 1] - g[1]) for i, g in enumerate(self.goals.tolist())]

    def _update_reached(self, z: np.ndarray, t: float) -> None:
        tol = float(self.config["goal_tolerance"])
        for i, d in enumerate(self._goal_distances(z)):
            if not self.reached[i] and d <= tol:
                self.reached[i], self.reach_times[i] = True, t

    def _reward(self, x, u, x_next):
        distances = self._goal_distances(x_next)
        #: each robot's progress towards its goal over the last step (the PettingZoo per-agent rewards)
        self.last_progress = [d0 - d1 for d0, d1 in zip(self._distances, distances)]
        self._distances = distances
        return sum(self.last_progress)

    def _terminated(self, x):
        self._update_reached(x, (self.steps + 1) * self.dt)
        d2 = (2.0 * float(self.config["safe_radius"])) ** 2
        z = x.tolist()
        for i, j in self.pairs:
            a, b = AGENT_STATE_DIM * i, AGENT_STATE_DIM * j
            dx, dy = z[a] - z[b], z[a + 1] - z[b + 1]
            if dx * dx + dy * dy < d2:
                self.collision = True
        return all(self.reached) or (self.collision and bool(self.config["terminate_on_collision"]))

    def _extra_info(self):
        return {
            "reached": list(self.reached),
            "reach_times": list(self.reach_times),
            "success": all(self.reached),
            "collision": self.collision,
        }

    # ------------------------------------------------------------------ rendering
    def wall_polylines(self, y_range: tuple[float, float]) -> list[np.ndarray]:
        """The corridor walls as (K, 2) polylines over ``y_range`` (for rendering and figures)."""
        ys = np.linspace(*y_range, 200)
        if self.config["corridor"] == "funnel":
            w = np.where(np.abs(ys) < 3.0, 1.0, np.abs(0.5 + ys / 3.0))
            return [np.stack([-w, ys], 1), np.stack([w, ys], 1)]
        mL, bL, mR, bR = (float(v) for v in self.config["corridor_walls"])
        return [np.stack([mL * ys + bL, ys], 1), np.stack([mR * ys + bR, ys], 1)]

    def _draw(self, ax) -> None:
        from matplotlib.patches import Circle, Rectangle

        R = float(self.config["safe_radius"])
        traj = np.asarray(self._trajectory).reshape(len(self._trajectory), self.n_agents, AGENT_STATE_DIM)
        ax.set_facecolor("0.85")
        ax.add_patch(Rectangle((-30.0, -1.5), 60.0, 3.0, color="0.7", zorder=0))  # the passageway
        for wall in self.wall_polylines((-15.0, 11.0)):
            ax.plot(wall[:, 0], wall[:, 1], color="k", lw=2, zorder=1)
        for i in range(self.n_agents):
            color = "tab:blue" if i < self.n_robots else "tab:red"
            ax.plot(traj[:, i, 0], traj[:, i, 1], color=color, lw=1.0, alpha=0.7, zorder=2)
            x, y, psi = traj[-1, i, :3]
            ax.add_patch(Circle((x, y), R, color=color, alpha=0.85, zorder=3))
            ax.plot([x, x + 2 * R * math.cos(psi)], [y, y + 2 * R * math.sin(psi)], color="k", lw=1.0, zorder=4)
        for g in self.goals:
            ax.plot(g[0], g[1], "*", color="tab:green", ms=9, zorder=2)
        ax.set_xlim(-15, 15)
        ax.set_ylim(-15, 11)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])

"""``safe_envs/Intersection-v0``: vehicles crossing an unsignaled four-way intersection (thesis Ch. 2).

Plant: N dynamic bicycles (2.8), joint state z = [z_1 … z_N], z_i = [x, y, ψ, β, v], joint control
u = [ω_1, a_1, …, ω_N, a_N] (the action: all vehicles at once, i.e. the centralized setting of
(2.26)–(2.28)); l_r = 1, forward Euler at Δt = 0.01 s, ψ wrapped to (−π, π], 20 s horizon
(docs/sources.md §0.2, §2.1).

Scene (§2.3.1, docs/sources.md §2.2): one lane per direction, lane width 3 m, right-hand traffic,
speed limit v_max = 10 m/s, safe separation 2R = 2 m. ``scenario="straight"``: every vehicle goes
straight (Table 2.1); ``"left_turn"``: vehicle ``turning_vehicle`` turns left (Table 2.2);
``routes`` sets every vehicle's route explicitly. ``n_vehicles`` (≤ 4, one per approach by
default) and ``approaches`` choose who takes part.

Initial conditions (§2.3.1): distance from the centre d_i = d0 + U(−Δd, Δd), speed
s_i = s0 + U(−Δs, Δs), with d0 = 12, Δd = 5, s0 = 6, Δs = 3, ψ along the lane, β = 0. Draws that
violate Assumption 2.1 (two vehicles predicted closer than 2R within τ̄ = 5 s under the zero-control
policy, which with β = 0 is constant velocity) are rejected and redrawn; ``info["rejected_ics"]``
counts them.

Free layout (``goals`` and ``initial_states`` given, no lanes): the 5-rover lab experiment of
§2.3.2 in simulation (``configs/rovers.yaml``, docs/sources.md §2.7); a vehicle is done at its goal.

Safety spec: h0_ij (2.10) for every pair, and per vehicle the speed constraint (2.9)
h_s = (v_max − v)v (``speed_constraint="product"``, thesis) or the author's two linear ones
v_max − v and v (``"linear"``, docs/sources.md §11 #8). Input bounds |ω| ≤ ω̄ = π/2 (thesis; the
author's code clipped at 4π, §11 #3) and |a| ≤ ā = 9.81 (the code did not bound a in its QP, §11 #4:
``accel_max: 1000`` reproduces that).

Episode end: terminated when every vehicle has exited (success), when every vehicle that has not
exited moved less than ``stop_distance`` over the last ``stop_window`` seconds (deadlock, "stopped
and remained stopped for 3 s", §2.3.1; ``terminate_on_deadlock: false`` runs on to the horizon,
as the author's code did), or on a collision (h0 < 0; the author's code stopped the
trial there, ``terminate_on_collision``); truncated at the horizon. Reward: the vehicles' summed
progress along their routes (m) over the step. ``info``: ``exited``, ``exit_times``, ``success``,
``deadlock``, ``collision``, ``rejected_ics``.
"""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np

from safe_envs.constraints.collision import BicycleBody, PairDistance
from safe_envs.dynamics.bicycle import BETA, PSI, V
from safe_envs.dynamics.multi_bicycle import AGENT_STATE_DIM, MultiBicycle, accel_indices
from safe_envs.config_schema import Rule, nonnegative, positive
from safe_envs.env import SafeControlEnv
from safe_envs.errors import ConfigError
from safe_envs.scenarios.intersection_layout import APPROACHES, RouteProjections, make_route, start_pose
from safe_envs.spec import InputBounds, SafetySpec
from safe_envs.constraints.speed import NoReverse, SpeedEnvelope, SpeedLimit

SCENARIOS = ("straight", "left_turn")
SPEED_CONSTRAINTS = ("product", "linear")
#: the native Euler step before its first use (see IntersectionEnv._advance)
_UNRESOLVED = object()


def predicted_min_distance_sq(xi: np.ndarray, nu: np.ndarray, horizon: float) -> np.ndarray:
    """min over τ ∈ [0, τ̄] of ‖ξ + ντ‖² (the constant-velocity prediction of §2.2.1), batched."""
    b = np.sum(nu * nu, axis=-1)
    a = np.sum(xi * nu, axis=-1)
    tau = np.clip(np.where(b > 0, -a / np.where(b > 0, b, 1.0), 0.0), 0.0, horizon)
    d = xi + nu * tau[..., None]
    return np.sum(d * d, axis=-1)


def _subscript(i: int) -> str:
    return str(i).translate(str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉"))


class IntersectionEnv(SafeControlEnv):
    """N bicycles, joint action; see the module docstring for the scene, spec and episode rules."""

    task_outcome_keys = ("success", "collision", "deadlock")
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    @classmethod
    def default_config(cls):
        config = super().default_config()
        config.update(
            {
                "dt": 0.01,  # Δt (§2.3.1)
                "horizon": 20.0,  # s (docs/sources.md §2.1)
                "scenario": "straight",  # "straight" (Table 2.1) | "left_turn" (Table 2.2)
                "n_vehicles": 4,
                "approaches": None,  # default: the first n_vehicles of south, north, east, west (A1–A4)
                "turning_vehicle": 0,  # the vehicle that turns left in "left_turn" (A1, northbound)
                "routes": None,  # explicit per-vehicle routes: "straight" | "left" | "right"
                "lane_width": 3.0,  # m (docs/sources.md §2.1)
                "route_far": 225.0,  # m, how far routes run past the box (author's far² = 225)
                "speed_limit": 10.0,  # v_max (§2.3.1)
                "safe_radius": 1.0,  # R: 2R = 2 m (author's code; the thesis leaves R open, §11 #2)
                "lr": 1.0,  # l_r = l_f = 1 (docs/sources.md §0.1)
                "omega_max": math.pi / 2,  # ω̄ (§2.3.1); author's code 4π (§11 #3)
                "accel_max": 9.81,  # ā (§2.3.1)
                "d0": 12.0,  # initial distance (§2.3.1)
                "delta_d": 5.0,
                "s0": 6.0,  # initial speed (§2.3.1)
                "delta_s": 3.0,
                "assumption_horizon": 5.0,  # τ̄ of Assumption 2.1 (= the FF-CBF look-ahead)
                "reject_predicted_collisions": True,  # Assumption 2.1 rejection (§2.3.1)
                "max_resamples": 10000,
                "speed_constraint": "product",  # (2.9) | "linear": author's two linear CBFs (§11 #8)
                "stop_window": 3.0,  # s, deadlock: all stopped for 3 s (§2.3.1)
                "stop_distance": 0.1,  # m moved within the window that counts as stopped (author's test)
                "terminate_on_deadlock": True,  # end on the 3 s stop; False: run on to the horizon (author's code)
                "terminate_on_collision": True,
                "goals": None,  # free layout: per-vehicle goal (x, y)
                "initial_states": None,  # free layout: per-vehicle [x, y, ψ, β, v]
                "goal_tolerance": 0.1,
                "filter_facts": {
                    # the "0-CBF" of Tables 2.1–2.2: exponential CBF rows on the relative-degree-2 h0,
                    # ḧ0 + l1 ḣ0 + l0 h0 ≥ 0 with l0 = 10, l1 = √60 (§11 #5)
                    "exponential": {"l0": 10.0, "l1": math.sqrt(60.0)},
                    # α(h) = 10h of the FF/RFF rows and of the speed rows (§2.3.1)
                    "class_k": {"alpha": "linear:10"},
                },
                # the Appendix-A LQR nominal (agents/intersection_lqr.py documents each option)
                "agent": {
                    "name": "intersection-lqr",
                    "cruise_speed": 7.5,
                    "turn_speed": 2.0,
                    "turn_decel": 3.0,
                    "q_position": 10.0,
                    "q_velocity": 1.0,
                    "r": 1.0,
                    "low_speed_eps": 0.1,
                    "signed_low_speed": False,  # thesis a⁰ = ‖μ‖ at low speed; True: the author's ±‖μ‖
                    "goal_speed": 0.5,  # free layout (rovers): goal-seeking reference of docs/sources.md §10
                    "slow_down_distance": 4.0,
                    "q_gain": 4.0,
                    "q_max": 40.0,
                    "curvature_feedforward": True,  # hold the arc at any speed (docs/intersection.md §Nominal)
                    "accel_limit": None,  # the nominal's own |a| bound (None: ā); the author's code: 9.81
                },
            }
        )
        return config

    # ------------------------------------------------------------------ construction
    @classmethod
    def config_rules(cls):
        """Ranges and shapes of §2.3.1's numbers (the rest follows from the defaults' types)."""
        return {
            **super().config_rules(),
            "n_vehicles": Rule("integer", minimum=1),
            "turning_vehicle": Rule("integer", minimum=0),
            "max_resamples": Rule("integer", minimum=0),
            **{
                key: positive()
                for key in ("lane_width", "route_far", "speed_limit", "safe_radius", "lr", "omega_max", "accel_max",
                            "d0", "s0", "assumption_horizon", "stop_window", "goal_tolerance")
            },
            "delta_d": nonnegative(),
            "delta_s": nonnegative(),
            "stop_distance": nonnegative(),
            "goals": Rule("array", shape=(None, 2), optional=True),
            "initial_states": Rule("array", shape=(None, 5), optional=True),
        }

    def _build_spec(self) -> SafetySpec:
        c = self.config
        if c["scenario"] not in SCENARIOS:
            raise ConfigError(f"scenario must be one of {SCENARIOS}, got {c['scenario']!r}")
        if c["speed_constraint"] not in SPEED_CONSTRAINTS:
            raise ConfigError(f"speed_constraint must be one of {SPEED_CONSTRAINTS}, got {c['speed_constraint']!r}")
        self.free_layout = c["goals"] is not None
        if self.free_layout:
            self._setup_free_layout()
        else:
            self._setup_lanes()
        n = self.n_vehicles
        model = MultiBicycle(n, float(c["lr"]))
        bodies = [BicycleBody(f"vehicle_{i}", AGENT_STATE_DIM * i, float(c["lr"])) for i in range(n)]
        constraints = []
        #: names of the constraints that involve vehicle i (its speed rows and its pairs)
        self.agent_constraints = [[] for _ in range(n)]
        v_max = float(c["speed_limit"])
        for i in range(n):
            idx = AGENT_STATE_DIM * i + V
            if c["speed_constraint"] == "product":
                own = [SpeedEnvelope(f"speed_{i}", idx, v_max)]
            else:
                own = [SpeedLimit(f"speed_limit_{i}", idx, v_max), NoReverse(f"no_reverse_{i}", idx)]
            constraints += own
            self.agent_constraints[i] += [k.name for k in own]
        self.pairs = tuple(combinations(range(n), 2))
        distance = 2.0 * float(c["safe_radius"])
        for i, j in self.pairs:
            constraints.append(PairDistance(f"h0_{i}_{j}", bodies[i], bodies[j], distance, model.state_dim))
            self.agent_constraints[i].append(f"h0_{i}_{j}")
            self.agent_constraints[j].append(f"h0_{i}_{j}")
        self.bodies = tuple(bodies)
        #: (2R)² of the collision test and the deadlock window in steps, read at every step
        self._collision_distance_sq = distance**2
        self._stop_window_steps = int(round(float(c["stop_window"]) / self.dt))
        limits = np.tile([float(c["omega_max"]), float(c["accel_max"])], n)
        return SafetySpec(
            model=model,
            constraints=tuple(constraints),
            input_bounds=InputBounds.symmetric(limits),
            metadata={"n_agents": n, "pairs": self.pairs, "agent_state_dim": AGENT_STATE_DIM},
        )

    def _filter_facts(self) -> dict:
        """The centralized controller (2.26)–(2.28): ω = bounded nominal, the QP decides the a_i."""
        facts = super()._filter_facts()
        facts["qp"] = {"free_controls": accel_indices(self.n_vehicles), **facts.get("qp", {})}
        return facts

    def _setup_lanes(self) -> None:
        c = self.config
        n = int(c["n_vehicles"])
        approaches = list(APPROACHES[:n] if c["approaches"] is None else c["approaches"])
        if not 1 <= n <= len(APPROACHES) or len(approaches) != n or len(set(approaches)) != n:
            raise ConfigError(f"n_vehicles must be 1–4 with one distinct approach each, got {n} and {approaches}")
        if c["routes"] is not None:
            kinds = list(c["routes"])
            if len(kinds) != n:
                raise ConfigError(f"routes must give one route per vehicle ({n}), got {kinds}")
        else:
            kinds = ["straight"] * n
            if c["scenario"] == "left_turn":
                turning = int(c["turning_vehicle"])
                if not 0 <= turning < n:
                    raise ConfigError(f"turning_vehicle must be in [0, {n}), got {turning}")
                kinds[turning] = "left"
        if not float(c["d0"]) - float(c["delta_d"]) > float(c["lane_width"]):
            raise ConfigError("d0 − Δd must put every vehicle outside the box (> lane_width)")
        self.n_vehicles = n
        self.approaches, self.route_kinds = tuple(approaches), tuple(kinds)
        far = float(c["route_far"])
        # routes start `far` back along the lane, so every initial distance lies on them
        self.routes = tuple(make_route(a, k, far, float(c["lane_width"]), far) for a, k in zip(approaches, kinds))
        #: every vehicle's projection onto its route (4 per step: the progress, the exits; native where it can)
        self._projections = RouteProjections(self.routes, AGENT_STATE_DIM)
        self.goals = None

    def _setup_free_layout(self) -> None:
        c = self.config
        goals = np.asarray(c["goals"], dtype=float)
        if goals.ndim != 2 or goals.shape[1] != 2 or len(goals) < 1:
            raise ConfigError(f"goals must be a list of (x, y), got {c['goals']}")
        if c["initial_states"] is None:
            raise ConfigError("the free layout (goals) needs initial_states")
        x0 = np.asarray(c["initial_states"], dtype=float)
        if x0.shape != (len(goals), AGENT_STATE_DIM):
            raise ConfigError(f"initial_states must be {len(goals)} rows of [x, y, ψ, β, v], got shape {x0.shape}")
        self.n_vehicles = len(goals)
        self.goals = goals
        self.approaches = self.route_kinds = ()
        self.routes = ()

    # ------------------------------------------------------------------ episode
    def sample_initial_state(self) -> np.ndarray:
        """One draw of the §2.3.1 randomization (before the Assumption 2.1 check)."""
        c = self.config
        rng = self.np_random
        n = self.n_vehicles
        z = np.zeros((n, AGENT_STATE_DIM))
        dist = float(c["d0"]) + rng.uniform(-float(c["delta_d"]), float(c["delta_d"]), size=n)
        speed = float(c["s0"]) + rng.uniform(-float(c["delta_s"]), float(c["delta_s"]), size=n)
        for i, approach in enumerate(self.approaches):
            z[i, :3] = start_pose(approach, float(dist[i]), float(c["lane_width"]))
            z[i, V] = speed[i]
        return z.reshape(-1)

    def violates_assumption_2_1(self, z: np.ndarray) -> bool:
        """Some pair is (or is predicted to come) closer than 2R within τ̄ under zero control."""
        blocks = np.asarray(z, dtype=float).reshape(self.n_vehicles, AGENT_STATE_DIM)
        if np.any(np.abs(blocks[:, BETA]) > 0):
            raise ConfigError("the Assumption 2.1 check uses the zero-slip (constant-velocity) prediction; β(0) must be 0")
        vel = self.safety_spec.model.f(z).reshape(self.n_vehicles, AGENT_STATE_DIM)[:, :2]
        I = np.array([p[0] for p in self.pairs], dtype=int)
        J = np.array([p[1] for p in self.pairs], dtype=int)
        if not len(I):
            return False
        d2 = predicted_min_distance_sq(blocks[I, :2] - blocks[J, :2], vel[I] - vel[J], float(self.config["assumption_horizon"]))
        return bool(np.any(d2 < (2.0 * float(self.config["safe_radius"])) ** 2))

    def _initial_state(self, options):
        c = self.config
        self.rejected_ics = 0
        if options and "initial_state" in options:
            z = np.asarray(options["initial_state"], dtype=float)
            if z.shape != (self.safety_spec.model.state_dim,):
                raise ConfigError(f"initial_state must have {self.safety_spec.model.state_dim} entries, got shape {z.shape}")
        elif self.free_layout:
            z = np.asarray(c["initial_states"], dtype=float).reshape(-1)
        else:
            z = self.sample_initial_state()
            while c["reject_predicted_collisions"] and self.violates_assumption_2_1(z):
                self.rejected_ics += 1
                if self.rejected_ics > int(c["max_resamples"]):
                    raise ConfigError(f"no initial condition satisfying Assumption 2.1 in {c['max_resamples']} draws")
                z = self.sample_initial_state()
        self.exited = [False] * self.n_vehicles
        self.exit_times = [None] * self.n_vehicles
        self.deadlock = False
        self.collision = False
        self._progress = self._route_progress(z)
        self._update_exits(z, 0.0)
        return z

    def _route_progress(self, z: np.ndarray) -> list[float]:
        zl = z.tolist()
        if self.free_layout:
            return [-math.hypot(zl[5 * i] - g[0], zl[5 * i + 1] - g[1]) for i, g in enumerate(self.goals.tolist())]
        return self._projections.progress(z, zl)

    def _update_exits(self, z: np.ndarray, t: float) -> None:
        tol = float(self.config["goal_tolerance"])
        for i in range(self.n_vehicles):
            if self.exited[i]:
                continue
            done = -self._progress[i] <= tol if self.free_layout else self._progress[i] >= self.routes[i].s_exit
            if done:
                self.exited[i] = True
                self.exit_times[i] = t

    def plant_derivative(self, x, u):
        return self.safety_spec.model.xdot(x, u)

    #: the native Euler step (MultiBicycle.native_euler_step) once resolved on the first step: the
    #: kernel, or None where the numpy path runs; :attr:`native_step_reason` says why not
    _euler_kernel = _UNRESOLVED
    native_step_reason: str | None = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()  # a copy resolves its own kernel (machine code is not copied)
        state.pop("_euler_kernel", None)
        state.pop("native_step_reason", None)
        return state

    def _advance(self, x, action):
        """One step as the base class computes it (saturation, ẋ of (2.8), forward Euler, ψ wrapped), in
        the native kernel of :data:`~safe_envs.dynamics.multi_bicycle.EULER_STEP_SOURCE` where it
        applies: the same doubles (tested), one call instead of ~15 numpy and Python calls per step."""
        kernel = self._euler_kernel
        if kernel is _UNRESOLVED:
            kernel = self._euler_kernel = self._resolve_euler_kernel()
        if kernel is None:
            return super()._advance(x, action)
        u, xdot, x_next = np.empty(len(self._u_lo)), np.empty(len(x)), np.empty(len(x))
        model = self.safety_spec.model
        if not kernel(x, action, self._u_lo, self._u_hi, self.dt, model.lr, model.n_agents, u, xdot, x_next):
            return super()._advance(x, action)  # an infinite ψ or β: the numpy path raises where CPython's trig does
        self.state_derivative = xdot
        return u, x_next

    def _resolve_euler_kernel(self):
        """The kernel, or None (with :attr:`native_step_reason`) where its numbers would not be this
        env's: another integrator, normalized actions, a subclass's own step hooks, a zero or infinite
        input bound (the saturation's branches equal numpy's only away from ties of signed zeros)."""
        cls = type(self)
        bounds = self._u_lo.tolist() + self._u_hi.tolist()
        if self.config["integrator"] != "euler":
            reason = f"integrator {self.config['integrator']!r} (the kernel is forward Euler)"
        elif self.config["normalize_actions"]:
            reason = "normalize_actions (the kernel takes the physical control)"
        elif (cls.plant_derivative, cls._integrate, cls._post_step, cls.action_to_control) != (
            IntersectionEnv.plant_derivative, SafeControlEnv._integrate, IntersectionEnv._post_step, SafeControlEnv.action_to_control
        ):
            reason = f"{cls.__name__} overrides a step hook"
        elif not all(b != 0.0 and math.isfinite(b) for b in bounds):
            reason = "an input bound is zero or infinite"
        else:
            kernel = self.safety_spec.model.native_euler_step()
            if callable(kernel):
                return kernel
            reason = kernel
        self.native_step_reason = reason
        return None

    def _post_step(self, x):
        # wrap ψ_i to (−π, π] (docs/sources.md §0.2); read as floats, written only where it wraps
        xl = x.tolist()
        for k in range(PSI, self.n_vehicles * AGENT_STATE_DIM, AGENT_STATE_DIM):
            psi = xl[k]
            if psi > math.pi:
                x[k] = psi - 2 * math.pi
            elif psi <= -math.pi:
                x[k] = psi + 2 * math.pi
        return x

    def _reward(self, x, u, x_next):
        progress = self._route_progress(x_next)
        #: each vehicle's progress along its route over the last step (the PettingZoo per-agent rewards)
        self.last_progress = [p - q for p, q in zip(progress, self._progress)]
        self._progress = progress
        return sum(self.last_progress)

    def _terminated(self, x):
        t = (self.steps + 1) * self.dt
        self._update_exits(x, t)
        if all(self.exited):
            return True
        d2min = self._collision_distance_sq
        z = x.tolist()
        for i, j in self.pairs:
            dx, dy = z[5 * i] - z[5 * j], z[5 * i + 1] - z[5 * j + 1]
            if dx * dx + dy * dy < d2min:
                self.collision = True
        if self.collision and self.config["terminate_on_collision"]:
            return True
        window = self._stop_window_steps
        if self.config["terminate_on_deadlock"] and len(self._trajectory) > window:
            if self._all_stopped(x, z, self._trajectory[-window - 1]):
                self.deadlock = True
                return True
        return False

    def _all_stopped(self, x: np.ndarray, z: list[float], past: np.ndarray) -> bool:
        """Whether every vehicle that has not exited moved less than ``stop_distance`` since ``past``.

        The rule is hypot(Δx, Δy) < stop (numpy's hypot). Δx² + Δy² on floats decides it wherever it
        lies outside stop²·(1 ± 10⁻⁹) — far beyond the few ulps by which it and hypot² can differ —, so
        only a distance within that band needs numpy's hypot, and the answer is always the hypot rule's.
        """
        stop = float(self.config["stop_distance"])
        lo, hi = stop * stop * (1.0 - 1e-9), stop * stop * (1.0 + 1e-9)
        p = past.tolist()
        for i, exited in enumerate(self.exited):
            if exited:
                continue
            dx, dy = z[5 * i] - p[5 * i], z[5 * i + 1] - p[5 * i + 1]
            d2 = dx * dx + dy * dy
            if d2 > hi:
                return False
            if not d2 < lo:  # within the band (or NaN): the hypot rule itself
                moved = np.hypot(x[0::AGENT_STATE_DIM] - past[0::AGENT_STATE_DIM], x[1::AGENT_STATE_DIM] - past[1::AGENT_STATE_DIM]).tolist()
                return all(m < stop for m, e in zip(moved, self.exited) if not e)
        return True

    def control_labels(self):
        """ω_i, a_i per vehicle i = 1…N (the joint input [ω₁, a₁, ω₂, a₂, …])."""
        return [label for i in range(1, self.n_vehicles + 1) for label in (f"ω{_subscript(i)}", f"a{_subscript(i)}")]

    def _extra_info(self):
        return {
            "exited": list(self.exited),
            "exit_times": list(self.exit_times),
            "success": all(self.exited),
            "deadlock": self.deadlock,
            "collision": self.collision,
            "rejected_ics": self.rejected_ics,
        }

    # ------------------------------------------------------------------ rendering
    def _draw(self, ax) -> None:
        from matplotlib.patches import Circle, Rectangle

        c = self.config
        w = float(c["lane_width"])
        traj = np.asarray(self._trajectory).reshape(len(self._trajectory), self.n_vehicles, AGENT_STATE_DIM)
        if self.free_layout:
            span = float(np.max(np.abs(np.concatenate([traj[..., :2].reshape(-1, 2), self.goals])))) + 1.0
            for i, g in enumerate(self.goals):
                ax.plot(g[0], g[1], "x", color=f"C{i}", ms=8)
        else:
            span = float(c["d0"]) + float(c["delta_d"]) + 3.0
            ax.set_facecolor("#7fb07f")
            ax.add_patch(Rectangle((-w, -span), 2 * w, 2 * span, color="0.35", zorder=0))
            ax.add_patch(Rectangle((-span, -w), 2 * span, 2 * w, color="0.35", zorder=0))
            for sign in (-1, 1):
                ax.plot([0, 0], [sign * w, sign * span], color="y", ls="--", lw=1, zorder=1)
                ax.plot([sign * w, sign * span], [0, 0], color="y", ls="--", lw=1, zorder=1)
        R = float(c["safe_radius"])
        for i in range(self.n_vehicles):
            color = f"C{i}"
            ax.plot(traj[:, i, 0], traj[:, i, 1], color=color, lw=1.2, zorder=2)
            x, y, psi = traj[-1, i, :3]
            ax.add_patch(Circle((x, y), R, color=color, alpha=0.8, zorder=3))
            ax.plot([x, x + 1.5 * R * math.cos(psi)], [y, y + 1.5 * R * math.sin(psi)], color="k", lw=1.5, zorder=4)
        ax.set_xlim(-span, span)
        ax.set_ylim(-span, span)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])

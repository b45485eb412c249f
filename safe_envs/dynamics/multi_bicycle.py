"""N dynamic bicycles (thesis (2.8)) as one control-affine model, batched, with exact Jacobians.

The joint state is the concatenation of thesis-ordered agent states (thesis §2.1.3,
z = [z_1 … z_p]),

    z = [x_1, y_1, ψ_1, β_1, v_1,  x_2, …,  v_N] ∈ ℝ^{5N},    u = [ω_1, a_1,  ω_2, a_2, …] ∈ ℝ^{2N},

and agent i's block evolves by (2.8) independently of the others (2.1). Author's-code ordered
joint vectors ([x, y, ψ, v, β] per agent, docs/sources.md §0.1) convert with
:func:`joint_to_code_order` / :func:`joint_from_code_order`.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from safe_envs.dynamics.bicycle import ACCEL, BETA, OMEGA, PSI, V, X, Y, DynamicBicycle, from_code_order, to_code_order
from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.errors import ConfigError

AGENT_STATE_DIM = 5
AGENT_CONTROL_DIM = 2
#: ``euler_step(x, action, lo, hi, dt, lr, n, u, xdot, out)``: one forward-Euler step of n bicycles as the
#: env's numpy path computes it, on floats, for :func:`safe_envs.native.compile_kernel`. It writes the
#: saturated control ``u`` (np.minimum(np.maximum(action, lo), hi) as branches: the same doubles for a
#: finite action and non-zero bounds, where no tie between signed zeros can arise), ẋ = f + g u of
#: :meth:`MultiBicycle.xdot_floats` ((2.8a–e), the same operations in their order), and ``out`` =
#: x + dt·ẋ with ψ_i wrapped to (−π, π] as ``IntersectionEnv._post_step`` does (docs/sources.md §0.2).
#: It returns False, with nothing the caller keeps, where some ψ_i or β_i is infinite: CPython's
#: cos/sin/tan raise there (numba's return NaN), so the numpy path must run and raise.
EULER_STEP_SOURCE = """
def euler_step(x, action, lo, hi, dt, lr, n, u, xdot, out):
    i = 0
    while i < n:
        if abs(x[5 * i + 2]) == math.inf or abs(x[5 * i + 3]) == math.inf:
            return False
        i += 1
    j = 0
    while j < 2 * n:
        a = action[j]
        a = lo[j] if a < lo[j] else a
        a = hi[j] if a > hi[j] else a
        u[j] = a
        j += 1
    i = 0
    while i < n:
        k = 5 * i
        psi = x[k + 2]
        beta = x[k + 3]
        v = x[k + 4]
        c = math.cos(psi)
        s = math.sin(psi)
        tb = math.tan(beta)
        d0 = v * (c - s * tb)
        d1 = v * (s + c * tb)
        d2 = v * tb / lr
        d3 = 0.0 + u[2 * i]
        d4 = 0.0 + u[2 * i + 1]
        xdot[k] = d0
        xdot[k + 1] = d1
        xdot[k + 2] = d2
        xdot[k + 3] = d3
        xdot[k + 4] = d4
        out[k] = x[k] + dt * d0
        out[k + 1] = x[k + 1] + dt * d1
        p = psi + dt * d2
        if p > math.pi:
            p = p - 2 * math.pi
        elif p <= -math.pi:
            p = p + 2 * math.pi
        out[k + 2] = p
        out[k + 3] = beta + dt * d3
        out[k + 4] = v + dt * d4
        i += 1
    return True
""".lstrip()
EULER_STEP_SIGNATURE = "boolean(float64[:], float64[:], float64[:], float64[:], float64, float64, int64, float64[::1], float64[::1], float64[::1])"


def agent_slice(i: int) -> slice:
    """Indices of agent i's block [x, y, ψ, β, v] in the joint state."""
    return slice(AGENT_STATE_DIM * i, AGENT_STATE_DIM * (i + 1))


def control_slice(i: int) -> slice:
    """Indices of agent i's [ω, a] in the joint control."""
    return slice(AGENT_CONTROL_DIM * i, AGENT_CONTROL_DIM * (i + 1))


def accel_indices(n_agents: int) -> list[int]:
    """Indices of every a_i in the joint control: the QP variables of the centralized controller (2.28)."""
    return [AGENT_CONTROL_DIM * i + ACCEL for i in range(n_agents)]


def joint_to_code_order(z: np.ndarray) -> np.ndarray:
    """Thesis-ordered joint state → author's-code order, agent by agent (docs/sources.md §0.1)."""
    z = np.asarray(z, dtype=float)
    blocks = z.reshape(z.shape[:-1] + (-1, AGENT_STATE_DIM))
    return to_code_order(blocks).reshape(z.shape)


def joint_from_code_order(z: np.ndarray) -> np.ndarray:
    """Author's-code ordered joint state → thesis order (the per-agent permutation is its own inverse)."""
    z = np.asarray(z, dtype=float)
    blocks = z.reshape(z.shape[:-1] + (-1, AGENT_STATE_DIM))
    return from_code_order(blocks).reshape(z.shape)


@functools.cache
def numpy_trig_is_libm(samples: int = 4096) -> bool:
    """Whether numpy's float64 cos, sin, tan equal ``math``'s on a grid of angles (strided views, as
    :meth:`MultiBicycle.f` reads them). Under it the float forms of f and ẋ (``math`` on Python floats)
    are the numpy forms bit for bit; checked once per process, else the numpy forms run."""
    grid = np.linspace(-7.0, 7.0, 5 * samples)
    view = grid[2::5]
    for fn, ref in ((np.cos, math.cos), (np.sin, math.sin), (np.tan, math.tan)):
        if fn(view).tolist() != [ref(v) for v in view.tolist()]:
            return False
    return True


class MultiBicycle(ControlAffineModel):
    """ż_i = f(z_i) + g(z_i) u_i for i = 1 … N, each block the dynamic bicycle (2.8)."""

    def __init__(self, n_agents: int, lr: float = 1.0) -> None:
        if int(n_agents) < 1:
            raise ConfigError(f"MultiBicycle needs at least one agent, got {n_agents}")
        self.n_agents = int(n_agents)
        self.lr = float(lr)
        self.state_dim = AGENT_STATE_DIM * self.n_agents
        self.control_dim = AGENT_CONTROL_DIM * self.n_agents
        self.agent = DynamicBicycle(lr)
        g = np.zeros((self.state_dim, self.control_dim))
        for i in range(self.n_agents):
            g[AGENT_STATE_DIM * i + BETA, AGENT_CONTROL_DIM * i + OMEGA] = 1.0  # (2.8d)
            g[AGENT_STATE_DIM * i + V, AGENT_CONTROL_DIM * i + ACCEL] = 1.0  # (2.8e)
        self._g = g
        self._g.setflags(write=False)

    def blocks(self, z: np.ndarray) -> np.ndarray:
        """View of the joint state as (..., N, 5) agent blocks."""
        z = np.asarray(z, dtype=float)
        if z.shape[-1] != self.state_dim:
            raise ConfigError(f"joint state must have {self.state_dim} entries, got shape {z.shape}")
        return z.reshape(z.shape[:-1] + (self.n_agents, AGENT_STATE_DIM))

    def f_floats(self, zl: list[float]) -> list[float]:
        """f(z) of (2.8a–c) for one joint state given as floats: the operations of the numpy form of
        :meth:`f` in its order ((v·tan β)/l_r, β̇ = v̇ = 0), on ``math`` (equal to numpy's under
        :func:`numpy_trig_is_libm`)."""
        cos, sin, tan, lr = math.cos, math.sin, math.tan, self.lr
        out = []
        for k in range(0, self.state_dim, AGENT_STATE_DIM):
            psi, beta, v = zl[k + PSI], zl[k + BETA], zl[k + V]
            c, s, tb = cos(psi), sin(psi), tan(beta)
            out += (v * (c - s * tb), v * (s + c * tb), v * tb / lr, 0.0, 0.0)  # (2.8a–c)
        return out

    def xdot_floats(self, zl: list[float], ul: list[float]) -> list[float]:
        """f(z) + g u for one joint state and control given as floats: as :meth:`xdot`, f of
        :meth:`f_floats` with g adding ω_i to β̇_i = 0.0 (2.8d) and a_i to v̇_i = 0.0 (2.8e) (the same
        0.0 + u, so a −0.0 input gives +0.0), in one pass."""
        cos, sin, tan, lr = math.cos, math.sin, math.tan, self.lr
        out = []
        for i in range(self.n_agents):
            k, j = AGENT_STATE_DIM * i, AGENT_CONTROL_DIM * i
            psi, beta, v = zl[k + PSI], zl[k + BETA], zl[k + V]
            c, s, tb = cos(psi), sin(psi), tan(beta)
            out += (v * (c - s * tb), v * (s + c * tb), v * tb / lr, 0.0 + ul[j + OMEGA], 0.0 + ul[j + ACCEL])
        return out

    def native_euler_step(self):
        """:data:`EULER_STEP_SOURCE` compiled to machine code (:func:`safe_envs.native.compile_kernel`;
        one kernel for every fleet size and l_r), or a str saying why not (numba missing or off, numpy's
        trig not libm's, so that the numpy path would compute other doubles)."""
        if not numpy_trig_is_libm():
            return "numpy's cos/sin/tan differ from the C library's here"
        from safe_envs.native import compile_kernel

        return compile_kernel(EULER_STEP_SOURCE, "euler_step", EULER_STEP_SIGNATURE)

    def _float_form(self, z: np.ndarray) -> bool:
        """Whether the float forms give this (1-D, float64, one joint state) input bit for bit."""
        return z.ndim == 1 and z.shape[0] == self.state_dim and numpy_trig_is_libm()

    def f(self, z):
        z = np.asarray(z, dtype=float)
        if self._float_form(z):  # one joint state: ~10 numpy calls on 4-element views cost more than the floats
            return np.array(self.f_floats(z.tolist()))
        if z.ndim == 1 and z.shape[0] == self.state_dim:  # one joint state: strided views, no reshape
            psi, beta, v = z[PSI::AGENT_STATE_DIM], z[BETA::AGENT_STATE_DIM], z[V::AGENT_STATE_DIM]
            c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
            out = np.zeros(self.state_dim)
            out[X::AGENT_STATE_DIM] = v * (c - s * tb)  # (2.8a)
            out[Y::AGENT_STATE_DIM] = v * (s + c * tb)  # (2.8b)
            out[PSI::AGENT_STATE_DIM] = v * tb / self.lr  # (2.8c)
            return out
        b = self.blocks(z)
        psi, beta, v = b[..., PSI], b[..., BETA], b[..., V]
        c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
        out = np.zeros(b.shape)
        out[..., X] = v * (c - s * tb)  # (2.8a)
        out[..., Y] = v * (s + c * tb)  # (2.8b)
        out[..., PSI] = v * tb / self.lr  # (2.8c)
        return out.reshape(np.shape(z))

    def xdot(self, x, u, theta=None):
        """f(z) + g u: g only routes ω_i to β̇_i (2.8d) and a_i to v̇_i (2.8e), so u is added there."""
        if theta is not None:
            return super().xdot(x, u, theta)
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if self._float_form(x) and u.shape == (self.control_dim,):
            return np.array(self.xdot_floats(x.tolist(), u.tolist()))
        dx = self.f(x)
        dx[..., BETA::AGENT_STATE_DIM] += u[..., OMEGA::AGENT_CONTROL_DIM]
        dx[..., V::AGENT_STATE_DIM] += u[..., ACCEL::AGENT_CONTROL_DIM]
        return dx

    def g(self, z):
        shape = np.shape(z)[:-1]
        return np.broadcast_to(self._g, shape + self._g.shape).copy() if shape else self._g.copy()

    def f_jacobian(self, z):
        b = self.blocks(z)
        lead = b.shape[:-2]
        blocks = self.agent.f_jacobian(b)  # (..., N, 5, 5)
        J = np.zeros(lead + (self.state_dim, self.state_dim))
        for i in range(self.n_agents):
            sl = agent_slice(i)
            J[..., sl, sl] = blocks[..., i, :, :]
        return J

    def g_jacobian(self, z):
        return np.zeros(np.shape(z)[:-1] + (self.state_dim, self.control_dim, self.state_dim))

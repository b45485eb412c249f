"""Native vector env of ``safe_envs/PotentialWell-v0``: N runs of (6.54) stepped with numpy.

``gym.make_vec("safe_envs/PotentialWell-v0", num_envs=N, vectorization_mode="vector_entry_point")``.

Sub-env i follows the arithmetic of :class:`~safe_envs.scenarios.potential_well.PotentialWellEnv`:
ẋ = x(e^{kx²} − 1) + (4 − x²)u from the same model, the same integrator, and the reference
x*(t) = A sin(2πt/T_r + θ) evaluated on floats by the single env's own ``reference`` (once per distinct
step count, see :meth:`~safe_envs.vector.base.NativeVectorEnv._at_unique_steps`), so states, rewards and
infos are bit-identical to N single envs. The scenario has no randomness; seeds only seed the
sub-envs' generators. A sub-env that falls into a well (|x| > ``divergence_limit``) terminates, as the
single env does, and only the sub-envs still running are stepped (the drift of a diverged state overflows).
"""

from __future__ import annotations

import numpy as np

from safe_envs.scenarios.potential_well import PotentialWellEnv, escaped_to_infinity
from safe_envs.vector.base import NativeVectorEnv


class PotentialWellVectorEnv(NativeVectorEnv):
    """N runs of §6.4.1.1 (see :class:`~safe_envs.scenarios.potential_well.PotentialWellEnv`).

    Extra infos: ``reference`` (N,) x*(t) after the step, ``diverged`` (N,)."""

    single_env_class = PotentialWellEnv

    def _reset_envs(self, mask: np.ndarray, options: dict | None) -> None:
        x0 = self.config["initial_state"] if not (options and "initial_state" in options) else options["initial_state"]
        self._state[mask] = np.atleast_1d(np.asarray(x0, dtype=float))

    def _derivative(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """f(x) + g(x)u of (6.54) on stacked states (g is 1 × 1: one product, as the single env's g @ u)."""
        model = self.safety_spec.model
        return model.f(x) + model.g(x)[:, :, 0] * u

    def _advance(self, x: np.ndarray, u: np.ndarray, active: np.ndarray) -> np.ndarray:
        # a sub-env falling in overflows its drift within the step: as the single env, ±inf (NaN → ±inf with
        # the sign of x), read by _diverged
        with np.errstate(over="ignore", invalid="ignore"):
            if active.all():
                return escaped_to_infinity(x, self._integrate(self._derivative, x, u))
            stepped = x.copy()
            stepped[active] = escaped_to_infinity(x[active], self._integrate(self._derivative, x[active], u[active]))
            return stepped

    def _rewards(self, x: np.ndarray, u: np.ndarray, stepped: np.ndarray) -> np.ndarray:
        dt, reference = self.dt, self.template.reference
        target = self._at_unique_steps(self.steps, lambda t: reference(t + dt))  # the single env's x*(t + dt)
        error = stepped[:, 0] - target
        # the single env squares a Python float, i.e. libm pow(e, 2.0), which differs from e·e by an ulp on
        # ~0.1 % of inputs; numpy's power with an array exponent calls the same pow (its scalar-2 fast path is e·e)
        return -dt * np.power(error, np.full_like(error, 2.0))

    def _diverged(self, x: np.ndarray) -> np.ndarray:
        return ~(np.abs(x[:, 0]) <= float(self.config["divergence_limit"]))  # NaN: fallen in, as the single env

    def _terminated(self, x: np.ndarray) -> np.ndarray:
        return self._diverged(x)

    def _extra_info(self) -> dict[str, np.ndarray]:
        return {"reference": self._at_unique_steps(self.steps, self.template.reference), "diverged": self._diverged(self._state)}

    def render(self):
        """Every sub-env's x at the current time against the reference and the limits ±2 (``rgb_array``)."""
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        from safe_envs.rendering import render_frame

        def draw(ax):
            ax.plot(self.t, self._state[:, 0], "b.", ms=2, label="x")
            ax.plot(self.t, self._extra_info()["reference"], "k+", ms=4, label="x*")
            limit = self.config["state_limit"]
            ax.axhline(limit, color="r")
            ax.axhline(-limit, color="r")
            ax.set_xlim(0, self.config["horizon"])
            ax.set_ylim(-4.5, 4.5)
            ax.set_xlabel("t [s]")
            ax.set_ylabel("x")

        return render_frame(draw)

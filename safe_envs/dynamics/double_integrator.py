"""The planar double integrator (thesis (4.55)): z = [x, y, v_x, v_y], u = [a_x, a_y].

Known model ż = f(z) + g(z)u with f(z) = [v_x, v_y, 0, 0] and g = [[0, 0], [0, 0], [1, 0], [0, 1]];
the unknown wind acceleration d(z) of (4.55) belongs to the plant, not to this model.
"""

from __future__ import annotations

import numpy as np

from safe_envs.dynamics.model import ControlAffineModel

_G = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
_F_JACOBIAN = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])


class PlanarDoubleIntegrator(ControlAffineModel):
    """ẋ = v_x, ẏ = v_y, v̇_x = a_x, v̇_y = a_y (the known part of (4.55))."""

    state_dim = 4
    control_dim = 2

    def f(self, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape)
        out[..., 0:2] = x[..., 2:4]
        return out

    def g(self, x):
        shape = np.shape(x)[:-1]
        return _G.copy() if not shape else np.broadcast_to(_G, shape + _G.shape).copy()

    def f_jacobian(self, x):
        shape = np.shape(x)[:-1]
        return _F_JACOBIAN.copy() if not shape else np.broadcast_to(_F_JACOBIAN, shape + (4, 4)).copy()

    def g_jacobian(self, x):
        return np.zeros(np.shape(x)[:-1] + (4, 2, 4))

    def expressions(self, x, code):
        return [x[2], x[3], "0.0", "0.0"], [["0.0", "0.0"], ["0.0", "0.0"], ["1.0", "0.0"], ["0.0", "1.0"]]

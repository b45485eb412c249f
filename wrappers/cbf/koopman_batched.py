"""Batched form of the Koopman CBF conditions (thesis §4.3, :mod:`wrappers.cbf.koopman`) for every
sub-env of a native vector env.

For each barrier h (the FF form (2.17) of a static disc, or a relative-degree-1 constraint) and every
sub-env, with the batched estimator's d̂(x) (4.41) and bound ξ(t) (4.43) of that sub-env:

* ``"naive"`` (``koopman-naive``, ``dd-km``, ``dd-kg``):  L_f h + L_g h u + ∂h/∂x d̂ ≥ −α(h);
* ``"robust"`` (``koopman-robust``, (4.48)–(4.49)):  … − |∂h/∂x|·1 ξ(t) ≥ −α(h);
* ``"robust-adaptive"`` (``koopman-robust-adaptive``, (4.50)–(4.51)), h_r = h − ½Tr(Ω⁻¹)ξ²:
  … − Tr(Ω⁻¹)ξξ̇ − |∂h/∂x|·1 ξ(t) ≥ −α(h_r).

One class for the five filters: it is built from the plan's :class:`~wrappers.cbf.koopman.KoopmanCBF`
and takes its barriers, mode, α and Tr(Ω⁻¹) (the single condition's ``bind``), so the variants differ
only in the single condition's options and in the estimator (the FxT law or a DD fit) they read. The
rows use the same operations in the same order as the single condition, the products over the state
coordinates as ``np.matmul`` over the stack (the single condition's ``@`` per sub-env).

The d̂ and ξ the rows used are kept in :attr:`BatchedKoopmanCBF.report` (the single filter's
``info["safety"]["koopman"]``, here as arrays over sub-envs).
"""

from __future__ import annotations

import numpy as np

from wrappers.cbf.koopman import KoopmanCBF


class BatchedKoopmanCBF:
    """The rows of one :class:`~wrappers.cbf.koopman.KoopmanCBF` for every sub-env (stateless: the
    state is the batched estimator's)."""

    def __init__(self, single: KoopmanCBF, estimator=None) -> None:
        self.single = single
        self.estimator = estimator
        self.barriers, self.mode, self.alpha = single.barriers, single.mode, single.alpha
        self.name = single.name
        self.labels = single._labels
        #: {"disturbance_estimate": (N, n) or None, "error_bound": (N,) or None} of the last rows
        self.report: dict = {"disturbance_estimate": None, "error_bound": None}

    def bind(self, spec, num_envs: int) -> None:
        self.single.bind(spec)  # checks Ω against the state dimension and forms Tr(Ω⁻¹)
        self._trace_omega_inv = self.single._trace_omega_inv

    def reset(self, mask: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        """Stateless."""

    def observe(self, stepped: np.ndarray, dt: float, u: np.ndarray) -> None:
        """Stateless."""

    def row(self, t: np.ndarray, x: np.ndarray, f: np.ndarray, g: np.ndarray):
        """(a (N, k, m), b (N, k), values (N, k)): L_g h, −(drift + α(h or h_r)), h or h_r."""
        h = np.stack([np.asarray(b.value(t, x), dtype=float) for b in self.barriers], axis=1)
        grads = np.stack([b.grad(t, x) for b in self.barriers], axis=1)  # (N, k, n)
        drift = np.matmul(grads, f[:, :, None])[:, :, 0]
        d_hat, xi = None, None
        if self.estimator is not None:
            d_hat = self.estimator.disturbance(x)
            drift = drift + np.matmul(grads, d_hat[:, :, None])[:, :, 0]
        values = h
        if self.mode != "naive":
            xi, xi_rate = self.estimator.bound(t, x)
            drift = drift - np.abs(grads).sum(axis=2) * xi[:, None]  # b_c(t) (4.49)
            if self.mode == "robust-adaptive":
                values = h - 0.5 * self._trace_omega_inv * xi[:, None] * xi[:, None]  # h_r (4.50)
                drift = drift - self._trace_omega_inv * xi[:, None] * xi_rate[:, None]
        self.report = {"disturbance_estimate": d_hat, "error_bound": xi}
        return np.matmul(grads, g), -(drift + self.alpha(values)), values

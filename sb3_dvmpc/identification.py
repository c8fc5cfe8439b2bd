"""Online identification of a prediction model's declared parameters from the replay buffer.

A model that declares ``model_parameters`` (:mod:`sb3_dvmpc.mpc.interface`) gives an ``identification_residual``:
the error of its one-step prediction of something the observation measures, zero at the plant's true parameters. The
fit is robust, regularised least squares on it over a batch of replayed one-step transitions,

    min_p  1/B sum_i rho(r_i(p)) + lambda / 2 sum_j ((p_j - prior_j) / s_j)^2,   lower <= p <= upper,

with ``rho`` Huber's loss divided by its threshold ``delta`` (``r^2 / (2 delta)`` within it, ``|r| - delta / 2``
beyond), so that the data term is of the residuals' own size whatever ``delta`` is and the prior's weight keeps its
meaning,

within a window around the parameters the MPC plans with now. A model's prediction can be flat in a parameter at
its prior (a lag's effect vanishes as its time constant goes to zero, so its gradient there says nothing), so the fit
first searches each parameter's window on a grid of ``grid_points`` values for the least median absolute residual
(robust to half the rows being outliers, and free of any residual scale), then refines the best point by a few
Gauss-Newton steps with iteratively reweighted residuals (Huber's weights), each taken only where it lowers the
objective (halved up to four times, else the refinement stops). It is shaped by what must never happen online:

* **The prior holds where the data say nothing.** A parameter whose information on the batch, the mean squared
  sensitivity ``mean_i (dr_i/dp_j)^2 s_j^2`` at its best over the window's grid, is below ``min_information`` is not
  excited (a straight path at constant speed tells nothing of a turning lag): it keeps its current value, and the
  prior's pull does not move it either.
* **No update jumps.** Each update moves a parameter by at most ``max_step * s_j`` (the window) and never out of its
  bounds.
* **No churn.** A fit that moves no parameter by ``min_change * s_j`` or more ends ``"unchanged"`` and is not applied,
  so that the MPC (and the gate's measured returns, which a changed model invalidates) changes only for a real update.
* **Corrupt data are not fitted.** Non-finite transitions are dropped (counted), the Huber loss discounts outliers
  (an actuator limit the residual does not model), and a fit that is not finite, or has fewer than ``min_rows``
  usable rows, is skipped and counted, never applied.

The batch is read from the buffer's one-step arrays (``observations``, ``actions``, ``next_observations``), not from
the n-step samples the critic trains on, and each action as the env took it (SB3 stores Box actions scaled to
``[-1, 1]``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .mpc.interface import ModelView

FIT_STATUSES: tuple[str, ...] = ("updated", "unchanged", "unexcited", "nonfinite", "too_few")
"""What a fit can end in: the parameters moved (some may be unexcited and kept), moved by less than ``min_change``,
none excited, the fit not finite, too few usable rows; only ``"updated"`` changes the parameters."""


@dataclass
class FitResult:
    """One identification update: its status (:data:`FIT_STATUSES`), the parameters after it, and what it saw."""

    status: str
    params: np.ndarray  # (n_p,) the parameters after the update (the input ones unless status == "updated")
    excited: np.ndarray  # (n_p,) bool: the parameters the batch informed
    rows: int  # transitions used
    dropped: int  # non-finite transitions dropped
    loss_before: float = float("nan")  # the robust objective at the input parameters
    loss_after: float = float("nan")
    information: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (n_p,) mean (dr/dp_j)^2 s_j^2


class ParameterIdentifier:
    """Fits a model's declared parameters to replayed transitions (see the module).

    :param model: the prediction model (a :class:`~sb3_dvmpc.mpc.interface.ModelView` or the model itself); it must
        declare ``model_parameters``
    :param prior_weight: ``lambda >= 0``, the pull toward the priors in units of ``s_j``, relative to the mean robust
        residual loss
    :param max_step: the largest change of a parameter per update, as a fraction of its scale ``s_j`` (> 0)
    :param huber_delta: the residual size (in the residual's units) beyond which a row counts as an outlier; ``None``
        sets it on each batch to 1.345 robust standard deviations (the median absolute residual / 0.6745)
    :param min_information: the information below which a parameter is not excited (residual units squared)
    :param iterations: Gauss-Newton steps per update (>= 1)
    :param min_rows: the fewest finite transitions a fit uses (>= 1)
    :param grid_points: values of each parameter's window searched before the Gauss-Newton steps (>= 2)
    :param min_change: the smallest change, as a fraction of a parameter's scale, that a fit applies (>= 0)
    """

    def __init__(
        self,
        model: object,
        prior_weight: float = 1e-4,
        max_step: float = 0.2,
        huber_delta: float | None = None,
        min_information: float = 1e-6,
        iterations: int = 3,
        min_rows: int = 32,
        grid_points: int = 9,
        min_change: float = 0.01,
    ) -> None:
        self.model = ModelView(model)
        self.specs = self.model.model_parameters
        if not self.specs:
            raise ValueError(f"{type(self.model.model).__name__} declares no model_parameters: there is nothing to identify.")
        checks = {
            "prior_weight": prior_weight >= 0,
            "max_step": max_step > 0,
            "huber_delta": huber_delta is None or huber_delta > 0,
            "min_information": min_information >= 0,
            "iterations": isinstance(iterations, int) and iterations >= 1,
            "min_rows": isinstance(min_rows, int) and min_rows >= 1,
            "grid_points": isinstance(grid_points, int) and grid_points >= 2,
            "min_change": min_change >= 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"ParameterIdentifier {name}={locals()[name]!r} is invalid: prior_weight and "
                                 "min_information >= 0, max_step > 0, huber_delta None or > 0, iterations and min_rows "
                                 "ints >= 1, grid_points an int >= 2, min_change >= 0.")  # fmt: skip
        self.prior_weight, self.max_step, self.huber_delta = float(prior_weight), float(max_step), huber_delta
        self.min_information, self.iterations, self.min_rows = float(min_information), iterations, min_rows
        self.grid_points, self.min_change = grid_points, float(min_change)
        self.priors = self.model.parameter_priors
        self.lower = np.array([s.lower for s in self.specs])
        self.upper = np.array([s.upper for s in self.specs])
        self.scale = np.array([s.typical for s in self.specs])
        self._residual = self._residual_function()

    def _residual_function(self) -> ca.Function:
        """``Function([obs, action, next_obs, p], [r (n_r,), J (n_r, n_p)])``, applied to a batch column by column."""
        f = self.model.identification_residual()
        args = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(4)]
        r = ca.vec(f(*args))
        return ca.Function("residual_jacobian", args, [r, ca.jacobian(r, args[3])])

    def residuals(
        self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray, params: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The residuals ``(B, n_r)`` and their Jacobians ``(B, n_r, n_p)`` of a batch at ``params``."""
        b = obs.shape[0]
        r, jac = self._residual(obs.T, actions.T, next_obs.T, np.asarray(params, dtype=float))
        n_r, n_p = self._residual.size_out(0)[0], len(self.specs)
        r = np.asarray(r).reshape(n_r, b, order="F").T
        jac = np.asarray(jac).reshape(n_r, b, n_p, order="F").transpose(1, 0, 2)
        return r, jac

    def fit(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray, params: np.ndarray) -> FitResult:
        """One update from ``params`` on the transitions ``(obs (B, obs_dim), actions (B, n_act), next_obs (B, obs_dim))``."""
        params = np.asarray(params, dtype=float).copy()
        obs, actions, next_obs = (np.asarray(a, dtype=float) for a in (obs, actions, next_obs))
        rows = np.isfinite(obs).all(1) & np.isfinite(actions).all(1) & np.isfinite(next_obs).all(1)
        none = np.zeros(len(self.specs), dtype=bool)
        n_ok, dropped = int(rows.sum()), int((~rows).sum())
        if n_ok < self.min_rows:
            return FitResult("too_few", params, none, n_ok, dropped)
        obs, actions, next_obs = obs[rows], actions[rows], next_obs[rows]
        r, jac = self.residuals(obs, actions, next_obs, params)
        if not (np.isfinite(r).all() and np.isfinite(jac).all()):
            return FitResult("nonfinite", params, none, n_ok, dropped)
        batch = (obs, actions, next_obs)
        cap = self.max_step * self.scale
        lo, hi = np.maximum(self.lower, params - cap), np.minimum(self.upper, params + cap)  # the update's window
        p, information = self._search(batch, params, lo, hi, self._information(jac))
        excited = information > self.min_information
        if not excited.any():
            return FitResult("unexcited", params, excited, n_ok, dropped, information=information)
        p[~excited] = params[~excited]
        r_start = r
        r, jac = self.residuals(*batch, p)
        delta = self._delta(r)  # the Huber threshold of the search's point, for the refinement and both losses
        loss_before, loss = self._loss(r_start, params, delta), self._loss(r, p, delta)
        for _ in range(self.iterations):
            step = np.clip(self._gauss_newton(r, jac, p, excited, delta), lo, hi) - p
            for _ in range(5):
                q = p + step
                r_q, jac_q = self.residuals(*batch, q)
                loss_q = self._loss(r_q, q, delta)
                if np.isfinite(loss_q) and np.isfinite(jac_q).all() and loss_q <= loss:
                    break
                step = step / 2
            else:
                break  # no step lowers the objective: the point is as good as the refinement gets
            p, r, jac, loss = q, r_q, jac_q, loss_q
        if not (np.isfinite(p).all() and np.isfinite(loss)):
            return FitResult("nonfinite", params, excited, n_ok, dropped, loss_before, information=information)
        if np.max(np.abs(p - params) / self.scale) < self.min_change:
            return FitResult("unchanged", params, excited, n_ok, dropped, loss_before, loss, information)
        return FitResult("updated", p, excited, n_ok, dropped, loss_before, loss, information)

    def _information(self, jac: np.ndarray) -> np.ndarray:
        return np.mean(np.sum(jac**2, axis=1), axis=0) * self.scale**2  # (n_p,)

    def _delta(self, r: np.ndarray) -> float:
        if self.huber_delta is not None:
            return float(self.huber_delta)
        return max(1.345 * float(np.median(np.abs(r))) / 0.6745, 1e-12)

    def _search(
        self, batch: tuple[np.ndarray, ...], params: np.ndarray, lo: np.ndarray, hi: np.ndarray, information: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each parameter in turn set to the value of the least median absolute residual among ``grid_points`` in its
        window (the others held), and each parameter's largest information over its grid."""
        p, information = params.copy(), information.copy()
        for j in range(len(self.specs)):
            best, best_loss = p[j], np.inf
            for value in np.linspace(lo[j], hi[j], self.grid_points):
                q = p.copy()
                q[j] = value
                r, jac = self.residuals(*batch, q)
                loss = float(np.median(np.abs(r)))
                if np.isfinite(r).all() and np.isfinite(jac).all():
                    information[j] = max(information[j], self._information(jac)[j])
                    if loss < best_loss:
                        best, best_loss = value, loss
            p[j] = best
        return p, information

    def _gauss_newton(self, r: np.ndarray, jac: np.ndarray, p: np.ndarray, excited: np.ndarray, delta: float) -> np.ndarray:
        """One reweighted Gauss-Newton step in the excited parameters (the caller keeps it in the window)."""
        b = r.shape[0]
        weights = 1.0 / np.maximum(np.abs(r), delta)  # (B, n_r): the IRLS weights of rho
        j = jac[:, :, excited].reshape(-1, int(excited.sum()))  # (B n_r, n_e)
        w, res = weights.reshape(-1), r.reshape(-1)
        reg = self.prior_weight / self.scale[excited] ** 2
        hess = j.T @ (w[:, None] * j) / b + np.diag(reg)
        grad = j.T @ (w * res) / b + reg * (p[excited] - self.priors[excited])
        out = p.copy()
        out[excited] += np.linalg.lstsq(hess, -grad, rcond=None)[0]
        return out

    def _loss(self, r: np.ndarray, p: np.ndarray, delta: float) -> float:
        a = np.abs(r)
        huber = np.where(a <= delta, 0.5 * a**2 / delta, a - 0.5 * delta)
        return float(np.mean(huber.sum(axis=1)) + 0.5 * self.prior_weight * np.sum(((p - self.priors) / self.scale) ** 2))

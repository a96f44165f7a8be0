"""The plate-consistent light fit: scales of the light clusters and albedos
of the seen surfaces such that the reconstructed room re-renders the photo.

Model (one bounce of the radiosity equation over the room's observed
radiance; Karsch et al. 2011, "Rendering synthetic objects into legacy
photographs", doi:10.1145/2024156.2024191, refine light intensities the same
way)::

    B_ic = rho_{r(i) c} / pi * (E0_ic + sum_k s_k E_kic)

``B_ic`` the photo's linear radiance at receiver ``i`` (channel ``c``),
``E0`` the irradiance from what the photo saw unclipped (fixed: observed),
``E_k`` the irradiance from basis ``k`` at unit scale (a light cluster, the
fill of the unseen background, a hypothesis of missing light), ``s_k >= 0``
its scale and ``rho_rc`` the albedo of region ``r``, in ``[RHO_MIN, RHO_MAX]``.

Least squares on the relative residual ``(model - B) / (B + floor)``,
robust (Huber at the data's sigma, by iteratively reweighted least squares,
each round scipy's bounded trust-region solver), with Gaussian priors, kept
quadratic: ``s_k`` toward its prior mean (1 for a seen light: today's HDR
estimate; lower for a copy the fill made, 0 for missing light), ``rho``
toward ``RHO_PRIOR``. A basis with ``log_prior`` (a seen light, whose
estimate is wrong by a factor: the itm boosts a clipped white wall as much
as a window) has its prior on ``log(s + LOG_PRIOR_FLOOR)``: halving and
doubling cost alike, and going to 0 costs what the factor 1/50 does.
The data residuals count as ``EFFECTIVE_SAMPLES`` independent samples in
all (neighbouring pixels share their errors: texture, depth, gloss), so a
prior is not drowned by the pixel count. The data's sigma is ``DATA_SIGMA``
or, where the model explains the plate worse, the residuals' own robust
scale ``1.4826 median |r|`` (re-estimated each round: Huber 1981, "Robust
Statistics", section 7.7; statsmodels' RLM does the same): a room whose
depth is a guessed box re-renders its photo to 25-45 % (the hdr suite's
real panoramas), and there a 10 % sigma let the data zero the brightest
lights' boost against a residual gain of a few percent.

Huber's loss caps an outlier's pull but never drops it: receivers the
geometry cannot explain (a table the box room lacks, its shadow on the
floor) still pull every scale. So ``BIWEIGHT_ROUNDS`` more rounds start from
the Huber fit with Tukey's biweight (Beaton and Tukey 1974, Technometrics
16(2); the MM-estimator's pattern: a convex start, then a redescending
loss), and their fit is kept when it re-renders the photo to at most
``OUTLIER_GAIN`` x the Huber fit's median residual; otherwise the Huber fit
stays (more efficient when the errors are only noise). docs/stages.md has
the measurements.

Reported per basis: the scale, its standard error (Gauss-Newton covariance
``(J^T J)^-1`` at the solution) and whether the data or the prior set it:
the data, when they at least halve the prior's sigma.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: albedo bounds and prior (interiors: walls 0.3-0.8, floors 0.1-0.4)
RHO_MIN, RHO_MAX = 0.03, 0.9
RHO_PRIOR, RHO_SIGMA = 0.4, 0.25
#: relative model error of one receiver (texture, gloss and depth errors ~10 %)
DATA_SIGMA = 0.1
#: the receivers count as this many independent samples in all (30 weighed the albedo prior over the
#: data: eval room 5 let missing light in and fitted 1.61x the true energy, against 0.82x at 200)
EFFECTIVE_SAMPLES = 200
#: a normal distribution's sigma per median absolute deviation
MAD_TO_SIGMA = 1.4826
#: rounds of iteratively reweighted least squares with Huber weights on the data (the priors stay quadratic)
IRLS_ROUNDS = 4
#: then rounds with Tukey's biweight from the Huber fit, whose solution is kept when it re-renders the
#: photo to at most ``OUTLIER_GAIN`` x the Huber fit's median residual (module docstring)
BIWEIGHT_ROUNDS = 2
BIWEIGHT_C = 4.685
OUTLIER_GAIN = 0.7
#: relative-residual floor: B below this radiance counts as this (dark pixels are noise)
RADIANCE_FLOOR = 1e-3
#: a log prior is on log(s + this): finite at s = 0, where a light the photo clipped by mistake belongs
LOG_PRIOR_FLOOR = 0.02


@dataclass
class Basis:
    """One unknown scale: ``name``, ``kind`` (``seen``, ``copy``, ``fill``,
    ``missing``), prior mean and sigma, its irradiance ``E (R, 3)`` at the
    receivers at unit scale; ``log_prior``: the prior is on
    ``log(s + LOG_PRIOR_FLOOR)`` (median ``prior_mean``, sigma
    ``prior_sigma`` in log units), for a scale whose error is a factor."""

    name: str
    kind: str
    prior_mean: float
    prior_sigma: float
    irradiance: np.ndarray
    log_prior: bool = False


@dataclass
class FitResult:
    scales: np.ndarray
    stderr: np.ndarray
    set_by: list
    albedo: np.ndarray            # (n_regions, 3)
    residual_rel: float           # median |relative residual| at the solution
    residual_rel_before: float    # the same with every scale at 1 (today's estimate)
    iterations: int
    status: str
    data_sigma: float = DATA_SIGMA  # the relative sigma the data were weighed with (module docstring)
    estimator: str = "huber"      # the robust loss kept: "huber" or "biweight" (module docstring)
    residual_rel_huber: float = float("nan")  # the Huber fit's median |relative residual|
    notes: list = field(default_factory=list)


def model_radiance(albedo_region, region, e0, bases_e, scales) -> np.ndarray:
    """``rho/pi * (E0 + sum_k s_k E_k)`` at the receivers, ``(R, 3)``."""
    total = e0 + np.tensordot(scales, bases_e, axes=(0, 0)) if len(scales) else e0
    return albedo_region[region] / np.pi * total


def best_albedo(observed, region, n_regions, irradiance) -> np.ndarray:
    """Per-region albedo minimising the relative squared error for a given
    irradiance, clipped to the bounds: ``rho = pi sum(B E / w) / sum(E^2 / w)``,
    ``w = (B + floor)^2``."""
    weight = 1.0 / (observed + RADIANCE_FLOOR) ** 2
    num = np.zeros((n_regions, 3))
    den = np.zeros((n_regions, 3))
    np.add.at(num, region, observed * irradiance / np.pi * weight)
    np.add.at(den, region, (irradiance / np.pi) ** 2 * weight)
    rho = np.where(den > 0, num / np.maximum(den, 1e-300), RHO_PRIOR)
    return np.clip(rho, RHO_MIN, RHO_MAX)


def fit(observed: np.ndarray, region: np.ndarray, n_regions: int, e0: np.ndarray, bases: list,
        max_iterations: int = 200) -> FitResult:
    """Solve the light fit (module docstring), with BLAS on one thread.

    The trust-region solver takes an SVD of the ``(3R + K + 3N) x (K + 3N)``
    Jacobian each iteration, a few thousand rows by a few dozen columns:
    OpenBLAS spreads that over its threads, whose synchronisation costs more
    than the work (9 ms on one thread against 70-100 ms on two, on this
    2-core machine with other work running), so the fit pins BLAS to one
    thread (threadpoolctl) while it runs.

    Parameters
    ----------
    observed : (R, 3) array
        Linear radiance of the receivers in the photo (ACEScg).
    region : (R,) int array
        Albedo region of each receiver, in ``range(n_regions)``.
    e0 : (R, 3) array
        Irradiance from the fixed, observed part of the room.
    bases : list of Basis
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _fit(observed, region, n_regions, e0, bases, max_iterations)


def _fit(observed, region, n_regions, e0, bases, max_iterations) -> FitResult:
    from scipy.optimize import least_squares

    k = len(bases)
    bases_e = np.stack([b.irradiance for b in bases]) if k else np.zeros((0,) + e0.shape)
    prior_mean = np.array([b.prior_mean for b in bases], np.float64)
    prior_sigma = np.array([b.prior_sigma for b in bases], np.float64)
    n_data = observed.size
    # each data residual weighs as 1/(n_data/EFFECTIVE_SAMPLES) of an independent sample
    sample_weight = np.sqrt(min(1.0, EFFECTIVE_SAMPLES / max(n_data, 1)))
    data_sigma = DATA_SIGMA
    inv_obs = 1.0 / (observed + RADIANCE_FLOOR)

    def unpack(theta):
        return theta[:k], theta[k:].reshape(n_regions, 3)

    weights = np.ones_like(observed)  # IRLS weights (square roots) of the data residuals; the priors stay quadratic

    log_prior = np.array([b.log_prior for b in bases], bool)

    def prior_residuals(scales):
        linear = (scales - prior_mean) / prior_sigma
        logged = np.log((scales + LOG_PRIOR_FLOOR) / (prior_mean + LOG_PRIOR_FLOOR)) / prior_sigma
        return np.where(log_prior, logged, linear)

    def prior_derivatives(scales):
        return np.where(log_prior, 1.0 / ((scales + LOG_PRIOR_FLOOR) * prior_sigma), 1.0 / prior_sigma)

    def residuals(theta):
        scales, rho = unpack(theta)
        data = (model_radiance(rho, region, e0, bases_e, scales) - observed) * inv_obs * (sample_weight / data_sigma) * weights
        return np.concatenate([data.ravel(), prior_residuals(scales), ((rho - RHO_PRIOR) / RHO_SIGMA).ravel()])

    def jacobian(theta):
        scales, rho = unpack(theta)
        n_rows = n_data + k + 3 * n_regions
        jac = np.zeros((n_rows, len(theta)))
        scaled = inv_obs * (sample_weight / data_sigma) * weights  # (R, 3)
        for j in range(k):
            jac[:n_data, j] = (rho[region] / np.pi * bases_e[j] * scaled).ravel()
        total = e0 + (np.tensordot(scales, bases_e, axes=(0, 0)) if k else 0.0)
        dr = total / np.pi * scaled                                       # d residual / d rho_(r(i), c)
        rows = np.arange(n_data).reshape(-1, 3)
        for c in range(3):
            jac[rows[:, c], k + region * 3 + c] = dr[:, c]
        jac[n_data + np.arange(k), np.arange(k)] = prior_derivatives(scales)
        jac[n_data + k + np.arange(3 * n_regions), k + np.arange(3 * n_regions)] = 1.0 / RHO_SIGMA
        return jac

    start_scales = np.clip(prior_mean, 0.0, None)
    total0 = e0 + (np.tensordot(np.ones(k), bases_e, axes=(0, 0)) if k else 0.0)
    rho0 = best_albedo(observed, region, n_regions, total0)
    before = np.abs(model_radiance(rho0, region, e0, bases_e, np.ones(k)) - observed) * inv_obs
    theta0 = np.concatenate([start_scales, rho0.ravel()])
    lower = np.concatenate([np.zeros(k), np.full(3 * n_regions, RHO_MIN)])
    upper = np.concatenate([np.full(k, np.inf), np.full(3 * n_regions, RHO_MAX)])
    theta0 = np.clip(theta0, lower, np.where(np.isfinite(upper), upper, theta0 + 1))
    nfev = 0

    def irls_round(theta, weights_sqrt):
        """One solve at the current weights; then the data's robust sigma and the next weights
        (``weights_sqrt`` of the standardised residuals: the square roots, as they act on residuals)."""
        nonlocal nfev, data_sigma, weights
        sol = least_squares(residuals, theta, jac=jacobian, bounds=(lower, upper), max_nfev=max_iterations,
                            x_scale="jac")
        nfev += sol.nfev
        scales, rho = unpack(sol.x)
        relative = np.abs(model_radiance(rho, region, e0, bases_e, scales) - observed) * inv_obs
        data_sigma = max(DATA_SIGMA, MAD_TO_SIGMA * float(np.median(relative)))
        weights = weights_sqrt(relative / data_sigma)
        return sol, relative

    for _irls in range(IRLS_ROUNDS):
        sol, relative = irls_round(theta0, huber_weights_sqrt)
        theta0 = sol.x
    huber_fit = (sol, relative, data_sigma, weights)
    weights = biweight_weights_sqrt(relative / data_sigma)  # the redescending rounds start from the Huber fit
    for _irls in range(BIWEIGHT_ROUNDS):
        sol, relative = irls_round(theta0, biweight_weights_sqrt)
        theta0 = sol.x
    residual_huber = float(np.median(huber_fit[1]))
    estimator = "biweight"
    if float(np.median(relative)) > OUTLIER_GAIN * residual_huber:
        sol, relative, data_sigma, weights = huber_fit
        estimator = "huber"
    scales, rho = unpack(sol.x)
    jac = jacobian(sol.x)
    try:
        cov = np.linalg.pinv(jac.T @ jac)
        stderr = np.sqrt(np.clip(np.diag(cov)[:k], 0.0, None))
    except np.linalg.LinAlgError:
        stderr = np.full(k, np.nan)
    # the data set a scale when they at least halve its prior uncertainty (posterior sd <= sigma / 2,
    # i.e. the data's Fisher information >= 3x the prior's 1 / sigma^2); a log prior's sd is in log units
    spread = np.where(log_prior, stderr / (scales + LOG_PRIOR_FLOOR), stderr)
    set_by = ["data" if spread[j] <= 0.5 * prior_sigma[j] else "prior" for j in range(k)]
    after = np.abs(model_radiance(rho, region, e0, bases_e, scales) - observed) * inv_obs
    return FitResult(scales=scales, stderr=stderr, set_by=set_by, albedo=rho,
                     residual_rel=float(np.median(after)), residual_rel_before=float(np.median(before)),
                     iterations=int(nfev), status=str(sol.message), data_sigma=data_sigma, estimator=estimator,
                     residual_rel_huber=residual_huber)


def huber_weights_sqrt(standardised: np.ndarray) -> np.ndarray:
    """Huber's weights at 1 sigma, as square roots (they multiply residuals):
    ``w(u) = 1`` for ``|u| <= 1``, ``1 / |u|`` beyond (Huber 1981, "Robust
    Statistics", 7.7): a residual beyond one sigma counts linearly."""
    return np.sqrt(np.where(standardised <= 1.0, 1.0, 1.0 / np.maximum(standardised, 1e-12)))


def biweight_weights_sqrt(standardised: np.ndarray) -> np.ndarray:
    """Tukey's biweight at ``BIWEIGHT_C`` sigma, as square roots: ``w(u) = (1 -
    (u / c)^2)^2`` for ``|u| < c``, 0 beyond (Beaton and Tukey 1974,
    Technometrics 16(2); ``c = 4.685``: 95 % efficiency at normal errors)."""
    return np.where(standardised < BIWEIGHT_C, 1.0 - (standardised / BIWEIGHT_C) ** 2, 0.0)

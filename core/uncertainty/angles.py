"""Angle uncertainty of one rotary-laser transmitter: seed 003 (Muelaner et al. 2009), §3.

The measurement model is 003's eqs 1–12. The head turns clockwise (003 eq 4 rotates by −a);
the strobe fires as fan 1 passes +X at ``t0``; fan 1 crosses the receiver at ``t1``, fan 2
at ``t2``; the head speed is ``ω = α3 / t3`` (eq 11), the time ``t3`` the head takes to turn
through the counting interval ``α3``:

    a1 = (t1 − t0) ω,   a2 = (t2 − t0) ω − α0                               (eqs 3, 5)
    n1T = M(a1) (0, −sin α1, cos α1),   n2T = M(a2) (0, sin α2, −cos α2)   (eqs 1–2, 4, 6)
    x = n1T × n2T,  elevation φ = atan(x3 / √(x1² + x2²)),  azimuth θ = −atan2(x2, x1)

with ``M(a) = [[cos a, sin a, 0], [−sin a, cos a, 0], [0, 0, 1]]``. The azimuth here is 003's
(eq 10): counted clockwise seen from +Z, the head's sense of rotation, so a target at
azimuth θ is met by fan 1 about θ after the strobe. FieldCal's own azimuth
(:meth:`core.instruments.transmitter.Transmitter.azimuth_elevation`) is counter-clockwise,
−θ; the two readings describe the same transmitter, ``Transmitter.from_alphas`` (verified
against eqs 1–10 in ``tests/core/instruments/test_transmitter.py``), which gives the nominal
crossing times here.

**Inputs** (:class:`AngleModelInputs`, defaults 003 Table 1): standard uncertainties of the
four times and of the four internal angles, independent and normal; the head speed ω.
Two kinds of averaging, which 003 keeps apart:

* ``speed_revolutions`` k (003 Fig 5a): ω is counted over k revolutions, α3 = 2πk and
  t3 = α3/ω, each keeping its own standard uncertainty — eq 12 then falls as 1/k.
* ``revolutions`` N: a reading is the mean of N revolutions' scan angles, as the capture
  forms it (each revolution its own strobe, crossings and head-speed count, then the scan
  angles averaged and the direction computed from the means). The timing errors are new
  every revolution and average out; the internal angles are properties of the transmitter
  and do not (003 §6 sees the same floor in its experiments).

**Propagation.** :func:`monte_carlo_angles` draws every input (default 10 000 trials, 003's
choice after its Fig 3 convergence study), vectorized over trials and targets alike, with
the same draws at every target so that differences between targets are the model's, not the
draws'. :func:`gum_angles` is the first-order GUM propagation with the analytic Jacobian of
the model above. :func:`angle_uncertainty` runs both and says where they disagree beyond the
Monte Carlo's own sampling error — where the model is not linear over the input
uncertainties (e.g. near a fan's elevation limit with large timing errors), which is when to
trust the Monte Carlo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import stats

from core.errors import InputError
from core.instruments.transmitter import TWO_PI, Transmitter, wrap_angle

#: Names of the eight inputs of 003 Table 1, in the order budgets use.
INPUT_NAMES = ("t0", "t1", "t2", "t3", "alpha0", "alpha1", "alpha2", "alpha3")
#: 003 §3: "10 000 trials ... a reasonable compromise between accuracy and computational
#: expense" (its Fig 3).
DEFAULT_TRIALS = 10_000
#: Coverage probability of the expanded uncertainties.
COVERAGE = 0.95
#: GUM and Monte Carlo count as agreeing when they differ by less than this fraction of the
#: GUM value beyond the Monte Carlo's sampling error (GUM Supplement 1 §8 compares the
#: coverage interval end points with a tolerance; 5 % is a quarter of a significant digit
#: for a two-digit uncertainty).
DEFAULT_AGREEMENT_TOLERANCE = 0.05

# Elements of a (trials × targets) block evaluated at once: bounds memory (≈ 20 float
# temporaries of this size) while keeping numpy's loops long.
_BLOCK_ELEMENTS = 1 << 18
# Revolutions drawn at once when a reading averages many revolutions.
_REVOLUTION_BLOCK = 64


@dataclass(frozen=True)
class AngleModelInputs:
    """Nominal values and standard uncertainties of 003's angle model (Table 1 by default).

    Times in s, angles in rad, ω in rad/s. ``sigma_*`` are standard uncertainties (one
    standard deviation, normal). ``speed_revolutions`` (k) and ``revolutions`` (N) are
    explained in the module docstring.
    """

    omega: float = 314.0
    sigma_t0: float = 10e-9
    sigma_t1: float = 10e-9
    sigma_t2: float = 10e-9
    sigma_t3: float = 10e-9
    alpha0: float = np.pi / 2
    alpha1: float = np.pi - np.pi / 6
    alpha2: float = np.pi / 6
    sigma_alpha0: float = 485e-9
    sigma_alpha1: float = 485e-9
    sigma_alpha2: float = 485e-9
    sigma_alpha3: float = 485e-9
    speed_revolutions: int = 1
    revolutions: int = 1
    transmitter: Transmitter = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.omega) and self.omega > 0):
            raise InputError(
                f"The head's angular velocity must be positive; got {self.omega} rad/s.",
                "003 Table 1 has 314 rad/s (3000 r/min).",
            )
        for name in ("t0", "t1", "t2", "t3", "alpha0", "alpha1", "alpha2", "alpha3"):
            value = getattr(self, f"sigma_{name}")
            if not (math.isfinite(value) and value >= 0):
                raise InputError(
                    f"The standard uncertainty of {name} must be finite and not negative; "
                    f"got {value}."
                )
        for name in ("speed_revolutions", "revolutions"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise InputError(f"{name} must be a whole number of at least 1; got {value}.")
            object.__setattr__(self, name, int(value))
        # Raises InputError for fans that are parallel or perpendicular to the axis.
        tx = Transmitter.from_alphas(self.alpha0, self.alpha1, self.alpha2, name="003 model")
        object.__setattr__(self, "transmitter", tx)

    @classmethod
    def table1(cls, **changes) -> AngleModelInputs:
        """003 Table 1, with any field changed by keyword (e.g. ``omega=200``)."""
        return cls(**changes)

    def replace(self, **changes) -> AngleModelInputs:
        return replace(self, **changes)

    def with_timer_sigma(self, sigma_s: float) -> AngleModelInputs:
        """All four times with the same standard uncertainty (003 Fig 5c)."""
        return self.replace(sigma_t0=sigma_s, sigma_t1=sigma_s, sigma_t2=sigma_s, sigma_t3=sigma_s)

    def with_internal_sigma(self, sigma_rad: float) -> AngleModelInputs:
        """All four internal angles with the same standard uncertainty (003 Fig 5d)."""
        return self.replace(
            sigma_alpha0=sigma_rad,
            sigma_alpha1=sigma_rad,
            sigma_alpha2=sigma_rad,
            sigma_alpha3=sigma_rad,
        )

    @property
    def alpha3(self) -> float:
        """The counting interval of the head speed, 2π per counted revolution (rad)."""
        return TWO_PI * self.speed_revolutions

    @property
    def t3(self) -> float:
        """Nominal time for the head to turn through α3 (Table 1: α3/ω), s."""
        return self.alpha3 / self.omega

    @property
    def head_speed_sigma(self) -> float:
        """Standard uncertainty of ω from one count, rad/s: 003 eq 12."""
        return self.omega / self.alpha3 * math.hypot(self.sigma_alpha3, self.omega * self.sigma_t3)

    def sigmas(self) -> np.ndarray:
        """(8,) standard uncertainties of :data:`INPUT_NAMES` for one revolution."""
        return np.array([getattr(self, f"sigma_{name}") for name in INPUT_NAMES])

    def reading_sigmas(self) -> np.ndarray:
        """(8,) standard uncertainties as they act on a reading averaged over N revolutions:
        the timing ones divided by √N, the internal angles unchanged."""
        s = self.sigmas()
        s[:4] /= math.sqrt(self.revolutions)
        return s

    def describe(self) -> str:
        """One line of the assumptions, for reports and plot captions."""
        return (
            f"003 model: ω = {self.omega:g} rad/s, timing σ = "
            f"{self.sigma_t0 * 1e9:g}/{self.sigma_t1 * 1e9:g}/{self.sigma_t2 * 1e9:g}/"
            f"{self.sigma_t3 * 1e9:g} ns (t0/t1/t2/t3), internal-angle σ = "
            f"{self.sigma_alpha0 * 1e9:g}/{self.sigma_alpha1 * 1e9:g}/"
            f"{self.sigma_alpha2 * 1e9:g}/{self.sigma_alpha3 * 1e9:g} nrad (α0/α1/α2/α3), "
            f"head speed counted over {self.speed_revolutions} revolution(s), "
            f"{self.revolutions} revolution(s) averaged per reading"
        )


# ---------------------------------------------------------------------------- the model
def direction_003(a1, a2, alpha1, alpha2) -> tuple[np.ndarray, np.ndarray]:
    """003 eqs 1–10: (azimuth, elevation) in rad from the fans' rotations a1, a2 (eqs 3, 5)
    and inclinations α1, α2; any broadcastable shapes. Azimuth is 003's (clockwise) in
    (−π, π]."""
    x1, x2, x3 = _direction_vector(a1, a2, alpha1, alpha2)
    return -np.arctan2(x2, x1), np.arctan2(x3, np.hypot(x1, x2))


def _direction_vector(a1, a2, alpha1, alpha2):
    """x = n1T × n2T (eq 7) written out: with P = sin α1 cos α2, Q = cos α1 sin α2,
    x = (P cos a1 − Q cos a2, Q sin a2 − P sin a1, sin α1 sin α2 sin(a2 − a1))."""
    s1, c1 = np.sin(alpha1), np.cos(alpha1)
    s2, c2 = np.sin(alpha2), np.cos(alpha2)
    P = s1 * c2
    Q = c1 * s2
    x1 = P * np.cos(a1) - Q * np.cos(a2)
    x2 = Q * np.sin(a2) - P * np.sin(a1)
    x3 = s1 * s2 * np.sin(a2 - a1)
    return x1, x2, x3


def _check_targets(inputs: AngleModelInputs, azimuth, elevation):
    if not isinstance(inputs, AngleModelInputs):
        raise InputError("The inputs must be an AngleModelInputs (e.g. AngleModelInputs()).")
    try:
        az, el = np.broadcast_arrays(
            np.asarray(azimuth, dtype=float), np.asarray(elevation, dtype=float)
        )
    except ValueError:
        raise InputError(
            f"Azimuths of shape {np.shape(azimuth)} and elevations of shape "
            f"{np.shape(elevation)} do not broadcast together."
        ) from None
    if not (np.all(np.isfinite(az)) and np.all(np.isfinite(el))):
        raise InputError("Target azimuths and elevations must be finite numbers (rad).")
    return az, el


def nominal_times(inputs: AngleModelInputs, azimuth, elevation) -> tuple[np.ndarray, np.ndarray]:
    """Nominal crossing times (t1, t2) in s after the strobe (t0 = 0) of targets at 003
    azimuth and elevation (rad): the scan angles of ``Transmitter.from_alphas`` over ω.

    Raises :class:`core.errors.UnreachablePointError` for a target beyond a fan's elevation
    limit (±30° for Table 1's fans).
    """
    az, el = _check_targets(inputs, azimuth, elevation)
    tx = inputs.transmitter
    points = tx.point_from_direction(-az.ravel(), el.ravel(), 1000.0)  # FieldCal azimuth: −θ
    theta = tx.predict_angles(points)
    return (theta[:, 0] / inputs.omega).reshape(az.shape), (theta[:, 1] / inputs.omega).reshape(
        az.shape
    )


# ---------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class MonteCarloAngles:
    """Monte Carlo propagation of 003's inputs to azimuth and elevation.

    Shapes: ``B`` is the broadcast shape of the targets. The last axis of (…, 2) arrays is
    (azimuth, elevation), rad; azimuth errors are wrapped to (−π, π].

    Attributes:
        azimuth, elevation: (*B,) the targets (003's clockwise azimuth), rad.
        std: (*B, 2) standard deviations of the errors — the standard uncertainties.
        mean_error: (*B, 2) mean error (bias of the model's nonlinearity), rad.
        interval: (*B, 2, 2) probabilistically symmetric 95 % coverage interval of the
            error, (low, high) per angle (GUM Supplement 1 §7.7).
        expanded: (*B, 2) half-width of that interval — the 95 % expanded uncertainty.
        std_standard_error, interval_standard_error: (*B, 2) sampling errors of ``std``
            and of the interval end points (normal approximations), for judging them.
        trials: number of trials.
        inputs: the assumptions.
        samples: (trials, *B, 2) the errors themselves when asked for (else None).
    """

    azimuth: np.ndarray
    elevation: np.ndarray
    std: np.ndarray
    mean_error: np.ndarray
    interval: np.ndarray
    expanded: np.ndarray
    std_standard_error: np.ndarray
    interval_standard_error: np.ndarray
    trials: int
    inputs: AngleModelInputs
    samples: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class GumAngles:
    """First-order (GUM) propagation with the analytic Jacobian of 003's model.

    Attributes:
        azimuth, elevation: (*B,) targets, rad (003's azimuth).
        sensitivities: (*B, 2, 8) ∂(azimuth, elevation)/∂(inputs of :data:`INPUT_NAMES`)
            for one revolution's inputs.
        budget: (*B, 2, 8) contribution of each input, |c_i| u_i (rad), with the timing
            uncertainties of a reading averaged over N revolutions (u/√N).
        std: (*B, 2) combined standard uncertainties √Σ (c_i u_i)², rad.
        expanded: (*B, 2) 95 % expanded uncertainties, k = 1.96 (normal output).
        coverage_factor: k.
        inputs: the assumptions.
    """

    azimuth: np.ndarray
    elevation: np.ndarray
    sensitivities: np.ndarray
    budget: np.ndarray
    std: np.ndarray
    expanded: np.ndarray
    coverage_factor: float
    inputs: AngleModelInputs

    def dominant_input(self) -> np.ndarray:
        """(*B, 2) name of the input contributing most to each angle's uncertainty."""
        return np.asarray(INPUT_NAMES)[np.argmax(self.budget, axis=-1)]


@dataclass(frozen=True, eq=False)
class AngleUncertainty:
    """Monte Carlo and GUM side by side, with where they agree.

    Attributes:
        monte_carlo, gum: the two propagations.
        agrees: (*B, 2) True where the two standard uncertainties and the two 95 % coverage
            intervals agree to ``tolerance`` of the GUM value (or to three Monte Carlo
            standard errors, where those are larger: too few trials to tell).
        relative_difference: (*B, 2) largest of |u_MC − u_GUM| / u_GUM and the interval
            end points' |Δ| / U_GUM.
        tolerance: the relative tolerance used.
        message: what a person should know: agreement, or where and by how much they differ.
    """

    monte_carlo: MonteCarloAngles
    gum: GumAngles
    agrees: np.ndarray
    relative_difference: np.ndarray
    tolerance: float
    message: str

    @property
    def std(self) -> np.ndarray:
        """(*B, 2) the standard uncertainties to use: Monte Carlo (valid either way)."""
        return self.monte_carlo.std


# ---------------------------------------------------------------------------- Monte Carlo
def _as_generator(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None:
        raise InputError(
            "The Monte Carlo needs a seed or a numpy.random.Generator (results must be "
            "reproducible).",
            "Pass rng=0 or rng=numpy.random.default_rng(seed).",
        )
    try:
        return np.random.default_rng(rng)
    except (TypeError, ValueError):
        raise InputError(f"rng must be a seed (int) or a numpy Generator; got {rng!r}.") from None


def _speed_terms(inputs: AngleModelInputs, trials: int, rng: np.random.Generator):
    """Per trial, the revolution means that make a reading's scan angles exact:

    a_j = α3 · mean_r[(t_j + e_jr − e_0r) / (t3 + e_3r)] = α3 (t_j m + m_j),
    m = mean_r 1/(t3 + e_3r),  m_j = mean_r (e_jr − e_0r)/(t3 + e_3r),

    so a reading of N revolutions costs no more per target than a single one.
    """
    N = inputs.revolutions
    m = np.zeros(trials)
    m1 = np.zeros(trials)
    m2 = np.zeros(trials)
    s0, s1, s2, s3 = inputs.sigmas()[:4]
    for start in range(0, N, _REVOLUTION_BLOCK):
        n = min(_REVOLUTION_BLOCK, N - start)
        e = rng.standard_normal((4, trials, n))
        inv_t3 = 1.0 / (inputs.t3 + s3 * e[3])
        m += inv_t3.sum(axis=1)
        m1 += ((s1 * e[1] - s0 * e[0]) * inv_t3).sum(axis=1)
        m2 += ((s2 * e[2] - s0 * e[0]) * inv_t3).sum(axis=1)
    return m / N, m1 / N, m2 / N


def _validate_trials(trials) -> int:
    if int(trials) != trials or trials < 2:
        raise InputError(f"trials must be a whole number of at least 2; got {trials}.")
    return int(trials)


def monte_carlo_angles(
    inputs: AngleModelInputs,
    azimuth,
    elevation,
    *,
    trials: int = DEFAULT_TRIALS,
    rng=0,
    keep_samples: bool = False,
) -> MonteCarloAngles:
    """Monte Carlo propagation of 003's timing and internal-angle uncertainties to the
    azimuth and elevation of targets (003 azimuth and elevation in rad, broadcastable).

    Vectorized: every trial and target at once (in memory-bounded blocks), no loop over
    trials. ``rng`` is a seed or a ``numpy.random.Generator``.
    """
    az, el = _check_targets(inputs, azimuth, elevation)
    trials = _validate_trials(trials)
    gen = _as_generator(rng)
    t1, t2 = nominal_times(inputs, az, el)
    az_true, el_true = direction_003(
        inputs.omega * t1, inputs.omega * t2 - inputs.alpha0, inputs.alpha1, inputs.alpha2
    )
    shape = az.shape
    t1, t2 = t1.ravel(), t2.ravel()
    az_true, el_true = az_true.ravel(), el_true.ravel()
    B = t1.size

    # Draws shared by every target: the internal angles and the revolution means.
    s = inputs.sigmas()
    d = gen.standard_normal((4, trials))
    alpha0 = inputs.alpha0 + s[4] * d[0]
    alpha1 = inputs.alpha1 + s[5] * d[1]
    alpha2 = inputs.alpha2 + s[6] * d[2]
    alpha3 = inputs.alpha3 + s[7] * d[3]
    m, m1, m2 = _speed_terms(inputs, trials, gen)

    errors = np.empty((trials, B, 2))
    rows = max(1, _BLOCK_ELEMENTS // max(B, 1))
    for lo in range(0, trials, rows):
        hi = min(trials, lo + rows)
        k = slice(lo, hi)
        a1 = alpha3[k, None] * (t1 * m[k, None] + m1[k, None])
        a2 = alpha3[k, None] * (t2 * m[k, None] + m2[k, None]) - alpha0[k, None]
        az_mc, el_mc = direction_003(a1, a2, alpha1[k, None], alpha2[k, None])
        errors[k, :, 0] = wrap_angle(az_mc - az_true)
        errors[k, :, 1] = el_mc - el_true

    std = errors.std(axis=0, ddof=1)
    low, high = np.quantile(errors, [(1 - COVERAGE) / 2, (1 + COVERAGE) / 2], axis=0)
    interval = np.stack([low, high], axis=-1)
    std_se = std / math.sqrt(2.0 * (trials - 1))
    # Standard error of a p-quantile: √(p(1−p)/M) / f(q), f the density there (normal).
    p = (1 - COVERAGE) / 2
    z = stats.norm.ppf(1 - p)
    quantile_se = std * math.sqrt(p * (1 - p) / trials) / stats.norm.pdf(z)
    return MonteCarloAngles(
        azimuth=az,
        elevation=el,
        std=std.reshape(*shape, 2),
        mean_error=errors.mean(axis=0).reshape(*shape, 2),
        interval=interval.reshape(*shape, 2, 2),
        expanded=((high - low) / 2).reshape(*shape, 2),
        std_standard_error=std_se.reshape(*shape, 2),
        interval_standard_error=quantile_se.reshape(*shape, 2),
        trials=trials,
        inputs=inputs,
        samples=errors.reshape(trials, *shape, 2) if keep_samples else None,
    )


# ---------------------------------------------------------------------------- GUM
def direction_jacobian(a1, a2, alpha1, alpha2) -> np.ndarray:
    """∂(azimuth, elevation)/∂(a1, a2, α1, α2) of :func:`direction_003`: (..., 2, 4)."""
    a1, a2, alpha1, alpha2 = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (a1, a2, alpha1, alpha2))
    )
    s1, c1 = np.sin(alpha1), np.cos(alpha1)
    s2, c2 = np.sin(alpha2), np.cos(alpha2)
    P, Q, S = s1 * c2, c1 * s2, s1 * s2
    ca1, sa1, ca2, sa2 = np.cos(a1), np.sin(a1), np.cos(a2), np.sin(a2)
    x1 = P * ca1 - Q * ca2
    x2 = Q * sa2 - P * sa1
    x3 = S * np.sin(a2 - a1)
    # ∂P/∂α1 = c1 c2, ∂P/∂α2 = −s1 s2, ∂Q/∂α1 = −s1 s2, ∂Q/∂α2 = c1 c2,
    # ∂S/∂α1 = c1 s2, ∂S/∂α2 = s1 c2.
    dx = np.empty((*a1.shape, 3, 4))
    dx[..., 0, 0] = -P * sa1
    dx[..., 0, 1] = Q * sa2
    dx[..., 0, 2] = c1 * c2 * ca1 + s1 * s2 * ca2
    dx[..., 0, 3] = -s1 * s2 * ca1 - c1 * c2 * ca2
    dx[..., 1, 0] = -P * ca1
    dx[..., 1, 1] = Q * ca2
    dx[..., 1, 2] = -s1 * s2 * sa2 - c1 * c2 * sa1
    dx[..., 1, 3] = c1 * c2 * sa2 + s1 * s2 * sa1
    cos_d = np.cos(a2 - a1)
    dx[..., 2, 0] = -S * cos_d
    dx[..., 2, 1] = S * cos_d
    dx[..., 2, 2] = c1 * s2 * np.sin(a2 - a1)
    dx[..., 2, 3] = s1 * c2 * np.sin(a2 - a1)
    r2 = x1**2 + x2**2
    r = np.sqrt(r2)
    # θ = −atan2(x2, x1): dθ = −(x1 dx2 − x2 dx1)/r²;  φ = atan2(x3, r):
    # dφ = (r dx3 − x3 (x1 dx1 + x2 dx2)/r) / (r² + x3²).
    out = np.empty((*a1.shape, 2, 4))
    out[..., 0, :] = (
        -(x1[..., None] * dx[..., 1, :] - x2[..., None] * dx[..., 0, :]) / r2[..., None]
    )
    radial = (x1[..., None] * dx[..., 0, :] + x2[..., None] * dx[..., 1, :]) / r[..., None]
    out[..., 1, :] = (r[..., None] * dx[..., 2, :] - x3[..., None] * radial) / (r2 + x3**2)[
        ..., None
    ]
    return out


def input_jacobian(inputs: AngleModelInputs, azimuth, elevation) -> np.ndarray:
    """∂(azimuth, elevation)/∂(t0, t1, t2, t3, α0, α1, α2, α3) at the targets: (*B, 2, 8).

    Chain rule through a1 = (t1 − t0) α3/t3 and a2 = (t2 − t0) α3/t3 − α0 (eqs 3, 5, 11).
    """
    az, el = _check_targets(inputs, azimuth, elevation)
    t1, t2 = nominal_times(inputs, az, el)
    w = inputs.omega
    a1 = w * t1
    a2 = w * t2 - inputs.alpha0
    D = direction_jacobian(a1, a2, inputs.alpha1, inputs.alpha2)  # (…, 2, 4)
    # ∂a/∂inputs (…, 2, 8): rows a1, a2.
    A = np.zeros((*az.shape, 2, 8))
    dw_dt3 = -w / inputs.t3
    dw_dalpha3 = 1.0 / inputs.t3
    A[..., 0, 0] = -w
    A[..., 0, 1] = w
    A[..., 0, 3] = t1 * dw_dt3
    A[..., 0, 7] = t1 * dw_dalpha3
    A[..., 1, 0] = -w
    A[..., 1, 2] = w
    A[..., 1, 3] = t2 * dw_dt3
    A[..., 1, 4] = -1.0
    A[..., 1, 7] = t2 * dw_dalpha3
    J = D[..., :2] @ A
    J[..., 5] += D[..., 2]
    J[..., 6] += D[..., 3]
    return J


def gum_angles(inputs: AngleModelInputs, azimuth, elevation) -> GumAngles:
    """First-order GUM propagation (GUM §5.1, independent inputs) with the analytic
    Jacobian; timing uncertainties of a reading averaged over N revolutions act as u/√N
    (each revolution's errors enter the mean with weight 1/N)."""
    az, el = _check_targets(inputs, azimuth, elevation)
    J = input_jacobian(inputs, az, el)
    budget = np.abs(J) * inputs.reading_sigmas()
    std = np.sqrt(np.sum(budget**2, axis=-1))
    k = float(stats.norm.ppf((1 + COVERAGE) / 2))
    return GumAngles(az, el, J, budget, std, k * std, k, inputs)


# ---------------------------------------------------------------------------- comparison
def compare(
    monte_carlo: MonteCarloAngles,
    gum: GumAngles,
    tolerance: float = DEFAULT_AGREEMENT_TOLERANCE,
) -> AngleUncertainty:
    """Judge GUM against the Monte Carlo (GUM Supplement 1 §8): the standard uncertainties,
    and the 95 % interval end points against GUM's ±k u, to ``tolerance`` of the GUM value —
    or to three Monte Carlo standard errors where those are larger (too few trials)."""
    if not 0 < tolerance < 1:
        raise InputError(f"The agreement tolerance must be a fraction in (0, 1); got {tolerance}.")
    mc = monte_carlo
    with np.errstate(divide="ignore", invalid="ignore"):
        d_std = np.abs(mc.std - gum.std)
        d_low = np.abs(mc.interval[..., 0] + gum.expanded)
        d_high = np.abs(mc.interval[..., 1] - gum.expanded)
        # A difference the Monte Carlo cannot resolve is no evidence either way: the
        # tolerance is never tighter than three of its standard errors.
        ok_std = d_std <= np.maximum(tolerance * gum.std, 3 * mc.std_standard_error)
        ok_int = np.maximum(d_low, d_high) <= np.maximum(
            tolerance * gum.expanded, 3 * mc.interval_standard_error
        )
        relative = np.maximum(d_std / gum.std, np.maximum(d_low, d_high) / gum.expanded)
    agrees = ok_std & ok_int
    relative = np.where(np.isfinite(relative), relative, np.inf)
    names = ("azimuth", "elevation")
    count = agrees[..., 0].size
    if agrees.all():
        message = (
            f"GUM (first order) and Monte Carlo ({mc.trials} trials) agree within "
            f"{tolerance:.0%} at all {count} target(s): the model is linear over these "
            f"input uncertainties (largest difference {relative.max():.1%})."
        )
    else:
        parts = []
        for j, name in enumerate(names):
            bad = ~agrees[..., j]
            if bad.any():
                worst = np.unravel_index(np.argmax(np.where(bad, relative[..., j], -1)), bad.shape)
                parts.append(
                    f"{name} at {int(bad.sum())} of {count} target(s) (largest "
                    f"{relative[..., j][worst]:.0%} at azimuth "
                    f"{np.degrees(mc.azimuth[worst]):.2f}°, elevation "
                    f"{np.degrees(mc.elevation[worst]):.2f}°)"
                )
        message = (
            "GUM (first order) and Monte Carlo differ for " + "; ".join(parts) + ". The "
            "model is not linear over the input uncertainties there: use the Monte Carlo "
            "result."
        )
    return AngleUncertainty(mc, gum, agrees, relative, tolerance, message)


def angle_uncertainty(
    inputs: AngleModelInputs,
    azimuth,
    elevation,
    *,
    trials: int = DEFAULT_TRIALS,
    rng=0,
    tolerance: float = DEFAULT_AGREEMENT_TOLERANCE,
) -> AngleUncertainty:
    """Monte Carlo and GUM propagation at the targets, compared (see :func:`compare`)."""
    mc = monte_carlo_angles(inputs, azimuth, elevation, trials=trials, rng=rng)
    return compare(mc, gum_angles(inputs, azimuth, elevation), tolerance)


def monte_carlo_angles_loop(
    inputs: AngleModelInputs, azimuth, elevation, *, trials: int = DEFAULT_TRIALS, rng=0
) -> np.ndarray:
    """The same Monte Carlo written trial by trial in Python — for the benchmark's ratio
    and as an independent check of the vectorized one. Returns the errors
    (trials, *B, 2)."""
    az, el = _check_targets(inputs, azimuth, elevation)
    trials = _validate_trials(trials)
    gen = _as_generator(rng)
    t1n, t2n = (v.ravel() for v in nominal_times(inputs, az, el))
    w = inputs.omega
    az_true, el_true = direction_003(w * t1n, w * t2n - inputs.alpha0, inputs.alpha1, inputs.alpha2)
    s = inputs.sigmas()
    N = inputs.revolutions
    out = np.empty((trials, t1n.size, 2))
    for trial in range(trials):
        alpha0, alpha1, alpha2, alpha3 = (
            nominal + sigma * gen.standard_normal()
            for nominal, sigma in zip(
                (inputs.alpha0, inputs.alpha1, inputs.alpha2, inputs.alpha3), s[4:], strict=True
            )
        )
        revs = [
            (
                s[0] * gen.standard_normal(),
                s[1] * gen.standard_normal(),
                s[2] * gen.standard_normal(),
                inputs.t3 + s[3] * gen.standard_normal(),
            )
            for _ in range(N)
        ]
        for b in range(t1n.size):
            a1 = sum((t1n[b] + e1 - e0) * alpha3 / t3 for e0, e1, _, t3 in revs) / N
            a2 = sum((t2n[b] + e2 - e0) * alpha3 / t3 for e0, _, e2, t3 in revs) / N - alpha0
            P = math.sin(alpha1) * math.cos(alpha2)
            Q = math.cos(alpha1) * math.sin(alpha2)
            x1 = P * math.cos(a1) - Q * math.cos(a2)
            x2 = Q * math.sin(a2) - P * math.sin(a1)
            x3 = math.sin(alpha1) * math.sin(alpha2) * math.sin(a2 - a1)
            out[trial, b, 0] = wrap_angle(-math.atan2(x2, x1) - az_true[b])
            out[trial, b, 1] = math.atan2(x3, math.hypot(x1, x2)) - el_true[b]
    return out.reshape(trials, *az.shape, 2)

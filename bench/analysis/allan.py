"""Allan deviation of the zero-rate dwells in °/s, with ARW and bias instability read off the curve.

IEEE Std 952-1997, annex C: on a log-log plot of σ(τ) angle random walk is the −1/2-slope line,
N = σ(τ = 1 s) of that line; bias instability is the flat bottom of the curve, B = σ_min / 0.664.
The deviation itself comes from allantools (overlapping, octave-spaced τ).
"""

from __future__ import annotations

import math

import numpy as np

BI_FACTOR = 0.664  # σ_min = sqrt(2 ln 2 / π) · B for flicker (bias-instability) noise, IEEE 952 C.3
WHITE_SLOPE_BANDS = ((-0.6, -0.4), (-0.75, -0.25))  # local log-log slopes counted as the −1/2 (white rate noise)
# region: the tight band first (the knee into the flat part biases N up), the wide one when the tight has no two points
MIN_SAMPLES = 50


def read_arw(tau: np.ndarray, adev: np.ndarray, err: np.ndarray | None = None) -> tuple[float | None, float | None]:
    """(N in °/√s, its uncertainty) from the −1/2-slope fit: the points of the curve's white-noise region (local
    slope within ``WHITE_SLOPE_BANDS``), a line of slope −1/2 through them in log-log, read at τ = 1 s. The
    uncertainty is N times the relative error of the used point nearest τ = 1 s.
    (None, None) if there is no such region."""
    tau, adev = np.asarray(tau, float), np.asarray(adev, float)
    err = np.zeros_like(adev) if err is None else np.asarray(err, float)
    ok = (tau > 0) & (adev > 0) & np.isfinite(adev)
    tau, adev, err = tau[ok], adev[ok], err[ok]
    if tau.size < 2:
        return None, None
    lt, la = np.log10(tau), np.log10(adev)
    slopes = np.diff(la) / np.diff(lt)
    for lo, hi in WHITE_SLOPE_BANDS:
        in_band = (slopes >= lo) & (slopes <= hi)
        pts = np.zeros(tau.size, bool)
        pts[:-1] |= in_band
        pts[1:] |= in_band
        if pts.sum() >= 2:
            break
    else:
        return None, None
    n = float(10 ** np.mean(la[pts] + 0.5 * lt[pts]))
    nearest = np.flatnonzero(pts)[np.argmin(np.abs(lt[pts]))]  # the used point nearest τ = 1 s, where N is read
    return n, float(n * err[nearest] / adev[nearest])


def read_bias_instability(
    tau: np.ndarray, adev: np.ndarray, err: np.ndarray | None = None
) -> tuple[float | None, float | None, bool]:
    """(B in °/s, its uncertainty, is_bound): the curve's minimum / 0.664. ``is_bound`` when the minimum is the
    longest τ (the curve still falls: the flat region was not reached, so B is at most this)."""
    adev = np.asarray(adev, float)
    err = np.zeros_like(adev) if err is None else np.asarray(err, float)
    ok = np.isfinite(adev) & (adev > 0)
    if not ok.any():
        return None, None, False
    i = int(np.argmin(np.where(ok, adev, np.inf)))
    return float(adev[i] / BI_FACTOR), float(err[i] / BI_FACTOR), i == int(np.flatnonzero(ok)[-1])


def relative_error(tau: np.ndarray, rate_hz: float, n_samples: int) -> np.ndarray:
    """The Allan deviation's percentage error 1/√(2(N/n − 1)) for clusters of n = τ·rate of N samples
    (IEEE Std 952, annex C): about 50 % at τ a third of the record, a few % at short τ."""
    n = np.maximum(np.round(np.asarray(tau, float) * rate_hz), 1.0)
    ratio = np.maximum(n_samples / n - 1.0, 0.5)
    return 1.0 / np.sqrt(2.0 * ratio)


def allan_rows(zero: dict[float, tuple[float, np.ndarray]], scale_factor: dict[float, float]) -> list[dict]:
    """Per temperature setpoint: the Allan deviation of the zero-rate output in °/s (the mV series divided by
    that temperature's scale factor), ARW in °/√h and bias instability in °/h."""
    import allantools  # lazy: start-up time (allantools and its scipy only when an Allan deviation is computed)

    rows = []
    for sp, (rate_hz, x) in sorted(zero.items()):
        k = scale_factor.get(sp)
        x = np.asarray(x, float)
        if len(x) < MIN_SAMPLES or k is None or not math.isfinite(k) or k == 0:
            continue
        taus, adev, _, _ = allantools.oadev(x / abs(k), rate=rate_hz, data_type="freq", taus="octave")
        err = adev * relative_error(taus, rate_hz, len(x))
        arw, arw_u = read_arw(taus, adev, err)
        bi, bi_u, bound = read_bias_instability(taus, adev, err)
        rows.append(
            {
                "setpoint_c": float(sp),
                "sample_rate_hz": float(rate_hz),
                "n_samples": len(x),
                "duration_s": float(len(x) / rate_hz),
                "scale_factor_mv_per_dps": float(k),
                "tau_s": taus.tolist(),
                "adev_dps": adev.tolist(),
                "adev_err_dps": err.tolist(),
                "arw_deg_per_sqrt_h": None if arw is None else arw * 60.0,
                "arw_uncertainty_deg_per_sqrt_h": None if arw_u is None else arw_u * 60.0,
                "bias_instability_deg_per_h": None if bi is None else bi * 3600.0,
                "bias_instability_uncertainty_deg_per_h": None if bi_u is None else bi_u * 3600.0,
                "bias_instability_is_bound": bound,
            }
        )
    return rows

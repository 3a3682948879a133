"""Input checks shared by the pipeline modules; each raises :class:`pipeline.errors.InputError`."""

from __future__ import annotations

import numpy as np

from .errors import InputError


def as_float_array(
    name: str, value, ndim: int | None = None, allow_inf: bool = False
) -> np.ndarray:
    """``value`` as a float64 array; raises if it has NaN (or ±inf unless ``allow_inf``)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: not a numeric array ({exc})") from None
    if ndim is not None and arr.ndim != ndim:
        raise InputError(f"{name}: expected {ndim}-D array, got shape {arr.shape}")
    if not np.isfinite(arr).all():  # one pass in the common case
        if np.isnan(arr).any():
            raise InputError(f"{name}: contains NaN")
        if not allow_inf:
            raise InputError(f"{name}: contains ±inf")
    return arr


def check_shape(name: str, arr: np.ndarray, shape: tuple) -> None:
    """Raise unless ``arr.shape`` equals ``shape`` (``-1`` entries match any length)."""
    if len(arr.shape) != len(shape) or any(
        s != -1 and a != s for a, s in zip(arr.shape, shape, strict=True)
    ):
        raise InputError(f"{name}: expected shape {shape} (-1 = any), got {arr.shape}")


def check_nonnegative(name: str, arr: np.ndarray) -> None:
    if (arr < 0).any():
        raise InputError(f"{name}: must be >= 0, got min {arr.min()!r}")


def check_positive(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"{name}: must be a finite number > 0, got {value!r}")
    return value


def check_covariance(name: str, cov: np.ndarray, dim: int) -> np.ndarray:
    """``cov`` of shape (..., dim, dim): finite, symmetric and positive semi-definite.

    PSD test: the Cholesky factorisation of ``cov + δ·I`` must exist, with the jitter
    ``δ = 1e-9 · (max |diagonal| + 1e-300)`` per matrix — a PSD matrix plus a positive jitter is
    positive definite (singular covariances, e.g. an exactly known position, pass), while a
    matrix with an eigenvalue below −δ fails. Cost ≈ 1 µs per 3×3 matrix in a batch: validate at
    the public boundary, not inside inner loops.
    """
    cov = as_float_array(name, cov)
    if cov.ndim < 2 or cov.shape[-2:] != (dim, dim):
        raise InputError(f"{name}: expected shape (..., {dim}, {dim}), got {cov.shape}")
    # np.allclose(cov, covᵀ, rtol=1e-9, atol=1e-12) written out (the values are finite here):
    # the same test at a tenth of its cost on small matrices
    sw = np.swapaxes(cov, -1, -2)
    if (np.abs(cov - sw) > 1e-12 + 1e-9 * np.abs(sw)).any():
        raise InputError(f"{name}: covariance is not symmetric")
    if (np.diagonal(cov, axis1=-2, axis2=-1) < 0).any():
        raise InputError(f"{name}: covariance has a negative variance")
    if cov.size:
        scale = np.abs(np.diagonal(cov, axis1=-2, axis2=-1)).max(axis=-1) + 1e-300
        try:
            np.linalg.cholesky(cov + (1e-9 * scale)[..., None, None] * np.eye(dim))
        except np.linalg.LinAlgError:
            raise InputError(f"{name}: covariance is not positive semi-definite "
                             f"(an eigenvalue is negative)") from None
    return cov

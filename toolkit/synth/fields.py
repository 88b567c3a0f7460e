"""Smooth random scalar fields over 3-D points: sums of random plane waves (deterministic per rng)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class WaveField:
    """f(x, t) = sum_m a_m sin(k_m . x + w_m t + phi_m) / sqrt(M/2), unit variance when a_m = 1.

    k (M, 3) wave vectors (rad/m), w (M,) angular speeds (rad/s), phi (M,), a (M,)."""

    k: np.ndarray
    w: np.ndarray
    phi: np.ndarray
    a: np.ndarray

    def __call__(self, x: np.ndarray, t: float = 0.0) -> np.ndarray:
        """Field values (N,) at points x (N, 3) and time t (s)."""
        s = np.sin(x @ self.k.T + (self.w * t + self.phi))
        return s @ self.a / np.sqrt(0.5 * self.k.shape[0])

    def basis(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-point terms (N, M) sin and cos of k . x + phi, for fast evaluation over time."""
        arg = x @ self.k.T + self.phi
        return np.sin(arg), np.cos(arg)

    def at(self, basis: tuple[np.ndarray, np.ndarray], t: float) -> np.ndarray:
        """Field values (N,) at time t from `basis(x)` (same as calling the field at x; in the basis'
        float type)."""
        sin, cos = basis
        c = self.a / np.sqrt(0.5 * self.k.shape[0])
        return sin @ (np.cos(self.w * t) * c).astype(sin.dtype) + cos @ (np.sin(self.w * t) * c).astype(cos.dtype)


def wave_field(rng: np.random.Generator, n_waves: int, wavelength: tuple[float, float],
               speed: float = 0.0) -> WaveField:
    """A random isotropic field with wavelengths uniform in `wavelength` (m) and phase speeds up to
    `speed` (rad/s)."""
    d = rng.normal(size=(n_waves, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    lam = rng.uniform(*wavelength, size=n_waves)
    return WaveField(k=d * (2 * np.pi / lam)[:, None], w=rng.uniform(-speed, speed, n_waves),
                     phi=rng.uniform(0, 2 * np.pi, n_waves), a=np.ones(n_waves))

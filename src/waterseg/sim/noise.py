"""Tileable procedural textures (spectrally shaped noise) sampled with cv2.remap (wrap-around)."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["Texture", "make_texture", "remap_points"]

_MAX_COLS = 4096  # cv2.remap needs map sizes below 32767 per dimension


def remap_points(img: np.ndarray, u: np.ndarray, v: np.ndarray, border: int) -> np.ndarray:
    """Bilinear samples of ``img`` at pixel coordinates (N,) u, v: (N,) or (N, C) float32.

    cv2.remap is the fast path but needs map sizes below 32767 per dimension, so the points are laid out
    in rows of at most 4096.
    """
    n = int(u.size)
    channels = img.shape[2:] if img.ndim == 3 else ()
    if n == 0:
        return np.zeros((0, *channels), np.float32)
    cols = min(n, _MAX_COLS)
    rows = -(-n // cols)
    maps = []
    for coord in (u, v):
        buf = np.zeros(rows * cols, np.float32)
        buf[:n] = np.ravel(coord)
        maps.append(buf.reshape(rows, cols))
    out = cv2.remap(img.astype(np.float32, copy=False), maps[0], maps[1], cv2.INTER_LINEAR, borderMode=border)
    return out.reshape(rows * cols, *channels)[:n]


class Texture:
    """A periodic (N, N) float32 texture with zero mean and unit standard deviation, plus its gradients."""

    def __init__(self, data: np.ndarray, period: float) -> None:
        self.data = np.ascontiguousarray(data, dtype=np.float32)
        self.size = self.data.shape[0]
        self.period = float(period)  # world units covered by one tile
        self._gx: np.ndarray | None = None
        self._gy: np.ndarray | None = None
        self._gstack: np.ndarray | None = None

    def _grads(self) -> tuple[np.ndarray, np.ndarray]:
        if self._gx is None or self._gy is None:
            f = np.fft.fft2(self.data)
            k = np.fft.fftfreq(self.size) * 2 * np.pi * self.size / self.period  # radians per world unit
            self._gx = np.real(np.fft.ifft2(f * 1j * k[None, :])).astype(np.float32)
            self._gy = np.real(np.fft.ifft2(f * 1j * k[:, None])).astype(np.float32)
        return self._gx, self._gy

    def _remap(self, img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        scale = np.float32(self.size / self.period)
        size = np.float32(self.size)

        def texels(coord: np.ndarray) -> np.ndarray:
            # keep coordinates small so float32 keeps sub-texel precision; BORDER_WRAP does the rest
            return np.mod((np.ravel(coord) * scale).astype(np.float32), size)

        out = remap_points(img, texels(x), texels(y), cv2.BORDER_WRAP)
        return out.reshape(np.shape(x) + img.shape[2:])

    def sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Texture values at world coordinates (x, y) (any equal shapes)."""
        return self._remap(self.data, x, y)

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Partial derivatives d/dx, d/dy (per world unit) at (x, y)."""
        g = self._remap(self._grad_stack(), x, y)
        return g[..., 0], g[..., 1]

    def _grad_stack(self) -> np.ndarray:
        if getattr(self, "_gstack", None) is None:
            gx, gy = self._grads()
            self._gstack = np.ascontiguousarray(np.stack([gx, gy], axis=-1))
        assert self._gstack is not None
        return self._gstack


def make_texture(
    rng: np.random.Generator,
    size: int = 256,
    period: float = 1.0,
    beta: float = 2.0,
    low_cut: int = 1,
    high_cut: float | None = None,
) -> Texture:
    """Periodic fractal noise: white noise shaped to a 1/f^beta amplitude spectrum."""
    white = rng.standard_normal((size, size))
    f = np.fft.fft2(white)
    kx = np.fft.fftfreq(size) * size
    k = np.hypot(kx[None, :], kx[:, None])
    amp = np.zeros_like(k)
    nz = k >= low_cut
    amp[nz] = k[nz] ** (-beta / 1.0)
    if high_cut is not None:
        amp *= np.exp(-((k / high_cut) ** 2))
    data = np.real(np.fft.ifft2(f * amp))
    data -= data.mean()
    std = data.std()
    data = data / std if std > 0 else data
    return Texture(data.astype(np.float32), period)

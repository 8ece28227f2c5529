"""Tileable procedural textures (spectrally shaped noise) sampled with cv2.remap (wrap-around)."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["Texture", "make_texture"]

_MAX_COLS = 4096  # cv2.remap needs map sizes below 32767 per dimension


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
        shape = np.shape(x) + img.shape[2:]
        n = int(np.size(x))
        if n == 0:
            return np.zeros(shape, np.float32)
        rows = -(-n // _MAX_COLS)
        cols = min(n, _MAX_COLS)
        size = np.float32(self.size)
        maps = []
        for coord in (x, y):
            buf = np.zeros(rows * cols, np.float32)
            np.multiply(np.ravel(coord), scale, out=buf[:n], casting="unsafe")
            # keep coordinates small so float32 keeps sub-texel precision; BORDER_WRAP does the rest
            np.mod(buf[:n], size, out=buf[:n])
            maps.append(buf.reshape(rows, cols))
        out = cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        return out.reshape(rows * cols, -1)[:n].reshape(shape)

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

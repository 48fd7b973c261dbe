"""Fully developed speckle: complex scatterers convolved with a 3-D point-spread function.

Classic model (simulator_notes.md): a field of complex Gaussian scatterer amplitudes (the limit of
many scatterers per resolution cell) convolved with a separable Gaussian PSF, of which the envelope
(magnitude) is kept. The convolution is done once, by FFT, over a periodic volume, so the volume
tiles seamlessly; frames slice it with trilinear sampling (torch ``grid_sample``, all planes of a
batch in one call). The local echogenicity is applied afterwards, as a multiplicative amplitude, by
the renderer. Modulating the PSF with the carrier (exp(i k z)) would not change the envelope's
statistics for white scatterers, so the carrier is left out.

Two volumes are built from the SAME scatterers: one with the PSF oriented for a probe whose image
plane is across the arm ("per": lateral = Q x, elevational = Q y) and one for a plane along the arm
("par": lateral = Q y, elevational = Q x); the axial axis is Q z (into the arm) for both. Each frame
samples the volume matching its orientation. Speckle therefore decorrelates with out-of-plane motion
at the rate set by the elevational width (1-2 mm FWHM) and moves rigidly with in-plane motion.
Limitation (accepted, as in the notes): the PSF does not turn with the beam, so for tilted or fanned
beams (up to 33 deg at the fan's edge) the axial/lateral widths mix.

Rendering at a coarse pixel pitch is, physically, a low-pass filter before sampling; it is folded
into the in-plane PSF widths (FWHM_eff^2 = FWHM^2 + pitch^2) so the speckle is not aliased and a
grain spans about one pixel, as it does in a down-sampled real frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.fft
import torch
import torch.nn.functional as F

FWHM_TO_SIGMA = 1.0 / (2.0 * np.sqrt(2.0 * np.log(2.0)))
PERIOD_MM = (96.0, 96.0, 64.0)  # Q x, Q y, Q z: longer than a default sweep, no visible repetition
MAX_VOXELS_PER_AXIS = 256  # ~64 MB per float32 volume at most


@dataclass(frozen=True)
class SpeckleVolume:
    """A periodic envelope volume, mean intensity 1. ``sample`` takes Q-frame millimetres."""

    envelope: torch.Tensor  # (1, 1, nz + 1, ny + 1, nx + 1) float32, circularly padded by one voxel
    voxel_mm: tuple[float, float, float]  # (x, y, z)
    n: tuple[int, int, int]  # (nx, ny, nz) voxels of one period

    def sample(self, qx: torch.Tensor, qy: torch.Tensor, qz: torch.Tensor) -> torch.Tensor:
        """Envelope at points (any shape, float32 mm) -> same shape; wraps around periodically."""
        shape = qx.shape
        coords = []
        for q, vox, n in zip((qx, qy, qz), self.voxel_mm, self.n):
            idx = torch.remainder(q.reshape(-1) / vox, float(n))  # in [0, n)
            coords.append(idx * (2.0 / n) - 1.0)  # align_corners=True on the padded volume
        grid = torch.stack(coords, dim=-1).view(1, 1, 1, -1, 3)  # (1, 1, 1, P, 3): x, y, z
        out = F.grid_sample(self.envelope, grid, mode="bilinear", padding_mode="border", align_corners=True)
        return out.view(shape)


def effective_fwhm(psf_fwhm_mm, pixel_mm) -> dict[str, tuple[float, float, float]]:
    """FWHM (Q x, Q y, Q z) of the two oriented volumes, with the pixel pitch folded in-plane.

    ``psf_fwhm_mm`` = (axial, lateral, elevational); ``pixel_mm`` = (sx, sy) of the rendered frames.
    """
    axial, lateral, elev = (float(v) for v in psf_fwhm_mm)
    sx, sy = (float(v) for v in pixel_mm)
    ax_eff = float(np.hypot(axial, sy))
    lat_eff = float(np.hypot(lateral, sx))
    return {"per": (lat_eff, elev, ax_eff), "par": (elev, lat_eff, ax_eff)}


def build_speckle_volumes(seed: int, psf_fwhm_mm, pixel_mm) -> dict[str, SpeckleVolume]:
    """The 'par' and 'per' volumes for frames of pixel pitch ``pixel_mm`` (cached per arguments)."""
    key = (int(seed), tuple(round(float(v), 9) for v in psf_fwhm_mm), tuple(round(float(v), 9) for v in pixel_mm))
    return _build(*key)


@lru_cache(maxsize=4)
def _build(seed: int, psf_fwhm_mm: tuple, pixel_mm: tuple) -> dict[str, SpeckleVolume]:
    fwhm = effective_fwhm(psf_fwhm_mm, pixel_mm)
    sigma_min = min(min(v) for v in fwhm.values()) * FWHM_TO_SIGMA
    # One voxel per PSF sigma is enough for trilinear sampling of a Gaussian-correlated field.
    voxel = max(sigma_min, max(PERIOD_MM) / MAX_VOXELS_PER_AXIS)
    n = tuple(int(np.ceil(p / voxel)) for p in PERIOD_MM)  # (nx, ny, nz)
    voxel_mm = tuple(p / k for p, k in zip(PERIOD_MM, n))
    rng = np.random.default_rng([seed, 0x5BECC1E])
    shape = (n[2], n[1], n[0])  # array axes (z, y, x)
    scatterers = rng.standard_normal(shape, dtype=np.float32) + 1j * rng.standard_normal(shape, dtype=np.float32)
    spectrum = scipy.fft.fftn(scatterers.astype(np.complex64), workers=1)  # (nz, ny, nx)
    del scatterers
    out = {}
    for name, (fx, fy, fz) in fwhm.items():
        # Gaussian PSF exp(-x^2 / 2 sigma^2) has transfer function exp(-2 pi^2 sigma^2 f^2).
        transfer = [
            np.exp(-2.0 * np.pi**2 * (w * FWHM_TO_SIGMA) ** 2 * np.fft.fftfreq(k, d=v) ** 2).astype(np.float32)
            for w, k, v in zip((fx, fy, fz), n, voxel_mm)
        ]
        filtered = spectrum * transfer[2][:, None, None] * transfer[1][None, :, None] * transfer[0][None, None, :]
        env = np.abs(scipy.fft.ifftn(filtered, workers=1)).astype(np.float32)
        del filtered
        env /= np.float32(np.sqrt(np.mean(env.astype(np.float64) ** 2)))  # mean intensity 1
        env = np.pad(env, ((0, 1), (0, 1), (0, 1)), mode="wrap")  # period closes for trilinear lookup
        out[name] = SpeckleVolume(torch.from_numpy(np.ascontiguousarray(env))[None, None], voxel_mm, n)
    return out

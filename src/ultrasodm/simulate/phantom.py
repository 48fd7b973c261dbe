"""Per-subject 3-D forearm phantom, described analytically (signed distances), evaluated at any point.

Frames (all millimetres):

- **world**: the tracker camera; ``Phantom.world_from_q`` places the subject in it (random per subject).
- **Q** (subject frame): z up, out of the forearms' top (volar) skin; y along the arms; the right
  forearm's axis lies at x = +ARM_OFFSET_MM, the left one's at x = -ARM_OFFSET_MM.
- **arm** (u, v, w) of one forearm: u across the arm, v up, w along the arm (wrist w < 0, elbow
  w > 0). The left arm is the mirror image of the right one (u = -(Q x + offset)), so LH and RH scans
  of a subject see mirrored anatomy.

The forearm is a tapered cylinder of rounded-rectangle (superellipse) cross-section. Structures,
from the skin inwards: skin (bright, 1-2 mm), subcutaneous fat (hypoechoic, 3-8 mm, bright wavy
septa), the deep fascia (bright line), muscle (mid grey, striated along the fibres, which run along
the arm with a pennation angle that differs per compartment), intermuscular fascia (bright lines),
vessels (anechoic winding tubes 2-5 mm across with bright walls, lower attenuation -> slight
posterior enhancement), the interosseous membrane and the radius and ulna (bright
cortex, very high attenuation -> acoustic shadow). Thin structures are widened by the renderer's
pixel pitch (``blur_mm``) so they are not aliased at low resolution.

``Phantom.arm.tissue(u, v, w)`` (``ArmModel``) returns, per point, the diffuse scattering amplitude (scales the speckle),
the specular amplitude (bright interfaces, little speckle), the attenuation coefficient and a
structure label; the renderer integrates the attenuation along each beam.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
import scipy.fft
import torch
import torch.nn.functional as F

ARM_OFFSET_MM = 150.0
TAPER_REF_MM = 150.0  # w at which the taper is counted (elbow side)

# Attenuation, amplitude nepers per mm, both ways: 0.5 dB/cm/MHz (two-way) at 5 MHz = 0.25 dB/mm.
ALPHA_TISSUE = 0.25 / 8.686
ALPHA_BLOOD = 0.15 * ALPHA_TISSUE
ALPHA_BONE = 2.5  # ~ -20 dB per mm of cortex: a full acoustic shadow below bone
ALPHA_AIR = 3.0  # below the arm (table / air): nothing comes back

LABELS = {
    "outside": 0,
    "skin": 1,
    "fat": 2,
    "muscle": 3,
    "fascia": 4,
    "vessel_lumen": 5,
    "vessel_wall": 6,
    "bone_surface": 7,
    "bone_interior": 8,
}
LANDMARK_LABELS = (LABELS["fascia"], LABELS["vessel_lumen"], LABELS["bone_surface"])

TEXTURE_PERIOD_MM = 48.0
TEXTURE_N = 192


@dataclass(frozen=True)
class Vessel:
    u0: float  # mm across the arm at w = 0
    depth: float  # centre depth below the local skin surface
    radius: float
    amp_u: float  # winding amplitude across the arm
    amp_depth: float  # winding amplitude in depth
    wavelength: float  # of the winding along the arm
    phase: float
    wall: float  # wall thickness (arteries thicker than veins)


@dataclass(frozen=True)
class Bone:
    u0: float
    depth: float  # centre depth below the local skin surface
    ru: float  # semi-axis across
    rv: float  # semi-axis in depth
    slope: float  # du/dw: radius and ulna converge towards the wrist
    grow: float  # relative size change per 150 mm towards the wrist


@dataclass(frozen=True)
class Anatomy:
    half_width: float
    half_height: float
    squareness: float  # exponent p of the superellipse |u/a|^p + |v/b|^p = 1 (2 = ellipse)
    taper: float
    skin_mm: float
    fat_mm: float
    fat_wave: np.ndarray  # (3, 4) rows (amplitude, k_u, k_w, phase) of a smooth field over (u, w)
    septa_levels: tuple[float, ...]  # fractions of the fat thickness
    septa_wave: np.ndarray  # (3, 4)
    fascia_depths: tuple[float, float]  # intermuscular fascia below the deep fascia
    fascia_wave: np.ndarray  # (3, 4)
    oblique: tuple[tuple[float, float], ...]  # (u at the deep fascia, angle) of oblique septa
    pennation: tuple[float, float, float]  # tan(angle) of the fibres per muscle layer
    bones: tuple[Bone, ...]
    vessels: tuple[Vessel, ...]
    echo: dict  # scattering amplitudes per tissue
    texture_seed: int
    # Changes along the arm that tell the direction of travel (0 = none, the earlier phantom):
    bone_rise: float = 0.0  # relative decrease of the bones' depth per 150 mm towards the wrist
    tendon_echo: float = 0.0  # log-amplitude rise of the muscle's echo per 100 mm towards the wrist
    # False: each layer's fibres tilt either way and flip across the oblique septum (the earlier
    # phantom). True: they rise towards the skin distally in every layer and subject, as the
    # pennate forearm flexors run (deep aponeurosis proximally -> superficial tendon distally), so the
    # striations drift up or down the image with the direction of travel.
    consistent_pennation: bool = False


def _wave_coeffs(rng: np.random.Generator, n: int, wavelengths: tuple[float, float]) -> np.ndarray:
    lam = rng.uniform(*wavelengths, size=n)
    ang = rng.uniform(0, np.pi, size=n)
    k = 2 * np.pi / lam
    amp = rng.uniform(0.5, 1.0, size=n)
    amp /= amp.sum()  # |field| <= 1
    return np.stack([amp, k * np.cos(ang), k * np.sin(ang), rng.uniform(0, 2 * np.pi, size=n)], axis=1)


def make_anatomy(rng: np.random.Generator) -> Anatomy:
    """Random forearm anatomy within the ranges of simulator_notes.md (one subject)."""
    half_width = rng.uniform(30.0, 38.0)
    half_height = rng.uniform(22.0, 27.0)
    skin = rng.uniform(1.2, 2.0)
    fat = rng.uniform(3.0, 8.0)
    bone_depth = skin + fat + rng.uniform(15.0, 20.0)  # centre depth of the radius and ulna
    bones = (
        # radius (thumb side, u > 0) and ulna (u < 0), with the interosseous space between them
        Bone(
            u0=rng.uniform(11.0, 14.0),
            depth=bone_depth + rng.uniform(-1.5, 1.5),
            ru=rng.uniform(5.5, 7.0),
            rv=rng.uniform(4.0, 5.5),
            slope=rng.uniform(0.01, 0.03),
            grow=rng.uniform(0.05, 0.15),
        ),
        Bone(
            u0=-rng.uniform(10.0, 13.0),
            depth=bone_depth + rng.uniform(-1.0, 3.0),
            ru=rng.uniform(5.0, 6.5),
            rv=rng.uniform(4.0, 5.5),
            slope=-rng.uniform(0.01, 0.03),
            grow=rng.uniform(-0.1, 0.0),
        ),
    )

    def vessel(u0, depth, radius, wall):
        return Vessel(
            u0=u0,
            depth=depth,
            radius=radius,
            amp_u=rng.uniform(1.0, 3.0),
            amp_depth=rng.uniform(0.3, 1.0),
            wavelength=rng.uniform(40.0, 90.0),
            phase=rng.uniform(0, 2 * np.pi),
            wall=wall,
        )

    muscle_top = skin + fat
    vessels = (
        vessel(
            rng.uniform(16.0, 22.0), muscle_top + rng.uniform(2.5, 5.0), rng.uniform(1.3, 1.8), 0.6
        ),  # radial artery
        vessel(
            -rng.uniform(12.0, 18.0), muscle_top + rng.uniform(4.0, 7.0), rng.uniform(1.2, 1.7), 0.6
        ),  # ulnar artery
        vessel(
            rng.uniform(18.0, 26.0), skin + fat * rng.uniform(0.4, 0.6), rng.uniform(1.2, 2.4), 0.3
        ),  # cephalic vein
        vessel(
            -rng.uniform(18.0, 26.0), skin + fat * rng.uniform(0.4, 0.6), rng.uniform(1.2, 2.4), 0.3
        ),  # basilic vein
        vessel(rng.uniform(-5.0, 5.0), skin + fat * rng.uniform(0.4, 0.6), rng.uniform(1.0, 2.0), 0.3),  # median vein
    )
    gain = lambda: rng.uniform(0.85, 1.15)  # noqa: E731 - per-subject echogenicity variation
    echo = {
        "skin": 1.6 * gain(),
        "skin_line": 2.0 * gain(),
        "fat": 0.2 * gain(),
        "septa": 0.9 * gain(),
        "fascia": 2.4 * gain(),
        "muscle": 0.7 * gain(),
        "vessel": 0.02,
        "wall": 1.5 * gain(),
        "cortex": 10.0 * gain(),
        "marrow": 0.4,
    }
    return Anatomy(
        half_width=half_width,
        half_height=half_height,
        squareness=rng.uniform(2.4, 3.0),
        taper=rng.uniform(0.08, 0.18),
        skin_mm=skin,
        fat_mm=fat,
        fat_wave=_wave_coeffs(rng, 3, (15.0, 45.0)),
        septa_levels=tuple(np.sort(rng.uniform(0.3, 0.8, size=int(rng.integers(1, 3))))),
        septa_wave=_wave_coeffs(rng, 3, (15.0, 40.0)),
        fascia_depths=(rng.uniform(4.5, 7.0), rng.uniform(9.0, 12.0)),
        fascia_wave=_wave_coeffs(rng, 3, (30.0, 80.0)),
        oblique=((rng.uniform(-8.0, -2.0), rng.uniform(0.6, 1.1)), (rng.uniform(3.0, 9.0), -rng.uniform(0.6, 1.1))),
        pennation=tuple(rng.uniform(0.08, 0.25, size=3) * rng.choice([-1.0, 1.0], size=3)),
        bones=bones,
        vessels=vessels,
        echo=echo,
        texture_seed=int(rng.integers(2**31)),
    )


def _wave(coeffs: np.ndarray, u: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Smooth field in [-1, 1] over (u, w): sum of a few plane waves."""
    out = torch.zeros_like(u)
    for amp, ku, kw, ph in coeffs.tolist():
        out = out + amp * torch.cos(ku * u + kw * w + ph)
    return out


def _line(dist: torch.Tensor, width: float) -> torch.Tensor:
    """Profile of a thin bright interface, 1 on the line, width = half-width at 1/e."""
    return torch.exp(-((dist / width) ** 2))


def _facing(beam, nu: torch.Tensor, nv: torch.Tensor, power: float = 3.0) -> torch.Tensor:
    """|cos|^power of the angle between the beam and the interface normal (nu, nv, 0), unnormalised
    normal; 1 where no beam direction is given. Specular echoes return only near normal incidence."""
    if beam is None:
        return torch.ones_like(nu)
    bu, bv, _ = beam
    cos = (bu * nu + bv * nv) / torch.sqrt(nu * nu + nv * nv + 1e-12)
    return torch.abs(cos) ** power


@lru_cache(maxsize=8)
def muscle_texture(seed: int, blur_mm: float) -> torch.Tensor:
    """Periodic 2-D texture over (u, fibre depth) of the muscle, zero mean, unit variance:
    short correlation across the fibres (0.35 mm), longer along u (1.2 mm), widened by the pixel
    blur. Returned as (1, 1, N, N) float32 (rows = fibre depth, columns = u) for ``grid_sample``."""
    rng = np.random.default_rng([seed, 0x7E])
    noise = rng.standard_normal((TEXTURE_N, TEXTURE_N))
    f = np.fft.fftfreq(TEXTURE_N, d=TEXTURE_PERIOD_MM / TEXTURE_N)
    sig_v, sig_u = np.hypot(0.35, blur_mm), np.hypot(1.2, blur_mm)
    transfer = np.exp(-2 * np.pi**2 * (sig_v**2 * f[:, None] ** 2 + sig_u**2 * f[None, :] ** 2))
    tex = np.real(scipy.fft.ifft2(scipy.fft.fft2(noise) * transfer))
    tex = (tex - tex.mean()) / tex.std()
    tex = np.pad(tex, ((0, 1), (0, 1)), mode="wrap").astype(np.float32)
    return torch.from_numpy(tex)[None, None]


def _sample_texture(tex: torch.Tensor, u: torch.Tensor, fd: torch.Tensor) -> torch.Tensor:
    shape = u.shape
    gx = torch.remainder(u.reshape(-1), TEXTURE_PERIOD_MM) * (2.0 / TEXTURE_PERIOD_MM) - 1.0
    gy = torch.remainder(fd.reshape(-1), TEXTURE_PERIOD_MM) * (2.0 / TEXTURE_PERIOD_MM) - 1.0
    grid = torch.stack([gx, gy], dim=-1).view(1, 1, -1, 2)
    return F.grid_sample(tex, grid, mode="bilinear", padding_mode="border", align_corners=True).view(shape)


@dataclass
class Tissue:
    diffuse: torch.Tensor  # scattering amplitude (multiplies the speckle envelope)
    specular: torch.Tensor  # amplitude of smooth bright interfaces
    alpha: torch.Tensor  # attenuation, amplitude nepers per mm (two-way)
    label: torch.Tensor  # int8, LABELS


class ArmModel:
    """Evaluates one subject's forearm anatomy in arm coordinates (u, v, w), float32 tensors.

    Vessels and bones are small: each is evaluated only on the points within its bounding band
    across the arm (index subsets), which keeps a frame's evaluation cheap on a CPU.
    """

    def __init__(self, anatomy: Anatomy):
        self.a = anatomy

    # ----------------------------------------------------------------- geometry
    def semi_axes(self, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        scale = 1.0 + self.a.taper * w / TAPER_REF_MM
        return self.a.half_width * scale, self.a.half_height * scale

    def _top(self, u, a, b):
        p = self.a.squareness
        return b * torch.clamp(1.0 - torch.abs(u / a) ** p, min=1e-4) ** (1.0 / p)

    def skin_top(self, u: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """Height v of the top skin surface above the arm's axis at (u, w)."""
        return self._top(u, *self.semi_axes(w))

    def _depth(self, u, v, a, b):
        # F = |u/a|^p + |v/b|^p is homogeneous of degree p, so the skin along the ray through
        # (u, v) lies at radius r F^(-1/p)
        p = self.a.squareness
        r = torch.sqrt(u * u + v * v) + 1e-6
        f = torch.abs(u / a) ** p + torch.abs(v / b) ** p + 1e-12
        return r * (f ** (-1.0 / p) - 1.0)

    def _skin_normal(self, u, v, a, b):
        """Unnormalised outward normal (gradient of F) of the skin-parallel layers."""
        p = self.a.squareness
        return (torch.sign(u) * torch.abs(u / a) ** (p - 1) / a, torch.sign(v) * torch.abs(v / b) ** (p - 1) / b)

    def skin_depth(self, u: torch.Tensor, v: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """Depth below the skin along the radial line (> 0 inside the arm): close to the normal
        distance for this rounded cross-section (a superellipse); exact for a circle."""
        return self._depth(u, v, *self.semi_axes(w))

    def deep_scale(self, w):
        """Factor on the depth of the bones and the muscle compartments below the skin: < 1 towards
        the wrist (w < 0), where the radius and ulna come up to the skin; 1 without ``bone_rise``."""
        return 1.0 + self.a.bone_rise * w / TAPER_REF_MM

    def _bone_centre(self, bone: Bone, w, a, b):
        uc = bone.u0 + bone.slope * w
        grow = 1.0 - bone.grow * w / TAPER_REF_MM
        depth = bone.depth * self.deep_scale(w)
        return uc, self._top(uc, a, b) - depth, bone.ru * grow, bone.rv * grow

    def _bone_sd(self, bone: Bone, u, v, w, a, b):
        """Signed distance (< 0 inside, radial approximation) and the unnormalised normal."""
        uc, vc, ru, rv = self._bone_centre(bone, w, a, b)
        du, dv = u - uc, v - vc
        r = torch.sqrt(du * du + dv * dv) + 1e-6
        rho = ru * rv * r / torch.sqrt((rv * du) ** 2 + (ru * dv) ** 2 + 1e-12)
        return r - rho, (du / ru**2, dv / rv**2)

    def _vessel_sd(self, ves: Vessel, u, v, w, a, b):
        ph = 2 * np.pi * w / ves.wavelength + ves.phase
        uc = ves.u0 + ves.amp_u * torch.sin(ph)
        depth = ves.depth + ves.amp_depth * torch.cos(0.7 * ph)
        vc = self._top(uc, a, b) - depth
        return torch.sqrt((u - uc) ** 2 + (v - vc) ** 2) - ves.radius  # < 0 in the lumen

    @staticmethod
    def _near(u, w, centre: float, slope: float, half_band: float) -> torch.Tensor:
        """Indices of the points within ``half_band`` of a structure's centre line across the arm."""
        return torch.nonzero(torch.abs(u - (centre + slope * w)) < half_band).squeeze(1)

    def _vessel_band(self, ves: Vessel) -> float:
        return ves.amp_u + ves.radius + ves.wall + 3.0

    def _bone_band(self, bone: Bone) -> float:
        return bone.ru * (1.0 + abs(bone.grow)) + 3.0

    # ----------------------------------------------------------------- attenuation only
    def alpha(self, u, v, w) -> torch.Tensor:
        """Attenuation (amplitude nepers per mm, two-way) at points of any shape."""
        shape = u.shape
        u, v, w = u.reshape(-1), v.reshape(-1), w.reshape(-1)
        a, b = self.semi_axes(w)
        d = self._depth(u, v, a, b)
        alpha = torch.where(d >= 0, ALPHA_TISSUE, torch.where(v >= 0, 0.0, ALPHA_AIR))
        for ves in self.a.vessels:
            i = self._near(u, w, ves.u0, 0.0, self._vessel_band(ves))
            if len(i):
                sd = self._vessel_sd(ves, u[i], v[i], w[i], a[i], b[i])
                alpha[i] = torch.where(sd < 0, ALPHA_BLOOD, alpha[i])
        for bone in self.a.bones:
            i = self._near(u, w, bone.u0, bone.slope, self._bone_band(bone))
            if len(i):
                sd, _ = self._bone_sd(bone, u[i], v[i], w[i], a[i], b[i])
                alpha[i] = torch.where(sd < 0, ALPHA_BONE, alpha[i])
        return alpha.view(shape)

    # ----------------------------------------------------------------- full evaluation
    def tissue(self, u, v, w, blur_mm: float, beam=None) -> Tissue:
        """Tissue at points (u, v, w) of any shape; ``beam`` = unit beam direction (bu, bv, bw) at
        each point (arm coordinates) makes the specular interfaces bright only where the beam meets
        them head-on (skin and fascia parallel to the skin; the bone cortex), as in real images."""
        shape = u.shape
        u, v, w = u.reshape(-1), v.reshape(-1), w.reshape(-1)
        if beam is not None:
            beam = tuple(c.reshape(-1) for c in beam)
        an, e = self.a, self.a.echo
        lw = lambda width: float(np.hypot(width, blur_mm))  # noqa: E731 - line width after the pixel blur
        a, b = self.semi_axes(w)
        d = self._depth(u, v, a, b)
        inside = d >= 0
        fat = an.fat_mm * (1.0 + 0.3 * _wave(an.fat_wave, u, w))
        fascia_depth = an.skin_mm + fat  # deep fascia: top of the muscle
        in_skin = inside & (d < an.skin_mm)
        in_fat = inside & ~in_skin & (d < fascia_depth)
        in_muscle = inside & (d >= fascia_depth)

        # --- diffuse scattering by layer
        diffuse = torch.zeros_like(d)
        diffuse = torch.where(in_skin, e["skin"], diffuse)
        diffuse = torch.where(in_fat, e["fat"], diffuse)
        depth_in_muscle = d - fascia_depth
        wave = _wave(an.fascia_wave, u, w)
        deep = self.deep_scale(w)  # the compartments thin with the bones' rise towards the wrist
        layer1 = an.fascia_depths[0] * (1.0 + 0.35 * wave) * deep
        layer2 = an.fascia_depths[1] * (1.0 - 0.25 * wave) * deep
        layer = (depth_in_muscle > layer1).to(torch.float32) + (depth_in_muscle > layer2).to(torch.float32)
        (u_obl, ang), _ = an.oblique
        side = ((u - u_obl) * np.cos(ang) + depth_in_muscle * np.sin(ang)) > 0
        pen = torch.tensor(an.pennation, dtype=torch.float32)[layer.long()]
        if not an.consistent_pennation:
            pen = torch.where(side, pen, -pen)
        # fibres along the arm, tilted by the pennation: texture over (u, depth + pennation * w)
        tex = _sample_texture(
            muscle_texture(an.texture_seed, round(blur_mm, 6)),
            u + 7.3 * layer + 13.1 * side.to(torch.float32),
            depth_in_muscle + pen * w,
        )
        striation = 0.4 + 1.4 * torch.sigmoid(3.0 * (tex - 0.5))
        if an.tendon_echo:  # muscle bellies give way to (brighter, fibrillar) tendons towards the wrist
            striation = striation * torch.exp(-an.tendon_echo * w / 100.0)
        diffuse = torch.where(in_muscle, e["muscle"] * striation, diffuse)

        # --- specular interfaces, parallel to the skin (normal ~ gradient of the ellipse)
        facing = _facing(beam, *self._skin_normal(u, v, a, b))
        spec = e["skin_line"] * _line(d - 0.25, lw(0.3)) * (d > -1.0)
        frac = (d - an.skin_mm) / fat
        septa_w = 0.12 * _wave(an.septa_wave, u, w)
        for lev in an.septa_levels:
            spec = spec + torch.where(in_fat, e["septa"] * _line((frac - lev - septa_w) * fat, lw(0.25)), 0.0)
        fascia_w = _line(depth_in_muscle, lw(0.35))
        for lev, strength in ((layer1, 0.55), (layer2, 0.35)):
            fascia_w = torch.maximum(fascia_w, strength * _line(depth_in_muscle - lev, lw(0.3)))
        for u_o, ang_o in an.oblique:
            dist = (u - u_o) * np.cos(ang_o) + depth_in_muscle * np.sin(ang_o)
            fascia_w = torch.maximum(fascia_w, 0.5 * _line(dist, lw(0.3)) * (depth_in_muscle < layer2))
        fascia_w = torch.where(inside, fascia_w, 0.0)
        spec = (spec + e["fascia"] * fascia_w) * facing

        label = torch.full_like(d, LABELS["outside"], dtype=torch.int8)
        label = torch.where(in_skin, LABELS["skin"], label)
        label = torch.where(in_fat, LABELS["fat"], label)
        label = torch.where(in_muscle, LABELS["muscle"], label)
        label = torch.where((fascia_w > 0.4) & (in_muscle | in_fat), LABELS["fascia"], label).to(torch.int8)
        alpha = torch.where(inside, ALPHA_TISSUE, torch.where(v >= 0, 0.0, ALPHA_AIR))

        # --- interosseous membrane: a bright line joining radius and ulna at mid-depth
        (u1, v1, _, _), (u2, v2, _, _) = (self._bone_centre(bone, w, a, b) for bone in an.bones[:2])
        du_b, dv_b = u2 - u1, v2 - v1
        norm = torch.sqrt(du_b * du_b + dv_b * dv_b)
        along = ((u - u1) * du_b + (v - v1) * dv_b) / norm**2  # 0 at bone 1, 1 at bone 2
        across = ((u - u1) * dv_b - (v - v1) * du_b) / norm
        membrane = e["fascia"] * 0.6 * _line(across, lw(0.3)) * ((along > 0) & (along < 1))
        spec = spec + membrane
        label = torch.where(membrane > 0.3 * e["fascia"], LABELS["fascia"], label).to(torch.int8)

        # --- vessels: anechoic lumen, bright wall, low attenuation
        for ves in an.vessels:
            i = self._near(u, w, ves.u0, 0.0, self._vessel_band(ves))
            if not len(i):
                continue
            sd = self._vessel_sd(ves, u[i], v[i], w[i], a[i], b[i])
            lumen = sd < 0
            wall = _line(sd - 0.5 * ves.wall, lw(0.5 * ves.wall)) * (sd > -0.5 * ves.radius)
            diffuse[i] = torch.where(lumen, e["vessel"], diffuse[i])
            spec[i] = torch.where(lumen, 0.0, spec[i]) + e["wall"] * wall
            alpha[i] = torch.where(lumen, ALPHA_BLOOD, alpha[i])
            lab = torch.where(lumen, LABELS["vessel_lumen"], label[i])
            label[i] = torch.where(~lumen & (wall > 0.5), LABELS["vessel_wall"], lab).to(torch.int8)

        # --- bones: bright cortex, marrow, shadow (through ALPHA_BONE)
        for bone in an.bones:
            i = self._near(u, w, bone.u0, bone.slope, self._bone_band(bone))
            if not len(i):
                continue
            sd, (nu, nv) = self._bone_sd(bone, u[i], v[i], w[i], a[i], b[i])
            in_bone = sd < 0
            beam_i = None if beam is None else tuple(c[i] for c in beam)
            cortex = _line(sd + 0.15, lw(0.5))
            diffuse[i] = torch.where(in_bone, e["marrow"], diffuse[i])
            spec[i] = torch.where(in_bone, 0.0, spec[i]) + e["cortex"] * cortex * (
                0.15 + 0.85 * _facing(beam_i, nu, nv)
            )
            alpha[i] = torch.where(in_bone, ALPHA_BONE, alpha[i])
            lab = torch.where(in_bone, LABELS["bone_interior"], label[i])
            label[i] = torch.where(cortex > 0.5, LABELS["bone_surface"], lab).to(torch.int8)

        return Tissue(
            diffuse=diffuse.view(shape), specular=spec.view(shape), alpha=alpha.view(shape), label=label.view(shape)
        )


@dataclass
class Phantom:
    """One subject: anatomy, placement in the tracker's world and the speckle it is made of.

    ``render(poses, image_size, S)`` gives the frames (uint8 [K, H, W], no acquisition events) seen
    by the probe at ``poses`` (image mm -> world, [K, 4, 4]); see ``ultrasodm.simulate.render``.
    """

    subject_index: int
    anatomy: Anatomy
    world_from_q: np.ndarray  # (4, 4) rigid
    speckle_offset: np.ndarray  # (3,) mm, where this subject sits in the periodic speckle volume
    speckle_seed: int
    psf_fwhm_mm: tuple[float, float, float]
    dynamic_range_db: float

    def __post_init__(self):
        self.arm = ArmModel(self.anatomy)

    @property
    def q_from_world(self) -> np.ndarray:
        return np.linalg.inv(self.world_from_q)

    def q_to_arm(self, qx, qy, qz):
        """Q-frame points -> arm coordinates of the nearer forearm (mirrored for the left one)."""
        u = torch.where(qx >= 0, qx - ARM_OFFSET_MM, -(qx + ARM_OFFSET_MM))
        return u, qz, qy


def arm_to_q_matrix(side: int) -> np.ndarray:
    """4x4 linear map of arm coordinates (u, v, w, 1) to Q for the right (side=+1) or left (-1) arm."""
    return np.array([[side, 0, 0, side * ARM_OFFSET_MM], [0, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)


def make_phantom(
    seed: int,
    subject_index: int,
    psf_fwhm_mm=(0.4, 0.8, 1.5),
    dynamic_range_db: float = 55.0,
    bone_rise=(0.0, 0.0),
    tendon_echo=(0.0, 0.0),
    consistent_pennation: bool = False,
) -> Phantom:
    """The phantom of subject ``subject_index`` of a dataset simulated with ``seed`` (deterministic).

    ``bone_rise`` / ``tendon_echo``: ranges of the per-subject changes along the arm (``Anatomy``);
    drawn from their own random stream, so the rest of the subject is the same with or without them.
    ``consistent_pennation``: keep the drawn pennation angles, with the anatomical sign (``Anatomy``)."""
    rng = np.random.default_rng([int(seed), int(subject_index), 0xA7])
    anatomy = make_anatomy(rng)
    if max(bone_rise) > 0 or max(tendon_echo) > 0:
        along = np.random.default_rng([int(seed), int(subject_index), 0xA12])
        anatomy = replace(
            anatomy, bone_rise=float(along.uniform(*bone_rise)), tendon_echo=float(along.uniform(*tendon_echo))
        )
    if consistent_pennation:
        # fibre depth + pen * w constant: pen < 0 puts the fibres' superficial end towards the wrist
        anatomy = replace(anatomy, consistent_pennation=True, pennation=tuple(-abs(p) for p in anatomy.pennation))
    # here, not at the top: SciPy loads only for the callers that need it
    from scipy.spatial.transform import Rotation

    world_from_q = np.eye(4)
    world_from_q[:3, :3] = Rotation.random(
        random_state=np.random.default_rng([int(seed), int(subject_index), 0x90])
    ).as_matrix()
    world_from_q[:3, 3] = rng.normal(0.0, 100.0, size=3) + np.array([0.0, 0.0, 800.0])
    offset = rng.uniform(0.0, 1000.0, size=3)
    return Phantom(
        subject_index=int(subject_index),
        anatomy=anatomy,
        world_from_q=world_from_q,
        speckle_offset=offset,
        speckle_seed=int(seed),
        psf_fwhm_mm=tuple(float(v) for v in psf_fwhm_mm),
        dynamic_range_db=float(dynamic_range_db),
    )

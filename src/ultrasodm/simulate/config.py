"""Settings of the synthetic dataset (config section ``simulate``) and the fixed facts of the probe.

``SimConfig.from_dict`` accepts the validated config section (defaults already filled by the JSON
schema) or a partial dict (tests); missing keys take the defaults below, which mirror the schema.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

import numpy as np

# TUS-REC calibration values (docs/tusrec_format.md), for frames of FULL_SIZE pixels.
FULL_SIZE = (480, 640)  # (H, W)
S_FULL = np.diag([0.229389190673828, 0.220979690551758, 1.0, 1.0])
C_TUSREC = np.array(
    [
        [0.231064671309448, -0.21805203504134, 0.948189025293473, -70.7413291931152],
        [-0.190847036221471, -0.965787272832032, -0.175591436013112, -80.6505661010742],
        [0.954036962825936, -0.140386087807861, -0.264773903381482, -46.1766223907471],
        [0.0, 0.0, 0.0, 1.0],
    ]
)

FRAME_RATE_HZ = 20.0  # TUS-REC acquisition rate

# Curvilinear probe 4DC7-3/40 (simulator_notes.md): 40 mm radius of curvature, 90 mm depth.
PROBE_RADIUS_MM = 40.0
PROBE_DEPTH_MM = 90.0
# Half opening angle: the fan's bottom arc (radius 130 mm) just fits the 147 mm wide image.
PROBE_HALF_ANGLE_RAD = float(np.deg2rad(33.0))
CENTRE_FREQUENCY_MHZ = 5.0


def scaled_S(image_size: tuple[int, int]) -> np.ndarray:
    """S for frames rendered at ``image_size`` (H, W): same millimetres as 480 x 640 frames."""
    H, W = int(image_size[0]), int(image_size[1])
    S = S_FULL.copy()
    S[0, 0] *= FULL_SIZE[1] / W
    S[1, 1] *= FULL_SIZE[0] / H
    return S


@dataclass(frozen=True)
class SimConfig:
    seed: int = 2024
    n_subjects: int = 10
    # Held-out test subjects, rendered after the n_subjects others from a seed of their own, so that
    # no choice made on the other subjects (or on an earlier dataset) has seen them: split
    # test_subjects: held_out makes exactly these the test split.
    test_subjects: int = 0
    test_seed: int = 90125
    scans_per_subject: int = 4
    # paired: each subject one arm, both planes in both directions; half_fraction: the earlier
    # design, where within a subject the arm decides each plane's direction (trajectory.PROTOCOL_DESIGNS)
    protocol_design: str = "paired"
    n_frames: int = 120
    image_size: tuple[int, int] = (120, 160)
    landmarks_per_scan: int = 20
    speed_mm_per_frame: tuple[float, float] = (0.4, 0.6)
    # Hand motion on top of the sweep (docs/simulator_notes.md, "Hand motion"; sources there):
    # physiological tremor 8-12 Hz (Lakie et al. 2015, J Physiol 593:4411: peak 6-12 Hz) of about
    # 50 um RMS (Riviere et al. 1997, eye surgeons holding an instrument still: 49 um RMS of the 3-D
    # error, 202 um range; MacLachlan et al. 2012, PMC3989364: 50-200 um RMS, 8-12 Hz). The amplitudes
    # are peaks: the band-limited noise has an SD of half of them (0.06 mm -> 30 um per axis, 52 um
    # RMS in 3-D).
    tremor_deg: float = 0.03  # 50 um at a ~100 mm lever arm (wrist to probe face) is ~0.03 deg
    tremor_mm: float = 0.06
    tremor_hz: tuple[float, float] = (8.0, 12.0)  # above the 10 Hz Nyquist rate: aliased, as a real probe sees it
    # Slow wobble of the hand: the low-frequency, non-tremulous motion that dominates a held
    # instrument (Riviere et al. 1997: 98.9 % of voluntary power below 2 Hz); about a degree and
    # half a millimetre below 1 Hz (simulator_notes.md; no published angular figure for freehand
    # sweeps was found).
    wobble_deg: float = 1.0
    wobble_mm: float = 0.5
    wobble_hz: tuple[float, float] = (0.1, 1.0)
    # Drag tilt: the probe leans into the direction it is pushed (its handle leads, its face trails),
    # by a few degrees that follow the signed sweep velocity through the hand's lag; per sweep the
    # lean is drawn from this range (0 = no lean: today's hard_synthetic regime).
    lean_deg: tuple[float, float] = (2.0, 4.0)
    lean_lag_s: float = 0.3
    # Habitual tilt: nobody holds a probe exactly normal to the skin. Unintended tilts of 2-6 deg
    # off perpendicular are what a careful operator leaves in a held image (Dankel et al. 2020,
    # J Ultrasound Med 39(5): probe tilt and muscle echo), and heel-toe angling (the probe's
    # long-axis tilt off 90 deg to the skin, BJSM MSK-ultrasound terminology) adds more. Here a
    # per-sweep tilt towards the elbow that, unlike the drag tilt, does not flip with the direction
    # of travel: sweeping along the arm then moves the speckle axially by speed * sin(tilt) with the
    # sign of travel, the one cue that breaks the mirror symmetry of a Per sweep (docs/simulator.md).
    # The range is above the unintended 2-6 deg so that the cue shows at the 64 x 80 model
    # resolution; [0, 0] = upright (the hard_synthetic regime).
    habit_tilt_deg: tuple[float, float] = (8.0, 12.0)
    # Anatomy that changes along the arm (simulator_notes.md, "direction of travel"), per subject
    # from these ranges: the radius and ulna, and the muscle compartments above them, come up to
    # the skin towards the wrist (depth -60..90 % per 150 mm: the bones lie ~20-25 mm deep under the
    # muscle bellies mid-forearm, the distal radius is subcutaneous at the wrist), and
    # the muscle bellies give way to hyperechoic tendons (echo +5..9 dB per 100 mm, i.e. a log-
    # amplitude slope of 0.6-1.0 per 100 mm). Real forearms taper from ~26 cm circumference below the
    # elbow to ~17 cm at the wrist; the phantom's own taper (phantom.py) stays as it was.
    bone_rise: tuple[float, float] = (0.6, 0.9)
    tendon_echo: tuple[float, float] = (0.6, 1.0)
    # Pennate muscle fibres tilt 5-14 deg (tan 0.08-0.25) to the arm's axis with the same anatomical
    # sense in every forearm (phantom.Anatomy.consistent_pennation); false: random senses (earlier).
    consistent_pennation: bool = True
    # Real forearm sweeps cover 200-300 mm (~500 frames at 0.4-0.6 mm/frame, simulator_notes.md);
    # the CPU default's sweeps are shorter (n_frames * speed, ~60 mm). A C or S path is laid out over
    # this nominal length and the short sweep runs along a random stretch of it, so the probe turns
    # as slowly as on a real S-curve (~0.1-0.3 deg/frame). 0: the path is fitted to the short sweep
    # itself (the earlier simulator): a whole S in 60 mm turns the probe ~1-2 deg/frame, 4x a real
    # sweep, and that yaw, through the lever arm to the image corner, dominated the elevational labels.
    path_length_mm: float = 250.0
    reversals_per_100_frames: float = 1.0
    events: dict = field(default_factory=lambda: {"rapid_motion": 0.5, "poor_contact": 0.5, "gain": 0.5, "slip": 0.5})
    tracker_noise_mm: float = 0.1
    psf_fwhm_mm: tuple[float, float, float] = (0.4, 0.8, 1.5)  # axial, lateral, elevational
    dynamic_range_db: float = 55.0

    @classmethod
    def from_dict(cls, cfg: dict | None) -> "SimConfig":
        cfg = dict(cfg or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ValueError(f"simulate: unknown keys {unknown}")
        tuples = {
            "image_size",
            "speed_mm_per_frame",
            "tremor_hz",
            "wobble_hz",
            "lean_deg",
            "habit_tilt_deg",
            "bone_rise",
            "tendon_echo",
            "psf_fwhm_mm",
        }
        kwargs = {k: (tuple(v) if k in tuples else v) for k, v in cfg.items()}
        if "events" in kwargs:
            kwargs["events"] = {**cls().events, **dict(kwargs["events"])}
        out = cls(**kwargs)
        if out.protocol_design not in ("paired", "half_fraction"):
            raise ValueError(f"simulate.protocol_design: {out.protocol_design!r} is not 'paired' or 'half_fraction'")
        lo, hi = out.speed_mm_per_frame
        if not 0 < lo <= hi:
            raise ValueError(f"simulate.speed_mm_per_frame: need 0 < min <= max, got {list(out.speed_mm_per_frame)}")
        for name in ("tremor_hz", "wobble_hz", "lean_deg", "habit_tilt_deg", "bone_rise", "tendon_echo"):
            a, b = getattr(out, name)
            if not 0 <= a <= b:
                raise ValueError(f"simulate.{name}: need 0 <= min <= max, got {[a, b]}")
        return out

    @property
    def total_subjects(self) -> int:
        return self.n_subjects + self.test_subjects

    def is_held_out(self, subject_index: int) -> bool:
        """Whether subject ``subject_index`` is one of the held-out test subjects."""
        return int(subject_index) >= self.n_subjects

    def seed_of(self, subject_index: int) -> int:
        """The seed every random choice of subject ``subject_index`` derives from."""
        return self.test_seed if self.is_held_out(subject_index) else self.seed

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

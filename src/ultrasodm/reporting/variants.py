"""Which variants a table or figure shows, in which order, under which name.

The rows follow the paper: earlier methods first (Linear, CNN-OF, DC2-Net, UltrasOM), then the
ablation that builds UltrasODM up component by component (EfficientNet baseline, + optical flow,
+ Mamba, full UltrasODM), then the single-stream ablations. Any further configured variant (a user's
new ablation) comes after them, in config order, under its own name.
"""

from __future__ import annotations

from typing import Iterable, Mapping

PAPER_ORDER = (
    "linear",
    "cnn_of",
    "dc2net",
    "ultrasom",
    "baseline",
    "flow",
    "flow_mamba",
    "ultrasodm",
    "ultrasodm_fps_only",
    "ultrasodm_nps_only",
)

LABELS = {
    "linear": "Linear",
    "cnn_of": "CNN-OF",
    "dc2net": "DC2-Net",
    "ultrasom": "UltrasOM",
    "baseline": "Baseline (EfficientNet)",
    "flow": "+ Optical flow",
    "flow_mamba": "+ Optical flow + Mamba",
    "ultrasodm": "UltrasODM",
    "ultrasodm_fps_only": "UltrasODM, FPS only",
    "ultrasodm_nps_only": "UltrasODM, NPS only",
    # a default-config variant beyond the paper's tables (shown after them)
    "ultrasodm_uw": "UltrasODM + uncertainty weighting",
    "ultrasodm_td": "UltrasODM + token dropout",
}


def ordered_variants(configured: Iterable[str]) -> list[str]:
    """The configured variants in the paper's row order; unknown ones last, in their given order."""
    configured = list(dict.fromkeys(configured))
    known = [v for v in PAPER_ORDER if v in configured]
    return known + [v for v in configured if v not in PAPER_ORDER]


def variant_label(variant: str, labels: Mapping[str, str] | None = None) -> str:
    """Display name: ``labels`` (config ``report.labels``) first, then the built-in names, else the key."""
    if labels and variant in labels:
        return str(labels[variant])
    return LABELS.get(variant, variant)

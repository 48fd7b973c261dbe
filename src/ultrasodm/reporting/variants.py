"""Which variants a table or figure shows, in which order, under which name and colour.

All of it comes from the config's variant entries (``label``, ``role``, ``colour``, ``order``;
``ultrasodm.models.variants.variant_display``): the rules pass that table, a plain
``{name: {"label", "role", "colour"}}`` dict in row order, as ``display``. The default config lists
its variants as the paper's rows: earlier methods first, then the ablation that builds UltrasODM
up, UltrasODM, its single-stream ablations, then variants beyond the paper. A variant missing from
``display`` (e.g. a run of a variant since removed from the config) comes last, under its own key.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

# {name: {"label": str, "role": str, "colour": str | None}} in row order (variant_display)
Display = Mapping[str, Mapping[str, Any]]

# Bar colour by role: earlier methods grey, the build-up towards the full model blue, the full model
# red, its ablations orange, anything else purple.
ROLE_COLOURS = {
    "comparison": "#8c8c8c",
    "buildup": "#1f77b4",
    "full": "#d62728",
    "ablation": "#ff7f0e",
    "extra": "#9467bd",
}


def ordered_variants(names: Iterable[str], display: Display | None = None) -> list[str]:
    """``names`` in the row order of ``display``; names it does not know last, in their given order."""
    names = list(dict.fromkeys(names))
    known = [v for v in (display or {}) if v in names]
    return known + [v for v in names if v not in (display or {})]


def variant_label(variant: str, display: Display | None = None) -> str:
    """Display name: the entry's ``label``, else the key."""
    entry = (display or {}).get(variant) or {}
    return str(entry.get("label") or variant)


def variant_role(variant: str, display: Display | None = None) -> str:
    return str(((display or {}).get(variant) or {}).get("role") or "extra")


def role_colour(variant: str, display: Display | None = None) -> str:
    """Bar colour of ``variant``: the colour of its role."""
    return ROLE_COLOURS.get(variant_role(variant, display), ROLE_COLOURS["extra"])

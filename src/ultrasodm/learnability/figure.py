"""The learnability table as Markdown, and its figure (FD ceilings, probe R^2, decorrelation)."""

from __future__ import annotations

from typing import Mapping

import numpy as np
import pandas as pd

CEILING_ORDER = (
    "no_motion",
    "linear",
    "in_plane_perfect",
    "probe_window",
    "probe_network",
    "probe",
    "scan_mean",
    "smoothed_gt",
)
DOF_ORDER = ("a1", "a2", "a3", "tx", "ty", "tz")


def _md(frame: pd.DataFrame, digits: int = 3) -> str:
    """A small DataFrame as a Markdown table (no tabulate dependency)."""
    cols = [str(frame.index.name or "")] + [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for idx, row in frame.iterrows():
        cells = [str(idx)] + [
            ("" if pd.isna(v) else f"{v:.{digits}f}") if isinstance(v, (float, np.floating)) else str(v)
            for v in row.tolist()
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_markdown(table: pd.DataFrame, cfg: Mapping) -> str:
    out = ["# Learnability of the data (no network)", ""]
    crit = table[table.section == "criterion"]
    ratio = crit[crit.metric == "FD_ratio"].set_index("group")["value"]
    passed = crit[crit.metric == "pass"].set_index("group")["value"]
    out.append(
        f"Criterion: on the {cfg['eval_split']} split the linear probe's final drift (FD) is at most "
        f"{cfg['pass_ratio']} x the no-motion FD, for Par and for Per scans separately. The probe "
        f"({'one per plane, ' if cfg.get('per_plane') else ''}signed cues also averaged over +-"
        f"{cfg.get('direction_context')} pairs) reads what the frames carry; `probe_window` (pooled, "
        f"+-{cfg['context']} pairs, about the networks' 7-frame window) what a linear map reads from "
        f"a network's own window, and `probe_network` (the same, its signed cues also averaged over the "
        f"last {cfg.get('network_context')} pairs, as the flow variants' flow context) from all that a "
        "flow variant sees: the row to read the networks against."
    )
    out.append("")
    for group in ratio.index:
        out.append(
            f"- {group}: probe FD / no-motion FD = {ratio[group]:.3f} -> "
            f"{'PASS' if passed.get(group, 0) >= 0.5 else 'FAIL'}"
        )
    out += ["", f"## Ceilings on the {cfg['eval_split']} split (FD, DE in mm; GPE score: 1 perfect, 0 no motion)", ""]
    c = table[table.section == "ceilings"]
    for metric in ("FD", "DE", "GPE_score"):
        piv = c[c.metric == metric].pivot(index="dof", columns="group", values="value")
        piv = piv.reindex([k for k in CEILING_ORDER if k in piv.index])
        piv.index.name = metric
        out += [_md(piv), ""]
    cmp = table[table.section == "compare"]
    if not cmp.empty:
        out += [
            f"## The same ceilings on the {cfg['compare_split']} split (probe fitted on {cfg['fit_split']}; "
            "for reading the networks' results, nothing is chosen on it)",
            "",
        ]
        for metric in ("FD", "DE", "GPE_score"):
            piv = cmp[cmp.metric == metric].pivot(index="dof", columns="group", values="value")
            piv = piv.reindex([k for k in CEILING_ORDER if k in piv.index])
            piv.index.name = metric
            out += [_md(piv), ""]
    out += [f"## Linear probe: R^2 per degree of freedom on the {cfg['eval_split']} split", ""]
    p = table[(table.section == "probe") & (table.metric == "R2")].pivot(index="group", columns="dof", values="value")
    p = p[[d for d in DOF_ORDER if d in p.columns]]
    p.index.name = "plane"
    out += [_md(p), ""]
    out += ["## Label audit (deg or mm per frame; groups split:plane_direction)", ""]
    a = table[(table.section == "audit") & (table.dof != "")]
    for metric in ("global_mean", "mean_abs_scan_mean", "within_scan_sd"):
        piv = a[a.metric == metric].pivot(index="group", columns="dof", values="value")
        piv = piv[[d for d in DOF_ORDER if d in piv.columns]]
        piv.index.name = metric
        out += [_md(piv), ""]
    out += ["## Speckle decorrelation at model resolution (1 - NCC vs elevational displacement, mm)", ""]
    d = table[table.section == "decorrelation"].pivot(index="dof", columns="group", values="value")
    d.index.name = "dz_mm"
    out += [_md(d), ""]
    return "\n".join(out)


def plot_learnability(table: pd.DataFrame, path) -> None:
    # here, not at the top: matplotlib loads only for the callers that need it
    import matplotlib

    matplotlib.use("Agg")
    # here, not at the top: matplotlib loads only for the callers that need it
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    c = table[(table.section == "ceilings") & (table.metric == "FD") & (table.group != "all")]
    groups = sorted(c.group.unique())
    names = [k for k in CEILING_ORDER if k in set(c.dof)]
    x = np.arange(len(names))
    for k, g in enumerate(groups):
        vals = c[c.group == g].set_index("dof").reindex(names)["value"].to_numpy()
        axes[0].bar(x + (k - 0.5) * 0.4, vals, width=0.4, label=g)
    axes[0].set_xticks(x, [n.replace("_", "\n") for n in names], fontsize=8)
    axes[0].set_ylabel("final drift FD (mm)")
    axes[0].set_title("Ceilings (evaluation split)")
    axes[0].legend()
    p = table[(table.section == "probe") & (table.metric == "R2") & (table.group != "all")]
    for k, g in enumerate(sorted(p.group.unique())):
        vals = p[p.group == g].set_index("dof").reindex(list(DOF_ORDER))["value"].to_numpy()
        axes[1].bar(np.arange(6) + (k - 0.5) * 0.4, np.clip(vals, -1, 1), width=0.4, label=g)
    axes[1].axhline(0, color="k", lw=0.8)
    axes[1].set_xticks(np.arange(6), DOF_ORDER)
    axes[1].set_ylim(-1, 1)
    axes[1].set_ylabel("R^2 (clipped to [-1, 1])")
    axes[1].set_title("Linear probe on flow + similarity features")
    axes[1].legend()
    d = table[table.section == "decorrelation"]
    for g in sorted(d.group.unique()):
        sub = d[d.group == g]
        axes[2].plot(sub.dof.astype(float), sub.value, marker="o", label=g)
    axes[2].set_xlabel("elevational displacement of the image centre (mm)")
    axes[2].set_ylabel("1 - NCC (model resolution)")
    axes[2].set_title("Speckle decorrelation")
    axes[2].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)

"""The jobs of the prompt and saliency rules (rules/hitl.smk): ``evaluate_prompts`` (the gated
prompts against the injected events), ``plot_prompt_confusion`` and ``explain_saliency``."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pandas as pd

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import set_threads, write_json
from ultrasodm.hitl.jobkit import gate_name, track, write_csv
from ultrasodm.training.plan import predict_window
from ultrasodm.uncertainty.gate import LEVEL_NAMES, gate_levels, load_thresholds

# Panel titles of the prompt figure per mode of ``evaluate_prompts_job``, with the gate's name.
_MODE_TITLES = {
    "gated": "gated: prompts at caution / critical (the paper), {generator}, gate score of {gates}",
    "gated_rules": "the diagnostic rules under the same gate",
    "ungated": "ungated: the diagnostic rules on every frame",
}
_GENERATOR_NAMES = {"learned": "the learned causes", "rules": "the diagnostic rules"}
# Which flagged frames the example figure shows first: one of each injected event, then the most
# uncertain of the rest.
_EXAMPLE_ORDER = ("poor_contact", "rapid_motion", "slip_left", "slip_right", "gain", "none")


def evaluate_prompts_job(
    cfg: Mapping[str, Any],
    variant: str,
    seed: int,
    test_pred,
    test_cache,
    test_flow,
    thresholds_path,
    confusion_out,
    summary_out,
    frames_out,
    threads: int = 1,
    classifier=None,
) -> dict:
    """Rule ``evaluate_prompts``: prompts of every test frame (``ultrasodm.hitl.prompts``) against
    the injected events. Modes: ``gated``, the generator's prompts at caution / critical (as the
    paper; config ``hitl.prompts.generator``: ``learned`` names the cause stage's most probable
    cause and needs the acquisition file ``classifier``, ``rules`` the diagnostic rules); with the
    learned generator ``gated_rules``, the rules under the same gate (a row beside it); and
    ``ungated``, the diagnostic rules on every frame, to separate the rules from the gate."""
    # here, not at the top: it loads torch, scikit-learn and OpenCV, which importing this module does not
    from ultrasodm.hitl.frames import frame_table

    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.hitl.prompts import (
        NO_PROMPT,
        accuracy_by_position,
        confusion_matrix,
        event_positions,
        prompt_accuracy,
        rules_of,
        scan_prompts,
    )

    set_threads(threads)
    pcfg = cfg["hitl"]["prompts"]
    generator = pcfg["generator"]
    th = load_thresholds(thresholds_path)
    table = frame_table(test_pred, test_cache, test_flow, history=pcfg["history"])
    if (table["event"] < 0).all():
        raise DataError(f"{test_cache}: no simulator events: prompt accuracy needs the synthetic data")
    # the prompts' gate (hitl.uncertainty_jobs.prompt_gate): the acquisition cascade's score, or the gate's
    summary = {"variant": variant, "seed": int(seed), "n_frames": len(table), "generator": generator}
    summary["estimator"] = th.details.get("estimator", "mc_dropout")  # whose score gates the prompts
    column = f"score_{summary['estimator']}"
    levels = gate_levels(table[column if column in table else "gate_score"].to_numpy(), th.tau1, th.tau2)
    rules = summary["rules"] = rules_of(pcfg)
    table["event_frame"] = event_positions(table["event"].to_numpy(), table["key"].to_numpy())
    learned = _learned_prompts(classifier, table, levels, pcfg["history"]) if generator == "learned" else None
    if generator == "learned" and learned is None:  # tiny data: the train split had no frame of a cause
        summary["generator"] = "rules"
        summary["generator_note"] = f"{classifier}: no cause stage (no cause in the train split): the rules prompt"
        print(summary["generator_note"], file=sys.stderr)
    gated_rules = scan_prompts(table, levels, rules, gated=True)
    modes = {"gated": gated_rules} if learned is None else {"gated": learned, "gated_rules": gated_rules}
    modes["ungated"] = scan_prompts(table, levels, rules, gated=False)
    summary["modes"] = list(modes)
    long_rows = []
    for mode, prompts in modes.items():
        table[f"prompt_{mode}"] = [NO_PROMPT if p is None else p for p in prompts]
        mat, rows, cols = confusion_matrix(table["event"].to_numpy(), prompts)
        summary[mode] = prompt_accuracy(mat)
        summary[mode]["by_event_frame"] = accuracy_by_position(
            table["event"].to_numpy(), prompts, table["event_frame"].to_numpy()
        )
        long_rows += [
            {"mode": mode, "event": r, "prompt": c, "count": int(mat[i, j])}
            for i, r in enumerate(rows)
            for j, c in enumerate(cols)
        ]
    table["level"] = [LEVEL_NAMES[c] for c in levels]
    table["estimator"] = summary["estimator"]
    write_csv(pd.DataFrame(long_rows), confusion_out)
    write_csv(table, frames_out)
    write_json(summary_out, summary)
    with track(cfg, "evaluate_prompts", variant, int(seed)) as tracker:
        tracker.log_params({"prompt_generator": summary["generator"]})
        tracker.log_metrics(
            {
                f"prompt_{mode}_{k}": summary[mode][k]
                for mode in modes
                for k in ("accuracy", "accuracy_when_prompted", "false_prompt_rate")
                if summary[mode][k] is not None
            }
        )
        tracker.log_artifact(confusion_out)
        tracker.log_artifact(summary_out)
    print(
        f"prompts {variant} seed{seed} ({summary['generator']}): accuracy gated {summary['gated']['accuracy']}, "
        f"ungated {summary['ungated']['accuracy']}",
        file=sys.stderr,
    )
    return summary


def _learned_prompts(classifier, table: pd.DataFrame, levels: np.ndarray, history: int) -> list | None:
    """The learned generator's gated prompts of a ``frame_table``: the cause stage of the acquisition
    file ``classifier`` over the frames' diagnostics against both baselines (None when the cascade
    has no cause stage: its train split held no frame of a cause)."""
    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.hitl.prompts import cause_prompts
    from ultrasodm.uncertainty.acquisition_model import AcquisitionCascade, load_classifier

    if classifier is None:
        raise DataError("hitl.prompts.generator 'learned' needs the acquisition classifier file")
    clf = load_classifier(classifier)
    if not isinstance(clf, AcquisitionCascade):
        raise DataError(f"{classifier}: a single-stage classifier file, which has no cause stage for the prompts")
    if clf.cause is None:
        return None
    if clf.history != int(history):
        raise DataError(f"{classifier}: fitted on a diagnostics history of {clf.history}, not {history}")
    proba = clf.cause_probabilities(table, clf.held_diagnostics(table))
    return cause_prompts(proba, clf.cause.classes_, levels)


def plot_prompts_job(
    confusions: Mapping[str, str], summaries: Mapping[str, str], table_out, png_out, pdf_out
) -> pd.DataFrame:
    """Rule ``plot_prompt_confusion``: confusion matrices summed over seeds (one panel per mode of
    ``evaluate_prompts_job``) and a table of the accuracies per seed with their mean and SD."""
    # here, not at the top: it loads matplotlib and scikit-learn, which importing this module does not
    from ultrasodm.hitl.figures import confusion_figure, save_figure

    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.hitl.prompts import EVENT_NAMES, NO_PROMPT, PROMPTS, band_label

    counts = pd.concat([pd.read_csv(p) for p in confusions.values()], ignore_index=True)
    cols = [NO_PROMPT, *PROMPTS]
    loaded = [json.loads(Path(p).read_text()) for p in summaries.values()]
    gates = ", ".join(sorted({f"{s['variant']}: {gate_name(s.get('estimator', 'mc_dropout'))}" for s in loaded}))
    generators = ", ".join(sorted({_GENERATOR_NAMES[s.get("generator", "rules")] for s in loaded}))
    modes = [m for m in _MODE_TITLES if any(m in s.get("modes", ("gated", "ungated")) for s in loaded)]
    panels = []
    for mode in modes:
        pivot = (
            counts[counts["mode"] == mode]
            .groupby(["event", "prompt"])["count"]
            .sum()
            .unstack(fill_value=0)
            .reindex(index=list(EVENT_NAMES), columns=cols, fill_value=0)
        )
        title = _MODE_TITLES[mode].format(generator=generators, gates=gates)
        panels.append((f"{title}; test frames of all seeds", pivot.to_numpy()))
    save_figure(confusion_figure(panels, list(EVENT_NAMES), cols), png_out, pdf_out)
    rows = []
    for s in loaded:
        for mode in (m for m in modes if m in s):
            row = {
                "variant": s["variant"],
                "seed": s["seed"],
                "estimator": s.get("estimator", "mc_dropout") if mode != "ungated" else "none",
                "mode": mode,
                "generator": s.get("generator", "rules") if mode == "gated" else "rules",
                **{k: s[mode][k] for k in ("accuracy", "accuracy_when_prompted", "false_prompt_rate")},
            }
            row.update(
                {
                    f"{ev}_expected_share": v["share_expected_prompt"]
                    for ev, v in s[mode]["per_event"].items()
                    if v["expected_prompt"]
                }
            )
            # the expected prompt's share by the frame's place in its event
            row.update(
                {
                    f"event_frames_{band_label(b)}_expected_share": b["share_expected_prompt"]
                    for b in s[mode]["by_event_frame"]
                }
            )
            rows.append(row)
    table = pd.DataFrame(rows)
    stats = table.drop(columns=["seed"]).groupby(["variant", "estimator", "mode", "generator"])
    mean, sd = stats.mean(numeric_only=True).reset_index(), stats.std(numeric_only=True).reset_index()
    mean["seed"], sd["seed"] = "mean", "sd"
    table = pd.concat([table, mean, sd], ignore_index=True)
    write_csv(table, table_out)
    return table


def pick_examples(frames: pd.DataFrame, n: int) -> pd.DataFrame:
    """Up to ``n`` caution / critical frames: the most uncertain frame of each event kind (in
    ``_EXAMPLE_ORDER``), then the most uncertain remaining ones. When the gate flagged no frame at
    all, the most uncertain frames stand in (their level, "safe", is shown in the figure)."""
    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.hitl.prompts import EVENT_NAMES

    flagged = frames[frames["level"] != "safe"]
    if flagged.empty:
        flagged = frames
    flagged = flagged.sort_values("gate_score", ascending=False, kind="stable")
    picked = []
    for name in _EXAMPLE_ORDER:
        hit = flagged[flagged["event"] == EVENT_NAMES.index(name)] if name in EVENT_NAMES else flagged.iloc[:0]
        if len(hit) and len(picked) < n:
            picked.append(hit.index[0])
    for i in flagged.index:
        if len(picked) >= n:
            break
        if i not in picked:
            picked.append(i)
    return flagged.loc[picked]


def explain_saliency_job(
    cfg: Mapping[str, Any],
    variant: str,
    seed: int,
    model_path,
    files,
    frames_csv,
    png_out,
    pdf_out,
    threads: int = 1,
) -> list[dict]:
    """Rule ``explain_saliency``: pose saliency and uncertainty heatmap of example caution /
    critical test frames (``ultrasodm.hitl.saliency``), as one figure. The maps explain the pose
    regressor (its MC-dropout sigma^2); the frames' level and score are the gate's estimator's
    (``estimator`` of the per-frame table), and the figure says so when that is not MC dropout."""
    # here, not at the top: it loads matplotlib and scikit-learn, which importing this module does not
    from ultrasodm.hitl.figures import saliency_figure, save_figure

    # here, not at the top: it loads OpenCV, which importing this module does not
    from ultrasodm.hitl.prompts import EVENT_NAMES

    # here, not at the top: it loads torch and OpenCV, which importing this module does not
    from ultrasodm.hitl.saliency import explain_frame

    # here, not at the top: it loads torch, which importing this module does not
    from ultrasodm.models.registry import load_model

    # here, not at the top: it loads torch and OpenCV, which importing this module does not
    from ultrasodm.training.data import load_split

    set_threads(threads)
    scfg, unc = cfg["hitl"]["saliency"], cfg["uncertainty"]
    model, record = load_model(model_path)
    spec = record["spec"]
    files = files.for_spec(spec)
    data = load_split(files, in_memory=False)  # the examples' windows are read
    scans = {s.key: s for s in data.scans}
    table = pd.read_csv(frames_csv)
    examples = pick_examples(table, scfg["n_examples"])
    if examples.empty:
        raise DataError(f"{frames_csv}: no frames to explain")
    # here, not at the top: it loads scikit-learn, which importing this module does not
    from ultrasodm.uncertainty.estimators import score_symbol

    T = int(predict_window(cfg))
    estimator = str(table["estimator"].iloc[0]) if "estimator" in table else "mc_dropout"
    symbol = score_symbol(estimator)
    shown = []
    for _, row in examples.iterrows():
        t = int(row["frame"])
        ex = explain_frame(model, scans[row["key"]], data.has, t, T, scfg["ig_steps"], unc["k"], unc["seed"])
        event = EVENT_NAMES[int(row["event"])] if 0 <= int(row["event"]) < len(EVENT_NAMES) else "n/a"
        prompt = row.get("prompt_gated", "")
        shown.append(
            {
                "frame": ex["frame"],
                "saliency": ex["saliency"],
                "heatmap": ex["heatmap"],
                "title": f"{row['key']} #{t}\nevent: {event}\n{row['level']}, {symbol}={row['gate_score']:.3g}\n{prompt}",
                "key": row["key"],
                "t": t,
                "event": event,
                "level": row["level"],
                "sigma2_window": ex["sigma2"],
            }
        )
    save_figure(saliency_figure(shown, estimator), png_out, pdf_out)
    return [{k: v for k, v in ex.items() if k in ("key", "t", "event", "level", "sigma2_window")} for ex in shown]

"""The paper's operator prompts, chosen from the gate level and the frame's diagnostics.

A prompt is issued when sigma_t^2 >= tau1 (caution or critical), as in the paper. The paper's
"multimodal prompt generator" is not specified; two are built here (config
``hitl.prompts.generator``):

- ``learned`` (the default): the prompt of the most probable cause of the frame's acquisition
  failure, from the cause stage of the acquisition cascade (``ultrasodm.uncertainty.acquisition``:
  a regression of the simulator's event code on the frame's diagnostics against the running and
  the held baseline, fitted on the train split's event frames; ``cause_prompts``); it won the
  subject-grouped cross-validation on train against the rules (docs/experiments.md).
- ``rules``: the hand-set diagnostic rules below (``choose_prompt``), kept as a row of the report
  and used for the ungated evaluation.

``gated=False`` applies rules 1-4 to every frame, without the gate and without the fallback 5 (used
to measure the diagnostic rules apart from the gate).
Rules, first match wins (thresholds in config ``hitl.prompts``; features: ``ultrasodm.uncertainty.diagnostics``):

1. poor acoustic coupling: |side_asymmetry| >= contact_asymmetry and
                           brightness_ratio <= contact_brightness_ratio -> "Increase contact pressure"
   (one image half darkened relative to the other and the frame darker overall, compared with the
   recent frames)
2. temporal instability:   sharpness_ratio <= blur_sharpness_ratio     -> "Slow down probe"
   (motion blur)
3. frame misalignment:     |dx_jump| >= slip_dx_mm                      -> "Rescan left boundary" /
                                                                          "Rescan right boundary"
   (a sudden sideways jump of the image content; the side is the one the probe slipped towards)
4. temporal instability:   speed_ratio >= fast_speed_ratio              -> "Slow down probe"
   (fast motion without a lateral jump)
5. gated only, fast elevational motion:
                           elevational_decorrelation >= fast_elevational_decorrelation
                                                                        -> "Slow down probe"
   (the speckle decorrelates after the in-plane motion is compensated: a rapid sweep across the
   image plane, which the in-plane flow speed of rule 4 does not see)
6. otherwise (caution or critical uncertainty without a cause)          -> "Reacquire at same location"

Rule 2 comes before 3 because rapid in-plane motion also moves content sideways, but only rapid
motion blurs; 3 comes before 4 because a slip is a (one-frame) jump in speed too. Rule 5 names the
cause of a frame the gate has flagged and no rule before it explains; it is not one of the
ungated rules, because an ordinary Per sweep decorrelates nearly as much (training frames: 10 %
of event-free frames >= 0.32; rapid-motion frames, median 0.39 on Per and 0.31 on Par sweeps).

Default thresholds (config ``hitl.prompts``, docs/experiments.md) were chosen by a grid search on the
train and validation splits of the default synthetic data (maximising the share of event frames
given their expected prompt minus the share of event-free frames given any, ungated); the test
split is never used for it. Rule 5's threshold was chosen on validation alone (gated prompt
accuracy over 0.30 / 0.35 / 0.40 / 0.45: 0.633 / 0.619 / 0.619 / 0.597; docs/experiments.md).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from ultrasodm.uncertainty.diagnostics import RELATIVE_FEATURES
from ultrasodm.uncertainty.gate import SAFE

CONTACT = "Increase contact pressure"
SLOW_DOWN = "Slow down probe"
RESCAN_LEFT = "Rescan left boundary"
RESCAN_RIGHT = "Rescan right boundary"
REACQUIRE = "Reacquire at same location"
PROMPTS = (SLOW_DOWN, CONTACT, RESCAN_LEFT, RESCAN_RIGHT, REACQUIRE)
NO_PROMPT = "(no prompt)"

# Flow is the motion of the image content (docs/design.md: +dx = content moving right). When the
# probe slips to the left, the tissue under it moves to the right in the image: dx > 0.
_SLIP_LEFT_SIGN = +1.0

DEFAULT_RULES = {
    "contact_asymmetry": 0.2,
    "contact_brightness_ratio": 0.95,
    "blur_sharpness_ratio": 0.5,
    "slip_dx_mm": 1.2,
    "fast_speed_ratio": 2.0,
    "fast_elevational_decorrelation": 0.3,
}


def choose_prompt(rel: Mapping[str, float], level: int, rules: Mapping[str, float], gated: bool = True) -> str | None:
    """Prompt for one frame from its relative features and gate level (None: no prompt)."""
    if gated and level == SAFE:
        return None
    if (
        abs(rel["side_asymmetry"]) >= rules["contact_asymmetry"]
        and rel["brightness_ratio"] <= rules["contact_brightness_ratio"]
    ):
        return CONTACT
    if rel["sharpness_ratio"] <= rules["blur_sharpness_ratio"]:
        return SLOW_DOWN
    if abs(rel["dx_jump"]) >= rules["slip_dx_mm"]:
        return RESCAN_LEFT if np.sign(rel["dx_jump"]) == _SLIP_LEFT_SIGN else RESCAN_RIGHT
    if rel["speed_ratio"] >= rules["fast_speed_ratio"]:
        return SLOW_DOWN
    if gated:
        if rel["elevational_decorrelation"] >= rules["fast_elevational_decorrelation"]:
            return SLOW_DOWN
        return REACQUIRE
    return None  # ungated evaluation of the diagnostic rules alone: no cause, no prompt


def scan_prompts(
    rel: Mapping[str, np.ndarray], levels: np.ndarray, rules: Mapping[str, float], gated: bool = True
) -> list[str | None]:
    """Prompts of many frames: relative features {name: (N,)} (a dict or a DataFrame holding the
    ``RELATIVE_FEATURES`` columns) and levels (N,) -> N prompts."""
    cols = {k: np.asarray(rel[k], dtype=np.float64) for k in RELATIVE_FEATURES}  # extra columns are ignored
    levels = np.asarray(levels)
    return [choose_prompt({k: v[t] for k, v in cols.items()}, int(levels[t]), rules, gated) for t in range(len(levels))]


# ---------------------------------------------------------------- accuracy against injected events
# Simulator event codes (ultrasodm.simulate.EVENT_NAMES, docs/design.md) -> the prompt an operator
# should get. Gain fluctuation has no prompt of its own in the paper: it stays in the confusion
# matrix but not in the accuracy.
EVENT_NAMES = ("none", "rapid_motion", "poor_contact", "gain", "slip_left", "slip_right")
EXPECTED_PROMPT = {
    "none": None,
    "rapid_motion": SLOW_DOWN,
    "poor_contact": CONTACT,
    "gain": None,
    "slip_left": RESCAN_LEFT,
    "slip_right": RESCAN_RIGHT,
}

# ---------------------------------------------------------------- the learned prompt generator
GENERATORS = ("learned", "rules")
# the event codes the cause stage tells apart: those with a prompt of their own
PROMPT_OF_CAUSE = {code: EXPECTED_PROMPT[name] for code, name in enumerate(EVENT_NAMES) if EXPECTED_PROMPT[name]}


def cause_prompts(probabilities: np.ndarray, classes, levels: np.ndarray) -> list[str | None]:
    """Gated prompts from a cause stage: (N, C) probabilities of the event codes ``classes`` (C,)
    and the gate levels (N,) -> the prompt of each frame's most probable cause at caution or
    critical, None when safe."""
    probabilities, levels = np.atleast_2d(np.asarray(probabilities, dtype=np.float64)), np.asarray(levels)
    classes = [int(c) for c in classes]
    unknown = [c for c in classes if c not in PROMPT_OF_CAUSE]
    if unknown:
        raise ValueError(f"cause codes {unknown} have no prompt (known: {sorted(PROMPT_OF_CAUSE)})")
    if probabilities.shape != (len(levels), len(classes)):
        raise ValueError(f"{probabilities.shape} cause probabilities for {len(levels)} frames of {len(classes)} causes")
    best = probabilities.argmax(axis=1)
    return [None if int(lv) == SAFE else PROMPT_OF_CAUSE[classes[b]] for b, lv in zip(best, levels)]


def rules_of(prompts_cfg: Mapping) -> dict[str, float]:
    """The rule thresholds of config ``hitl.prompts`` (its other keys left out)."""
    return {k: float(prompts_cfg[k]) for k in DEFAULT_RULES}


def confusion_matrix(events: np.ndarray, prompts: list[str | None]) -> tuple[np.ndarray, list[str], list[str]]:
    """Counts (events x prompt columns): rows EVENT_NAMES, columns NO_PROMPT + PROMPTS."""
    cols = [NO_PROMPT, *PROMPTS]
    mat = np.zeros((len(EVENT_NAMES), len(cols)), dtype=np.int64)
    events = np.asarray(events)
    if len(events) != len(prompts):
        raise ValueError(f"{len(events)} events for {len(prompts)} prompts")
    for e, p in zip(events, prompts):
        if not 0 <= int(e) < len(EVENT_NAMES):
            raise ValueError(f"unknown event code {int(e)}")
        mat[int(e), cols.index(NO_PROMPT if p is None else p)] += 1
    return mat, list(EVENT_NAMES), cols


def prompt_accuracy(mat: np.ndarray) -> dict:
    """Summary of a confusion matrix from ``confusion_matrix``.

    - accuracy: among frames with an event that has an expected prompt, the share that got exactly
      that prompt (missed frames count as wrong);
    - accuracy_when_prompted: the same among those frames that got any prompt;
    - per event: frames, share prompted, share with the expected prompt;
    - false_prompt_rate: share of event-free frames that got a prompt.
    """
    cols = [NO_PROMPT, *PROMPTS]
    out = {"per_event": {}}
    n_expected = n_correct = n_prompted = 0
    for i, name in enumerate(EVENT_NAMES):
        row = mat[i]
        total = int(row.sum())
        prompted = int(total - row[0])
        expected = EXPECTED_PROMPT[name]
        correct = int(row[cols.index(expected)]) if expected else None
        out["per_event"][name] = {
            "frames": total,
            "share_prompted": prompted / total if total else None,
            "expected_prompt": expected,
            "share_expected_prompt": (correct / total if total else None) if expected else None,
        }
        if expected:
            n_expected += total
            n_correct += correct
            n_prompted += prompted
    none_total = int(mat[0].sum())
    out["accuracy"] = n_correct / n_expected if n_expected else None
    out["accuracy_when_prompted"] = n_correct / n_prompted if n_prompted else None
    out["false_prompt_rate"] = (none_total - int(mat[0, 0])) / none_total if none_total else None
    return out


# Frames of an event counted from its first (1-based): (first, last) of each band, None = no end.
# The bands follow the events' lengths (ultrasodm.simulate.events.DURATIONS: slips 2 frames, rapid
# motion 5-15, contact loss 8-20): a share that falls from the first band to the last says that the
# causal baseline of the diagnostics (the median of the last ``history`` frames) has taken in the
# event's own frames, so that its later frames no longer stand out.
POSITION_BANDS = ((1, 5), (6, 10), (11, None))


def event_positions(events: np.ndarray, scan_ids: np.ndarray) -> np.ndarray:
    """Place of each frame in its event, from 1 (0 for event-free frames): an event is a run of
    consecutive frames of one scan with the same code (the simulator keeps at least 3 quiet frames
    between two events, so no two runs touch)."""
    events, scan_ids = np.asarray(events), np.asarray(scan_ids)
    if len(events) != len(scan_ids):
        raise ValueError(f"{len(events)} events for {len(scan_ids)} scan ids")
    pos = np.zeros(len(events), dtype=np.int64)
    for t in range(len(events)):
        if events[t] <= 0:
            continue
        same_run = t > 0 and events[t - 1] == events[t] and scan_ids[t - 1] == scan_ids[t]
        pos[t] = pos[t - 1] + 1 if same_run else 1
    return pos


def accuracy_by_position(
    events: np.ndarray, prompts: list[str | None], positions: np.ndarray, bands=POSITION_BANDS
) -> list[dict]:
    """Among the frames of events that have an expected prompt, the share given it, per band of
    ``positions`` (``event_positions``): [{"first", "last", "frames", "share_expected_prompt"}]."""
    events, positions = np.asarray(events), np.asarray(positions)
    if not len(events) == len(prompts) == len(positions):
        raise ValueError(f"{len(events)} events, {len(prompts)} prompts and {len(positions)} positions")
    expected = [EXPECTED_PROMPT[EVENT_NAMES[int(e)]] if e >= 0 else None for e in events]
    correct = np.array([x is not None and p == x for p, x in zip(prompts, expected)])
    has_prompt = np.array([x is not None for x in expected])
    out = []
    for first, last in bands:
        sel = has_prompt & (positions >= first) & (positions <= (np.inf if last is None else last))
        n = int(sel.sum())
        out.append(
            {
                "first": first,
                "last": last,
                "frames": n,
                "share_expected_prompt": float(correct[sel].mean()) if n else None,
            }
        )
    return out


def band_label(band: Mapping) -> str:
    """'1-5', '6-10', '11+'."""
    return f"{band['first']}+" if band["last"] is None else f"{band['first']}-{band['last']}"

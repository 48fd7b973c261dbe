"""Prompt generator: constructed frames with a poor-contact wedge, blur and a lateral slip get the
paper's prompts; the confusion matrix / accuracy bookkeeping."""

import cv2
import numpy as np
import pytest

from testkit.hitl import left_wedge, speckle_scan
from ultrasodm.hitl.prompts import (
    CONTACT,
    DEFAULT_RULES,
    NO_PROMPT,
    PROMPT_OF_CAUSE,
    REACQUIRE,
    RESCAN_LEFT,
    RESCAN_RIGHT,
    SLOW_DOWN,
    accuracy_by_position,
    band_label,
    cause_prompts,
    choose_prompt,
    confusion_matrix,
    event_positions,
    prompt_accuracy,
    rules_of,
    scan_prompts,
)
from ultrasodm.priors.flow import flow_estimator, scan_flow
from ultrasodm.uncertainty.diagnostics import relative_features
from ultrasodm.uncertainty.gate import CAUTION, CRITICAL, SAFE

H, W, N = 48, 64, 30


def _speckle_scan(seed=0):
    return speckle_scan(N, H, W, seed)


def _features(frames):
    u8 = np.clip(frames, 0, 255).astype(np.uint8)
    return relative_features(u8, scan_flow(u8, flow_estimator("dis")).astype(np.float32), history=15)


def test_poor_contact_wedge_gives_the_contact_prompt():
    frames, _ = _speckle_scan()
    frames[22][left_wedge(H, W)] *= 0.1  # dark lateral wedge on the left side of the fan
    rel = _features(frames)
    levels = np.full(N, CAUTION)
    prompts = scan_prompts(rel, levels, DEFAULT_RULES)
    assert prompts[22] == CONTACT
    assert rel["side_asymmetry"][22] < -DEFAULT_RULES["contact_asymmetry"]  # the left half got darker
    assert CONTACT not in prompts[:22]  # ordinary frames are not taken for poor contact


def test_blur_gives_slow_down_and_slip_gives_rescan_on_the_right_side():
    frames, fan = _speckle_scan(1)
    frames[20] = cv2.GaussianBlur(frames[20], (0, 0), 2.0) * fan  # motion blur
    for t in range(25, N):  # probe slips left at frame 25: content jumps 3 px to the right
        frames[t] = np.roll(frames[t], 3, axis=1) * fan
    rel = _features(frames)
    prompts = scan_prompts(rel, np.full(N, CAUTION), DEFAULT_RULES)
    assert prompts[20] == SLOW_DOWN
    assert prompts[25] == RESCAN_LEFT
    mirrored = {**{k: v[25] for k, v in rel.items()}, "dx_jump": -rel["dx_jump"][25]}
    assert choose_prompt(mirrored, CAUTION, DEFAULT_RULES) == RESCAN_RIGHT


def test_gate_controls_whether_a_prompt_is_issued():
    calm = {
        "side_asymmetry": 0.0,
        "sharpness_ratio": 1.0,
        "dx_jump": 0.0,
        "speed_ratio": 1.0,
        "brightness_ratio": 1.0,
        "elevational_decorrelation": 0.2,
    }
    contact = {**calm, "side_asymmetry": 0.5, "brightness_ratio": 0.8}
    assert (
        choose_prompt({**contact, "brightness_ratio": 1.1}, CAUTION, DEFAULT_RULES) != CONTACT
    )  # brighter: not contact
    assert choose_prompt(contact, SAFE, DEFAULT_RULES) is None
    assert choose_prompt(contact, SAFE, DEFAULT_RULES, gated=False) == CONTACT
    assert choose_prompt(calm, CAUTION, DEFAULT_RULES) == REACQUIRE
    assert choose_prompt(calm, CRITICAL, DEFAULT_RULES) == REACQUIRE
    assert choose_prompt({**calm, "speed_ratio": 4.0}, CAUTION, DEFAULT_RULES) == SLOW_DOWN
    assert choose_prompt(calm, SAFE, DEFAULT_RULES, gated=False) is None
    assert choose_prompt(calm, CRITICAL, DEFAULT_RULES, gated=False) is None  # ungated: causes only
    # fast elevational motion names a flagged frame's cause, and only a flagged frame's
    sweeping = {**calm, "elevational_decorrelation": 0.45}
    assert choose_prompt(sweeping, CAUTION, DEFAULT_RULES) == SLOW_DOWN
    assert choose_prompt(sweeping, SAFE, DEFAULT_RULES) is None
    assert choose_prompt(sweeping, CAUTION, DEFAULT_RULES, gated=False) is None
    assert (
        choose_prompt({**sweeping, "side_asymmetry": 0.5, "brightness_ratio": 0.8}, CAUTION, DEFAULT_RULES) == CONTACT
    )


def test_confusion_matrix_and_accuracy():
    events = np.array([0, 0, 1, 1, 2, 3, 4, 5])
    prompts = [None, REACQUIRE, SLOW_DOWN, None, CONTACT, REACQUIRE, RESCAN_RIGHT, RESCAN_RIGHT]
    mat, rows, cols = confusion_matrix(events, prompts)
    assert mat.sum() == len(events)
    assert mat[rows.index("rapid_motion"), cols.index(SLOW_DOWN)] == 1
    assert mat[rows.index("rapid_motion"), cols.index(NO_PROMPT)] == 1
    acc = prompt_accuracy(mat)
    # expected-prompt frames: rapid x2, contact, slip_left, slip_right -> correct: 1 + 1 + 0 + 1
    assert acc["accuracy"] == pytest.approx(3 / 5)
    assert acc["accuracy_when_prompted"] == pytest.approx(3 / 4)
    assert acc["false_prompt_rate"] == pytest.approx(0.5)
    assert acc["per_event"]["gain"]["share_expected_prompt"] is None


def test_event_positions_count_within_each_event_of_each_scan():
    events = np.array([0, 2, 2, 2, 0, 1, 1, 1, 2, 2])
    scans = np.array(["a"] * 7 + ["b"] * 3)  # the rapid-motion run goes on across the scan boundary
    assert event_positions(events, scans).tolist() == [0, 1, 2, 3, 0, 1, 2, 1, 1, 2]


def test_accuracy_by_position_splits_the_expected_prompt_share_by_frame_of_the_event():
    # one 12-frame contact loss: its first 5 frames get the prompt, two of frames 6-10, the
    # last two none; a gain event (no expected prompt) and event-free frames do not count
    events = np.array([0] + [2] * 12 + [0, 3, 3])
    prompts = (
        [CONTACT] + [CONTACT] * 5 + [CONTACT, None, CONTACT, REACQUIRE, None, None, None] + [None, REACQUIRE, None]
    )
    bands = accuracy_by_position(events, prompts, event_positions(events, np.zeros(len(events))))
    assert [band_label(b) for b in bands] == ["1-5", "6-10", "11+"]
    assert [b["frames"] for b in bands] == [5, 5, 2]
    assert [b["share_expected_prompt"] for b in bands] == pytest.approx([1.0, 0.4, 0.0])
    empty = accuracy_by_position(np.zeros(3, int), [None] * 3, np.zeros(3, int))
    assert all(b["frames"] == 0 and b["share_expected_prompt"] is None for b in empty)


def test_learned_prompts_name_the_most_probable_cause_of_flagged_frames():
    assert PROMPT_OF_CAUSE == {1: SLOW_DOWN, 2: CONTACT, 4: RESCAN_LEFT, 5: RESCAN_RIGHT}  # gain has none
    proba = np.array([[0.1, 0.7, 0.2], [0.6, 0.3, 0.1], [0.2, 0.3, 0.5], [0.2, 0.3, 0.5]])
    levels = np.array([CAUTION, CRITICAL, CAUTION, SAFE])
    assert cause_prompts(proba, [2, 1, 5], levels) == [SLOW_DOWN, CONTACT, RESCAN_RIGHT, None]
    assert cause_prompts(np.ones((2, 1)), [4], np.array([CAUTION, CAUTION])) == [RESCAN_LEFT] * 2  # one cause
    with pytest.raises(ValueError, match=r"cause codes \[3\] have no prompt"):
        cause_prompts(proba, [2, 1, 3], levels)
    with pytest.raises(ValueError, match="cause probabilities for 3 frames of 3 causes"):
        cause_prompts(proba, [2, 1, 5], levels[:3])


def test_rules_of_the_config_are_the_rule_thresholds_alone():
    cfg = {"generator": "learned", "history": 30, **{k: 2 * v for k, v in DEFAULT_RULES.items()}}
    assert rules_of(cfg) == {k: 2 * v for k, v in DEFAULT_RULES.items()}

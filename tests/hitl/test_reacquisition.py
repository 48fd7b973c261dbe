"""Closed-loop reacquisition: frame selection, replacement, and (slow) the simulator round trip."""

import numpy as np
import pytest

from ultrasodm.hitl.reacquire_jobs import reacquisition_summary
from ultrasodm.hitl.reacquisition import critical_frames, random_frames, replace_frames
from ultrasodm.uncertainty.gate import CAUTION, CRITICAL, SAFE


def test_critical_frames_skip_the_reference_frame():
    levels = np.array([CRITICAL, SAFE, CRITICAL, CAUTION, CRITICAL])
    assert critical_frames(levels).tolist() == [2, 4]


def test_random_frames_are_seeded_distinct_and_never_frame_zero():
    a, b = random_frames(50, 10, seed=3), random_frames(50, 10, seed=3)
    assert np.array_equal(a, b) and len(set(a)) == 10 and a.min() >= 1 and a.max() <= 49
    assert not np.array_equal(a, random_frames(50, 10, seed=4))
    assert random_frames(5, 10, seed=0).tolist() == [1, 2, 3, 4]  # capped at N - 1
    assert random_frames(5, 0, seed=0).size == 0


def test_replace_frames_copies():
    frames = np.zeros((4, 2, 3), np.uint8)
    out = replace_frames(frames, np.array([1, 3]), np.full((2, 2, 3), 7, np.uint8))
    assert out[:, 0, 0].tolist() == [0, 7, 0, 7] and frames.max() == 0
    with pytest.raises(ValueError):
        replace_frames(frames, np.array([1]), np.zeros((2, 2, 3), np.uint8))


def test_summary_pairs_each_condition_with_before():
    import pandas as pd

    rows = []
    for key, fd0 in (("a", 10.0), ("b", 6.0)):
        rows.append(
            {
                "seed": 0,
                "key": key,
                "condition": "before",
                "reacquired_frames": 0,
                "reacquired_event_frames": 0,
                "critical_frames": 3,
                "FD": fd0,
                "DE": 1.0,
            }
        )
        rows.append(
            {
                "seed": 0,
                "key": key,
                "condition": "reacquired",
                "reacquired_frames": 3,
                "reacquired_event_frames": 2,
                "critical_frames": 1,
                "FD": fd0 - 2,
                "DE": 0.5,
            }
        )
    out = {r["condition"]: r for r in reacquisition_summary(pd.DataFrame(rows))}
    assert out["reacquired"]["FD_change_mean"] == pytest.approx(-2.0)
    assert out["reacquired"]["DE_change_mean"] == pytest.approx(-0.5)
    assert out["before"]["FD_mean"] == pytest.approx(8.0) and out["reacquired"]["reacquired_frames"] == 6


@pytest.mark.slow
def test_simulator_round_trip_and_contact_prompt(tmp_path):
    """(slow: builds a phantom, ~30 s) On a simulated scan with poor-contact events: re-rendering at
    the rebuilt true poses reproduces every event-free stored frame exactly and removes the events;
    the diagnostics give the stored contact-loss frames the contact prompt."""
    from ultrasodm.data import io
    from ultrasodm.data.preprocess import model_scaling, resize_frames
    from ultrasodm.hitl.prompts import CONTACT, DEFAULT_RULES, scan_prompts
    from ultrasodm.hitl.reacquisition import true_poses
    from ultrasodm.priors.flow import flow_estimator, scan_flow
    from ultrasodm.simulate import load_phantom, render, simulate_dataset
    from ultrasodm.uncertainty.diagnostics import relative_features
    from ultrasodm.uncertainty.gate import CAUTION

    sim = {
        "seed": 5,
        "n_subjects": 1,
        "scans_per_subject": 1,
        "n_frames": 60,
        "image_size": [60, 80],
        "events": {"rapid_motion": 0.0, "poor_contact": 4.0, "gain": 0.0, "slip": 0.0},
    }
    simulate_dataset(tmp_path, sim, verbose=False)
    ref = io.list_scans(tmp_path)[0]
    scan = io.load_scan(ref)
    S, C = io.read_calib(io.calib_path(tmp_path))
    poses = true_poses(tmp_path, ref.subject, ref.scan, scan.tforms, C)
    again = render(load_phantom(tmp_path, ref.subject), poses, scan.frames.shape[1:], S)
    contact = scan.events == 2
    assert contact.sum() >= 8
    assert np.array_equal(again[~contact], scan.frames[~contact])
    assert np.abs(again[contact].astype(int) - scan.frames[contact]).mean() > 5  # the wedge is gone

    small = resize_frames(scan.frames, (30, 40))
    S_model = model_scaling(S, scan.frames.shape[1:], (30, 40))
    rel = relative_features(
        small,
        scan_flow(small, flow_estimator()).astype(np.float32),
        history=30,
        pixel_mm=(S_model[0, 0], S_model[1, 1]),
    )
    prompts = np.array(scan_prompts(rel, np.full(len(small), CAUTION), DEFAULT_RULES, gated=False), dtype=object)
    assert np.mean(prompts[contact] == CONTACT) >= 0.5
    assert np.mean(prompts[~contact][1:] == CONTACT) <= 0.1

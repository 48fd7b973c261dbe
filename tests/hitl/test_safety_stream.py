"""Streaming safety loop on the real UltrasODM network: per frame pose, sigma^2, level, prompt."""

import numpy as np
import pytest

from testkit.hitl import left_wedge, speckle_scan, ultrasodm_model
from ultrasodm.core.geometry import params_to_matrix
from ultrasodm.hitl.prompts import CONTACT
from ultrasodm.hitl.stream import HITLStream
from ultrasodm.uncertainty.gate import Thresholds, gate_levels

H, W, N = 48, 64, 20


def _run(thresholds, frames, seed=0):
    stream = HITLStream(ultrasodm_model(), thresholds, window=4, k=6, pixel_mm=(0.9, 0.9), seed=seed, history=10)
    rng = np.random.default_rng(0)
    emb = rng.normal(size=(len(frames), 8)).astype(np.float32)
    return [stream.push(frames[t], embedding=emb[t], group=0) for t in range(len(frames))]


@pytest.fixture(scope="module")
def scan():
    frames, _ = speckle_scan(N, H, W)
    frames[14][left_wedge(H, W)] *= 0.1  # frame 14 lost acoustic contact on its left side
    return np.clip(frames, 0, 255).astype(np.uint8)


def test_outputs_follow_the_gate_and_the_contact_frame_gets_its_prompt(scan):
    everything_flagged = Thresholds(0.0, 0.0)  # every frame critical: prompts come from the diagnostics
    out = _run(everything_flagged, scan)
    assert [o.frame for o in out] == list(range(N))
    assert out[0].sigma2 == 0.0 and out[0].prompt is None and np.array_equal(out[0].pose, np.eye(4))
    s2 = np.array([o.sigma2 for o in out[1:]])
    assert (s2 > 0).all()
    assert [o.level for o in out[1:]] == ["critical"] * (N - 1)
    assert out[14].prompt == CONTACT
    assert CONTACT not in [o.prompt for o in out[:14]]
    # the causal pose is the chain of the streamed local estimates
    chain = np.eye(4)
    for o in out[1:]:
        chain = chain @ params_to_matrix(o.local_params)
    np.testing.assert_allclose(out[-1].pose, chain, atol=1e-9)

    # Thresholds between the observed sigma^2: levels match the gate; safe frames get no prompt.
    tau1, tau2 = np.quantile(s2, [0.4, 0.8])
    again = _run(Thresholds(float(tau1), float(tau2)), scan)
    np.testing.assert_allclose([o.sigma2 for o in again[1:]], s2)  # same seed, same sigma^2
    expected = gate_levels(s2, tau1, tau2)
    assert [o.level for o in again[1:]] == [("safe", "caution", "critical")[c] for c in expected]
    assert all(o.prompt is None for o in again if o.level == "safe")
    assert all(o.prompt is not None for o in again[1:] if o.level != "safe")

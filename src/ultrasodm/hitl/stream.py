"""The HITL safety loop per incoming frame: frames in, (pose, sigma^2, level, prompt) out.

Built on the project's streaming predictor (``ultrasodm.predict.streaming.StreamingPredictor``: cached
per-pair features, the trailing window re-run per frame, K MC-dropout passes of the regressor),
to which this adds what the paper's loop adds after the uncertainty: the three-level gate
(``gate``), the frame's image / flow diagnostics against a causal baseline (``diagnostics``) and
the operator prompt (``prompts``). Everything is causal: frame t's output uses frames 0..t only.

The optical flow from the previous frame is computed here (``ultrasodm.priors.flow``, rounded to float16
as the pipeline stores it) unless the caller passes it; it feeds both the model (flow variants)
and the diagnostics. Variants with contrastive priors also need each frame's embedding and DBSCAN
group from the caller (``StreamingPredictor.push``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
from torch import nn

from ultrasodm.hitl.diagnostics import CausalBaseline, frame_features
from ultrasodm.hitl.prompts import DEFAULT_RULES, choose_prompt
from ultrasodm.uncertainty.gate import LEVEL_NAMES, SAFE, Thresholds


@dataclass
class HITLFrame:
    """The safety loop's output for one frame."""

    frame: int
    pose: np.ndarray  # (4, 4) causal T_{0<-t}
    local_params: np.ndarray  # (6,) mu of T_{t-1<-t} (zeros at frame 0)
    sigma2: float  # 0 at frame 0 (the reference)
    level: str  # safe | caution | critical
    prompt: str | None  # operator prompt, None when safe
    diagnostics: dict = field(default_factory=dict)  # relative features (diagnostics.RELATIVE_FEATURES)


class HITLStream:
    """Push frames (uint8 (h, w) at model resolution) one by one; get a :class:`HITLFrame` each."""

    def __init__(
        self,
        model: nn.Module,
        thresholds: Thresholds,
        *,
        window: int,
        k: int,
        pixel_mm,
        seed: int = 0,
        passes_per_call: int | None = None,
        rules: Mapping[str, float] | None = None,
        history: int = 30,
        flow_cfg: Mapping | None = None,
    ):
        """``pixel_mm``: (x, y) spacing in mm of a model-resolution pixel (the cache's S_model diagonal)."""
        from ultrasodm.predict.streaming import StreamingPredictor
        from ultrasodm.priors.flow import flow_estimator

        if k < 2:
            raise ValueError(f"the gate needs a variance: k >= 2 MC-dropout passes, got {k}")
        self.predictor = StreamingPredictor(
            model, window, k=k, seed=seed, passes_per_call=passes_per_call, thresholds=thresholds
        )
        self.thresholds = thresholds
        self.rules = dict(DEFAULT_RULES if rules is None else rules)
        self.history = int(history)
        self.pixel_mm = (float(pixel_mm[0]), float(pixel_mm[1]))
        fc = dict(flow_cfg or {})
        self._flow = flow_estimator(
            fc.get("method", "dis"), fc.get("dis_preset", "medium"), fc.get("dis_finest_scale", 0)
        )
        self.reset()

    def reset(self) -> None:
        """Start a new scan."""
        self.predictor.reset()
        self.baseline = CausalBaseline(self.history)
        self._prev: np.ndarray | None = None
        self._t = -1

    def push(self, frame: np.ndarray, flow: np.ndarray | None = None, embedding=None, group=None) -> HITLFrame:
        frame = np.ascontiguousarray(frame, dtype=np.uint8)
        self._t += 1
        t = self._t
        if t > 0 and flow is None:
            flow = self._flow(self._prev, frame).astype(np.float16).astype(np.float32)  # (2, h, w)
        res = self.predictor.push(frame, flow=flow if t > 0 else None, embedding=embedding, group=group)
        feats = frame_features(frame, flow if t > 0 else None, self.pixel_mm, self._prev if t > 0 else None)
        rel = self.baseline.update(feats, has_flow=t > 0)
        self._prev = frame
        if res is None:  # frame 0: the reference, nothing to estimate
            return HITLFrame(0, np.eye(4), np.zeros(6), 0.0, LEVEL_NAMES[SAFE], None, rel)
        level = int(res.immediate.level)
        return HITLFrame(
            t,
            res.pose,
            res.immediate.params,
            float(res.immediate.sigma2),
            LEVEL_NAMES[level],
            choose_prompt(rel, level, self.rules),
            rel,
        )

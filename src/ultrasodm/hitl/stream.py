"""The HITL safety loop per incoming frame: frames in, (pose, gate score, level, prompt) out.

Built on the project's streaming predictor (``ultrasodm.predict.streaming.StreamingPredictor``: cached
per-pair features, the trailing window re-run per frame, K MC-dropout passes of the regressor),
to which this adds what the paper's loop adds after the uncertainty: the three-level gate
(``gate``), the frame's image / flow diagnostics against a causal baseline (``diagnostics``) and
the operator prompt (``prompts``). Everything is causal: frame t's output uses frames 0..t only.

The optical flow from the previous frame is computed here (``ultrasodm.priors.flow``, rounded to float16
as the pipeline stores it) unless the caller passes it; it feeds both the model (flow variants)
and the diagnostics. Variants with contrastive priors also need each frame's embedding and DBSCAN
group from the caller (``StreamingPredictor.push``).

The gate thresholds the score of the estimator they were calibrated for (``details.estimator`` of
the thresholds file: the one chosen on validation, ``ultrasodm.hitl.compare``), as the offline path:

- ``mc_dropout``: the streamed MC-dropout sigma_t^2 of the trailing window (the offline score is
  the mean over the windows covering the pair; the two agree when a window holds one pair);
- ``error_model``: the saved label-free error model (``ultrasodm.uncertainty.error_model``) on the
  frame's streamed MC-dropout sigma_t^2, its local motion, its index and its diagnostics, with their
  causal context (``CausalContext``, the same class the offline features go through): the offline
  score frame by frame when the streamed sigma^2 and motion are the offline ones (a window of one
  pair). It needs k >= 2 MC passes (sigma^2 is one of its inputs);
- ``acquisition``: the saved classifier's failure probability (``ultrasodm.uncertainty.acquisition``) of
  the frame's relative diagnostics, the same causal numbers as the offline scores frame by frame;
  its baseline history is the classifier's. A cascade (``AcquisitionCascade``) also keeps its held
  baseline here, which takes a frame in after the first stage has scored it. The network then
  gives the pose only (``k`` may be 0).

The estimators that need every seed's network (ensemble, combined) or the variance head are not
streamed here: such thresholds are refused. ``load_gate`` reads a thresholds file with the
classifier it needs.

Which frames get a prompt: those at caution or critical under ``prompt_thresholds`` when given
(the acquisition cascade's own thresholds, ``hitl.uncertainty_jobs.prompt_gate``: a prompt says
what went wrong in the acquisition, the gate how far the pose can be trusted), else under the
gate's. The prompt of such a frame comes from the cascade's cause stage when the stream has
a cascade with one (``prompts="learned"``, whichever estimator gates: the learned generator of
``ultrasodm.hitl.prompts``), else from the diagnostic rules (``prompts="rules"``), as the offline
``evaluate_prompts``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
from torch import nn

from ultrasodm.core.errors import DataError
from ultrasodm.hitl.prompts import DEFAULT_RULES, GENERATORS, cause_prompts, choose_prompt
from ultrasodm.predict.streaming import StreamingPredictor
from ultrasodm.priors.flow import flow_estimator
from ultrasodm.uncertainty.acquisition_model import AcquisitionCascade, failure_probability, load_classifier
from ultrasodm.uncertainty.diagnostics import CausalBaseline, frame_features
from ultrasodm.uncertainty.error_model import ErrorModel, frame_row
from ultrasodm.uncertainty.gate import LEVEL_NAMES, SAFE, Thresholds, gate_level, load_thresholds

STREAMED_ESTIMATORS = ("mc_dropout", "acquisition", "error_model")


@dataclass
class HITLFrame:
    """The safety loop's output for one frame."""

    frame: int
    pose: np.ndarray  # (4, 4) causal T_{0<-t}
    local_params: np.ndarray  # (6,) mu of T_{t-1<-t} (zeros at frame 0)
    sigma2: float | None  # MC-dropout sigma^2 of the pose (0 at frame 0, the reference; None when k = 0)
    level: str  # safe | caution | critical, of ``score``
    prompt: str | None  # operator prompt, None when the prompts' gate says safe
    diagnostics: dict = field(default_factory=dict)  # relative features (diagnostics.RELATIVE_FEATURES)
    score: float = 0.0  # the gate's score (the thresholds' estimator); 0 at frame 0
    estimator: str = "mc_dropout"  # whose score gates


def load_gate(thresholds_path, classifier_path=None):
    """(thresholds, classifier or None) of a calibrated gate and its acquisition file
    (``results/uncertainty/{variant}/acquisition.json``): the acquisition estimator's thresholds need
    it; with any estimator its cause stage names the learned prompts. The error model's thresholds
    need its file too (``uncertainty.error_model.load_error_model``, given to ``HITLStream``)."""
    th = load_thresholds(thresholds_path)
    estimator = th.details.get("estimator", "mc_dropout")
    if estimator not in STREAMED_ESTIMATORS:
        raise DataError(
            f"{thresholds_path}: estimator {estimator!r} is not streamed (only {', '.join(STREAMED_ESTIMATORS)})"
        )
    if classifier_path is None:
        if estimator == "acquisition":
            raise DataError(f"{thresholds_path}: the acquisition estimator's gate needs its classifier file")
        return th, None
    return th, load_classifier(classifier_path)


def _estimator(th: Thresholds) -> str:
    name = str(th.details.get("estimator", "mc_dropout"))
    if name not in STREAMED_ESTIMATORS:
        raise ValueError(f"estimator {name!r} is not streamed (only {', '.join(STREAMED_ESTIMATORS)})")
    return name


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
        history: int | None = None,
        flow_cfg: Mapping | None = None,
        classifier=None,
        prompts: str | None = None,
        error_model: ErrorModel | None = None,
        prompt_thresholds: Thresholds | None = None,
    ):
        """``pixel_mm``: (x, y) spacing in mm of a model-resolution pixel (the cache's S_model diagonal);
        ``classifier``: the acquisition estimator's (``acquisition.load_classifier``), needed when
        the thresholds are that estimator's; ``history`` defaults to the classifier's, else 30;
        ``prompts``: the generator (``prompts.GENERATORS``; None: ``learned`` when ``classifier``
        is a cascade with a cause stage, else ``rules``); ``error_model``: needed when the
        thresholds are the error model's; ``prompt_thresholds``: the prompts' own gate (None: the
        gate's levels prompt)."""
        self.estimator = _estimator(thresholds)
        self.prompt_thresholds = prompt_thresholds
        self.prompt_estimator = self.estimator if prompt_thresholds is None else _estimator(prompt_thresholds)
        scores = {self.estimator, self.prompt_estimator}  # what the stream must compute
        if scores & {"mc_dropout", "error_model"} and k < 2:
            raise ValueError(f"the {self.estimator} gate needs a variance: k >= 2 MC-dropout passes, got {k}")
        if "acquisition" in scores and classifier is None:
            raise ValueError("the acquisition estimator's thresholds need its classifier")
        if "error_model" in scores and error_model is None:
            raise ValueError("the error model's thresholds need its error model")
        self.error_model = error_model if "error_model" in scores else None
        if classifier is not None:
            if history is not None and int(history) != classifier.history:
                raise ValueError(f"history {history} differs from the classifier's {classifier.history}")
            history = classifier.history
        self.classifier = classifier if "acquisition" in scores else None
        has_cause = isinstance(classifier, AcquisitionCascade) and classifier.cause is not None
        self.prompts = ("learned" if has_cause else "rules") if prompts is None else str(prompts)
        if self.prompts not in GENERATORS:
            raise ValueError(f"prompts {self.prompts!r}: expected one of {', '.join(GENERATORS)}")
        if self.prompts == "learned" and not has_cause:
            raise ValueError("the learned prompts need an acquisition cascade with its cause stage")
        # the cascade whose held baseline the stream keeps: the gate's, or the learned prompts' (None
        # when neither reads it, so that a rules-prompted MC-dropout stream runs no regression)
        uses_cascade = "acquisition" in scores or self.prompts == "learned"
        self.cascade = classifier if isinstance(classifier, AcquisitionCascade) and uses_cascade else None
        # the predictor gates only its own MC-dropout sigma^2; other scores are gated here
        self.predictor = StreamingPredictor(
            model,
            window,
            k=k,
            seed=seed,
            passes_per_call=passes_per_call,
            thresholds=thresholds if self.estimator == "mc_dropout" else None,
        )
        self.thresholds = thresholds
        self.rules = dict(DEFAULT_RULES if rules is None else rules)
        self.history = 30 if history is None else int(history)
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
        # the cascade's held baseline (acquisition.AcquisitionCascade): from frame 1, the first frame
        # its first stage scores, as offline (acquisition.held_features over frames 1..N-1)
        self.held_baseline = CausalBaseline(self.history)
        self.error_context = self.error_model.context() if self.error_model is not None else None
        self._prev: np.ndarray | None = None
        self._prev_rel: Mapping[str, float] | None = None  # frame t-1's diagnostics (t >= 2)
        self._prev_held: Mapping[str, float] | None = None  # ... against the held baseline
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
            return HITLFrame(0, np.eye(4), np.zeros(6), 0.0, LEVEL_NAMES[SAFE], None, rel, 0.0, self.estimator)
        sigma2 = None if res.immediate.sigma2 is None else float(res.immediate.sigma2)
        two, held = self._two_rows(rel, feats)
        scores = {"mc_dropout": sigma2}
        if self.classifier is not None and self.cascade is None:  # a single-stage classifier file
            scores["acquisition"] = float(failure_probability(self.classifier, two)[-1])
        elif self.classifier is not None:
            scores["acquisition"] = float(self.cascade.score_with_held(two, held)[-1])
        if self.error_context is not None:
            row = frame_row(sigma2, res.immediate.params, t, {**feats, **rel})
            scores["error_model"] = float(self.error_model.score(self.error_context.push(row)[None, :])[0])
        score = scores[self.estimator]
        level = gate_level(score, self.thresholds)
        # which frames get a prompt: the prompts' own gate, or the gate's levels
        prompt_level = (
            level
            if self.prompt_thresholds is None
            else gate_level(scores[self.prompt_estimator], self.prompt_thresholds)
        )
        if self.prompts == "learned":
            proba = self.cascade.cause_probabilities(two, held)[-1:]
            prompt = cause_prompts(proba, self.cascade.cause.classes_, np.array([prompt_level]))[0]
        else:
            prompt = choose_prompt(rel, prompt_level, self.rules)
        return HITLFrame(
            t, res.pose, res.immediate.params, sigma2, LEVEL_NAMES[level], prompt, rel, score, self.estimator
        )

    def _two_rows(self, rel: Mapping[str, float], feats: Mapping[str, float]):
        """This frame's diagnostics and the previous frame's as one scan of two rows (frame 1, the
        first with flow, as a scan of one), as the classifiers read them offline; with a cascade
        the same against its held baseline (else None). The cascade's first stage decides whether
        the held baseline takes this frame in, after it has been compared with it, as offline."""

        def rows(prev, now):
            frames = [now] if prev is None else [prev, now]
            return {k: np.array([f[k] for f in frames]) for k in now}

        two = rows(self._prev_rel, rel)
        self._prev_rel = rel
        if self.cascade is None:
            return two, None
        first = float(failure_probability(self.cascade.stage1, two)[-1])
        held = self.held_baseline.update(dict(feats), has_flow=True, include=first < self.cascade.hold_probability)
        two_held = rows(self._prev_held, held)
        self._prev_held = held
        return two, two_held

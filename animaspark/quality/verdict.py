"""The quality checks' verdict: measured values (checks.assess) against the thresholds (QualityConfig,
config group quality/) -> per check a score in [0, 1], a pass and, when it fails, a one-line reason naming
the value and the threshold (QualityReport). Apart from the measuring, so thresholds can change without
measuring again (scripts/door_bench.py re-judges its cached values)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

CHECKS = (
    "frame0_found",
    "visible",
    "lost_joint",
    "extra_disks",
    "in_silhouette",
    "motion",
    "plane",
    "frame0_match",
    "bone_stability",
    "in_step",
)


SYNC_STEPS = 48  # the clip length (frame steps) max_sync_lead was measured at: the door bench's 49 frames


@dataclass
class QualityConfig:
    min_frame0_found: float = 0.7  # share of the joints render.json shows found in frame 0 or tracked in frames 1-2
    min_visible: float = 0.6  # mean share of frames a shown joint is seen
    max_lost_fraction: float = 0.45  # longest run of frames a frame-0 joint is lost, share of the clip
    min_bone_stability: float = 0.7  # 1 - median relative spread of bone lengths in the image
    min_in_silhouette: float = 0.9  # share of seen joints with the mesh around them
    max_extra_disks: int = 2  # coloured disks matching no joint, beyond those of frame 0
    min_motion_px: float = 1.0  # mean per-joint motion (std over time, pixels)
    max_foreshortening: float = 0.8  # 90th percentile of |bone length / frame-0 length - 1|
    max_sync_lead: float = 0.1  # how much better another lag explains the mesh's flow (49 frames; more on shorter)
    min_frame0_psnr: float = 25.5  # frame 0 vs the conditioning image, dB (checked where the image is given)
    extra: dict = field(default_factory=dict)


@dataclass
class QualityReport:
    scores: dict[str, float]
    passed: dict[str, bool]
    values: dict[str, float]
    reasons: dict[str, str] = field(default_factory=dict)  # per failed check: value against threshold

    @property
    def ok(self) -> bool:
        return all(self.passed.values())

    @property
    def total(self) -> float:
        return float(np.mean(list(self.scores.values()))) if self.scores else 0.0

    def as_dict(self) -> dict:
        return {
            "ok": self.ok,
            "total": self.total,
            "scores": self.scores,
            "passed": self.passed,
            "values": self.values,
            "reasons": self.reasons,
        }

    def failures(self) -> list[str]:
        return [k for k, v in self.passed.items() if not v]


def judge_values(values: dict[str, float], cfg: QualityConfig, view: str) -> QualityReport:
    """Scores, passes and the failed checks' reasons from the measured values (checks.assess's; the door
    benchmark applies other thresholds to cached values)."""
    v, c = values, cfg
    start = v.get("early_found", v["frame0_found"])  # a disk frame 0's detection missed but tracked right after
    # max_sync_lead holds for SYNC_STEPS frame steps; a correlation over fewer is noisier (~ 1 / sqrt(steps))
    lead_max = c.max_sync_lead * max(1.0, float(np.sqrt(SYNC_STEPS / max(1.0, v.get("sync_steps", SYNC_STEPS)))))
    checks = {  # name: (score, passed, reason when failing)
        "frame0_found": (
            start,
            start >= c.min_frame0_found,
            f"joints missing at the start ({start:.2f} of those conditioning.png shows found in frame 0 or "
            f"tracked in frames 1-2 < {c.min_frame0_found})",
        ),
        "visible": (
            v["visible"],
            v["visible"] >= c.min_visible,
            f"joints blurred or vanishing ({v['visible']:.2f} of frames seen < {c.min_visible})",
        ),
        "lost_joint": (
            1.0 - v["lost_run"],
            v["lost_run"] <= c.max_lost_fraction,
            f"a joint vanished for {v['lost_run']:.0%} of the frames (> {c.max_lost_fraction:.0%})",
        ),
        "extra_disks": (
            1.0 / (1.0 + v["extra_disks"]),
            v["extra_disks"] <= c.max_extra_disks,
            f"hallucinated disks ({v['extra_disks']:g} > {c.max_extra_disks})",
        ),
        "in_silhouette": (
            v["in_silhouette"],
            v["in_silhouette"] >= c.min_in_silhouette,
            f"skeleton left the mesh ({v['in_silhouette']:.2f} < {c.min_in_silhouette})",
        ),
        "motion": (
            float(np.clip(v["motion_px"] / (4 * c.min_motion_px), 0, 1)),
            v["motion_px"] >= c.min_motion_px,
            f"too little motion ({v['motion_px']:.2f} px < {c.min_motion_px})",
        ),
        "plane": (
            float(np.clip(1.0 - v["foreshortening"], 0, 1)),
            v["foreshortening"] <= c.max_foreshortening,
            f"motion out of the {view} plane (foreshortening {v['foreshortening']:.2f} > {c.max_foreshortening})",
        ),
        "in_step": (
            float(np.clip(1.0 - v["sync_lead"] / (2 * lead_max), 0, 1)),
            v["sync_lead"] <= lead_max,
            f"skeleton and mesh out of step (the mesh's flow follows the joints {v['sync_lag']:+.0f} frames off: "
            f"correlation {v['sync_lead']:.2f} above in step > {lead_max:.2f})",
        ),
        "bone_stability": (
            float(np.clip(1.0 - v["bone_spread"], 0, 1)),
            1.0 - v["bone_spread"] >= c.min_bone_stability,
            f"unstable bone lengths (spread {v['bone_spread']:.2f} > {1 - c.min_bone_stability:.2f})",
        ),
    }
    if "frame0_psnr" in v:
        checks["frame0_match"] = (
            float(np.clip(v["frame0_psnr"] / 40.0, 0, 1)),
            v["frame0_psnr"] >= c.min_frame0_psnr,
            f"frame 0 differs from the conditioning image (PSNR {v['frame0_psnr']:.1f} < {c.min_frame0_psnr} dB)",
        )
    scores = {k: float(s) for k, (s, _, _) in checks.items()}
    passed = {k: bool(p) for k, (_, p, _) in checks.items()}
    reasons = {k: r for k, (_, p, r) in checks.items() if not p}
    return QualityReport(scores, passed, dict(values), reasons)

"""The stages of a run, each a function (the run, its inputs) -> a dataclass; pipeline.py chains them.

    stage    function                                  result     files in the run dir
    render   render(run)                               Rendered   conditioning.png, render.json
    video    choose_video(run, rendered)               Chosen     video.mp4, candidates/, .cache/video.npz
    track    track(run, rendered, chosen)              Tracked    .cache/track.npz
    motion   motion(run, rendered, chosen, tracked)    Exported   motion.npz, animation.glb, animation.bvh,
                                                                  preview.mp4, contact_sheet.png, viewer.html

`stage=` stops after render, video, track, kinematics, lift or export (STAGES); the motion stage
writes motion.npz with the tracks (stage=track), the 2D kinematics (kinematics), the lift (lift) and
exports (export), as far as `stage` asks. Only the video frames and
render.json's frame-0 metadata flow from the video stage onwards: nothing after it reads the clip a
reference video was rendered from. The building blocks are shared with curation (distill/), the
benchmarks (evaluation/) and the tests: prepare_conditioning, make_video, extract_motion.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .assets.rig import Rig
from .cache import digest, path_digest
from .config import CameraConfig, ExportConfig, ModelConfig, RenderConfig, check_video_size, from_dict, option
from .errors import AnimaSparkError, warn
from .export.bvh import export_bvh
from .export.glb import export_glb
from .export.preview import write_preview
from .io import jsonable, read_text, write_json, write_npz, write_png, write_video
from .motion.detect import Detection, detect_joints
from .motion.kinematics import KinematicsConfig, solve_kinematics, trusted_tracks
from .motion.lift import LiftConfig, lift, measured_positions
from .motion.track import TrackerConfig, Tracks, cotracker3_source, run_tracker
from .paths import resolve_input
from .quality.checks import assess
from .quality.register import register_frame0
from .quality.verdict import QualityConfig, QualityReport
from .render.camera import Camera
from .render.conditioning import (
    Conditioning,
    DrawnJoints,
    build_conditioning,
    framing_points,
    model_axes,
    render_meta,
)
from .render.views import select_view
from .report.viewer import write_viewer
from .video.backends import (
    FileVideoConfig,
    SyntheticConfig,
    VideoConfig,
    VideoResult,
    clip_times,
    load_file_video,
    render_reference,
)
from .video.synthetic import (
    MOTIONS,
    analyse_topology,
    generate_motion,
    parse_motion,
    rig_anatomy,
    unknown_motion_error,
)
from .video.wan import WanConfig, check_inputs, generate

log = logging.getLogger("animaspark")

STAGES = ("render", "video", "track", "kinematics", "lift", "export")
GENERATED = ("synthetic", "tiny", "wan22_ti2v_5b", "wan22_i2v_a14b")  # backends that make a video from the prompt


# ---------------------------------------------------------------------------------------------- config
@dataclass
class RunConfig:
    model: ModelConfig
    camera: CameraConfig
    render: RenderConfig
    video: VideoConfig
    tracker: TrackerConfig
    kinematics: KinematicsConfig
    lift: LiftConfig
    export: ExportConfig
    quality: QualityConfig = field(default_factory=QualityConfig)
    stage: str = "export"
    prompt: str = ""
    seed: int = 0
    progress: bool = True
    num_candidates: int = 1
    quality_gate: bool = True  # a run whose candidates all fail the checks stops with their scores
    candidate: int = -1  # >= 0: export this candidate (0..num_candidates-1), whatever its scores
    cache: bool = True  # reuse stages whose inputs and config are unchanged (run_dir/.cache)


def video_config(d: dict | None):
    """The video group's dataclass depends on its backend (their keys differ)."""
    d = dict(d or {})
    b = d.get("backend", "reference")
    if b == "reference":
        return from_dict(VideoConfig, d, "video")
    if b == "file":
        return from_dict(FileVideoConfig, d, "video")
    if b == "synthetic":
        return from_dict(SyntheticConfig, d, "video")
    if b in ("tiny", "wan22_ti2v_5b", "wan22_i2v_a14b"):
        return from_dict(WanConfig, d, "video")
    raise AnimaSparkError(
        "config",
        "video.backend",
        f"expected reference, file, synthetic, tiny, wan22_ti2v_5b or wan22_i2v_a14b, got {b!r}",
    )


def parse_config(cfg: dict[str, Any]) -> RunConfig:
    stage = option(cfg, "stage", str, STAGES[-1], choices=STAGES)
    rc = RunConfig(
        model=from_dict(ModelConfig, cfg.get("model"), "model"),
        camera=from_dict(CameraConfig, cfg.get("camera"), "camera"),
        render=from_dict(RenderConfig, cfg.get("render"), "render"),
        video=video_config(cfg.get("video")),
        tracker=from_dict(TrackerConfig, cfg.get("tracker"), "tracker"),
        kinematics=from_dict(KinematicsConfig, cfg.get("kinematics"), "kinematics"),
        lift=from_dict(LiftConfig, cfg.get("lift"), "lift"),
        export=from_dict(ExportConfig, cfg.get("export"), "export"),
        quality=from_dict(QualityConfig, cfg.get("quality"), "quality"),
        stage=stage,
        prompt=read_prompt(cfg),
        seed=option(cfg, "seed", int, 0, ge=0, lt=2**32),
        progress=option(cfg, "progress", bool, True),
        num_candidates=option(cfg, "num_candidates", int, 1, ge=1, le=64),
        quality_gate=option(cfg, "quality_gate", bool, True),
        candidate=option(cfg, "candidate", int, -1, ge=-1, le=63),
        cache=option(cfg, "cache", bool, True),
    )
    # frames are decoded at the render's size (and at the video model's before that): refuse what
    # cannot be held before anything is allocated
    n = getattr(rc.video, "num_frames", 0)
    check_video_size(n, rc.render.width, rc.render.height)
    if hasattr(rc.video, "width") and hasattr(rc.video, "height"):
        check_video_size(n, rc.video.width, rc.video.height)
    needs_prompt = rc.video.backend in GENERATED
    if needs_prompt and STAGES.index(stage) >= STAGES.index("video") and not rc.prompt.strip():
        if not getattr(rc.video, "motion", ""):
            raise AnimaSparkError(
                "config", "prompt", 'expected a text prompt describing the motion, e.g. prompt="a dog walking"'
            )
    if rc.video.backend == "synthetic" and STAGES.index(stage) >= STAGES.index("video"):
        check_synthetic_motion(rc)
    if rc.candidate >= rc.num_candidates:
        raise AnimaSparkError(
            "config", "candidate", f"expected one of 0..{rc.num_candidates - 1} (num_candidates), got {rc.candidate}"
        )
    rc.model.path = str(resolve_input(rc.model.path, "model.path"))
    if rc.tracker.name == "cotracker3" and STAGES.index(stage) >= STAGES.index("track"):
        cotracker3_source(rc.tracker)  # its weights are on this machine: checked before a video is made
    return rc


def check_synthetic_motion(rc: RunConfig) -> None:
    """The synthetic generator makes the motion the prompt names: a prompt naming none (or a video.motion that
    is not one) is refused here, before any work, in one line with the nearest motions."""
    if rc.video.motion and rc.video.motion not in MOTIONS:
        raise unknown_motion_error(rc.video.motion, "video.motion")
    if not parse_motion(rc.video.motion or rc.prompt).motion:
        raise unknown_motion_error(rc.prompt)


def read_prompt(cfg: dict[str, Any]) -> str:
    """`prompt`, or the UTF-8 text of `prompt_file` (for prompts with commas, colons or any script,
    which Hydra's override grammar would otherwise need quoted)."""
    prompt = option(cfg, "prompt", str, "")
    path = option(cfg, "prompt_file", str, "")
    if not path:
        return prompt
    if prompt:
        raise AnimaSparkError("config", "prompt_file", "expected either prompt or prompt_file, got both")
    text = read_text(resolve_input(path, "prompt_file"), "prompt_file", max_bytes=1 << 16).strip()
    if not text:
        raise AnimaSparkError(path, "prompt_file", "expected a text prompt, got an empty file")
    return " ".join(text.split())  # one line: the prompt goes into logs, report.json and the video model


class Timer:
    """Seconds per named step, summed over repeats (report.json's timings_s)."""

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str):
        t0 = time.perf_counter()
        yield
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


@dataclass
class Run:
    """What every stage of one run reads: its config, the model, the run dir and the timer."""

    rc: RunConfig
    rig: Rig
    run_dir: Path
    timer: Timer = field(default_factory=Timer)

    @property
    def stop(self) -> int:
        """The index in STAGES of the last stage this run computes."""
        return STAGES.index(self.rc.stage)


# ---------------------------------------------------------------------------------------------- 1 render
@dataclass
class Rendered:
    """Stage 1: render.json's content, and the conditioning (image, camera, renderer) once a stage has
    needed it (a render reused from the cache builds it on first use)."""

    meta: dict
    cond: Conditioning | None = None

    def conditioning(self, run: Run) -> Conditioning:
        if self.cond is None:
            self.cond, _ = prepare_conditioning(run.rc, run.rig, run.stop)
        return self.cond

    def camera(self) -> Camera:
        return Camera.from_dict(self.meta["camera"])

    def base_local(self, rig: Rig) -> np.ndarray:
        return rig.base_local(self.meta["model"]["base_pose"])

    def close(self) -> None:
        if self.cond is not None:
            self.cond.renderer.close()


def prepare_conditioning(rc: RunConfig, rig: Rig, stop: int = len(STAGES) - 1) -> tuple[Conditioning, dict]:
    """The conditioning (image, camera, colours) and its render.json content.

    For video=reference the base pose is the clip's frame 0 (what the reference video starts with)
    and the camera frames the clip's whole motion. rc.camera.view (an automatic view) and
    rc.model.base_pose (a reference clip) are set to what was rendered."""
    selection = None
    if rc.camera.view in ("", "auto"):
        anatomy = None
        if rc.video.backend == "synthetic":  # the rig's own anatomy decides what a generic word means
            axes = model_axes(rig, rc.model)
            anatomy = rig_anatomy(analyse_topology(rig, axes.up, axes.forward))
        selection = select_view(getattr(rc.video, "motion", "") or rc.prompt, rc.model.category, anatomy)
        rc.camera.view = selection.view
        log.info("view %s chosen for %r (%s): %s", selection.view, rc.prompt, rc.model.category, selection.rule)
    frame_points = _framing(rc, rig, stop)
    cond = build_conditioning(rig, rc.model, rc.camera, rc.render, frame_points)
    meta = render_meta(cond, rig, rc.model, rc.camera)
    meta["view"]["selection"] = (
        {
            "auto": True,
            "prompt": rc.prompt,
            "category": rc.model.category,
            "rule": selection.rule,
            "word": selection.matched,
            "motion": selection.motion,
        }
        if selection is not None
        else {"auto": False}
    )
    return cond, meta


def _framing(rc: RunConfig, rig: Rig, stop: int) -> np.ndarray | None:
    """World points the camera must keep in frame: the poses of the motion when it is known before the
    video (a reference clip, the synthetic generator's motion: wing beats, jumps), else None."""
    if rc.video.backend == "reference" and (rc.video.clip or stop >= STAGES.index("video")):
        if not rc.video.clip:
            raise AnimaSparkError(
                rig.path,
                "video.clip",
                "expected a clip name for video=reference; the file has "
                + (", ".join(repr(c.name) for c in rig.clips) or "none"),
            )
        clip = rig.find_clip(rc.video.clip)
        rc.model.base_pose = clip.name
        times = clip_times(clip.duration, clip.start, rc.video.num_frames, rc.video.fps, rc.video.loop)
        local = rig.clip_local(clip, times[:: max(1, len(times) // 16)])
        return np.concatenate([framing_points(rig, lc) for lc in local])
    if rc.video.backend == "synthetic" and (rc.video.motion or rc.prompt) and stop >= STAGES.index("video"):
        axes = model_axes(rig, rc.model)
        mot = generate_motion(
            rig,
            parse_motion(rc.video.motion or rc.prompt),
            rc.video.num_frames,
            rc.video.fps,
            axes.up,
            axes.forward,
            seed=rc.seed,
            base_local=rig.base_local(rc.model.base_pose),
        )
        return np.concatenate([framing_points(rig, lc) for lc in mot.local[:: max(1, len(mot.local) // 16)]])
    return None


def render(run: Run) -> Rendered:
    """Stage 1: conditioning.png and render.json."""
    with run.timer("render"):
        cond, meta = prepare_conditioning(run.rc, run.rig, run.stop)
    run.run_dir.mkdir(parents=True, exist_ok=True)
    write_png(run.run_dir / "conditioning.png", cond.image)
    write_json(run.run_dir / "render.json", meta)
    return Rendered(meta, cond)


def read_render(run: Run) -> Rendered:
    """Stage 1 reused: render.json of an earlier run, with what the later stages read from it present;
    the run's view and base pose become the ones it was rendered with."""
    meta = json_object(run.run_dir / "render.json")
    # a KeyError or TypeError here sends the stage to be recomputed (StageCache.load)
    _ = meta["model"]["base_pose"], meta["view"]["requested"], meta["camera"], float(meta["alpha"])
    _ = [(j["color"], j["pixel"], j["parent"], j["rig_joint"], j["name"]) for j in meta["joints"]]
    rc = run.rc
    rc.model.base_pose = meta["model"]["base_pose"]
    rc.camera.view = meta["view"]["requested"] if rc.camera.view in ("", "auto") else rc.camera.view
    return Rendered(meta)


def render_report(rendered: Rendered) -> dict:
    meta = rendered.meta
    log.info(
        "view %s (%s), %d joints drawn, alpha %.5f world/px",
        meta["view"]["resolved"],
        meta["view"]["rule"],
        len(meta["joints"]),
        meta["alpha"],
    )
    render_section = {
        "view": meta["view"],
        "joints": len(meta["joints"]),
        "hidden_by_joint": sum(j["hidden_by_joint"] for j in meta["joints"]),
        "hidden_by_mesh": sum(j["hidden_by_mesh"] for j in meta["joints"]),
        "min_color_distance": meta["colors"]["min_distance"],
    }
    return {"render": render_section}


def json_object(path: Path) -> dict:
    d = json.loads(path.read_text())
    if not isinstance(d, dict):
        raise ValueError(f"{path.name}: expected a JSON object")
    return d


# ---------------------------------------------------------------------------------------------- 2 video
def make_video(rc: RunConfig, rig: Rig, cond: Conditioning, seed: int, meta: dict | None = None) -> VideoResult:
    """One video from the conditioning image and the prompt, by the configured backend.
    meta: render.json's content (video=file registers its frame 0 to the image it describes)."""
    b = rc.video.backend
    if b == "reference":
        return render_reference(rig, cond.renderer, rc.video, progress=rc.progress)
    if b == "file":
        path = resolve_input(rc.video.path, "video.path")
        register = None
        if rc.video.register and meta is not None:
            register = functools.partial(register_frame0, meta=meta, source=str(path))
        return load_file_video(
            path,
            cond.camera.width,
            cond.camera.height,
            cond.image,
            rc.video.frame0_psnr_warn,
            meta=meta,
            num_frames=rc.video.num_frames,
            register=register,
            fps=rc.video.fps,
        )
    if b == "synthetic":
        return _synthetic_video(rc, rig, cond, seed)
    wcfg = check_inputs(rc.video, cond.image, rc.prompt)
    return generate(cond.image, rc.prompt, wcfg, seed=seed, progress=rc.progress)


def _synthetic_video(rc: RunConfig, rig: Rig, cond: Conditioning, seed: int) -> VideoResult:
    spec = parse_motion(rc.video.motion or rc.prompt)
    mot = generate_motion(
        rig,
        spec,
        rc.video.num_frames,
        rc.video.fps,
        cond.axes.up,
        cond.axes.forward,
        seed=seed,
        base_local=cond.base_local,
    )
    seq = cond.renderer.render_sequence(rig.world(mot.local), progress=rc.progress, desc="synthetic video")
    info = {
        "generator": "synthetic (rig-aware motion, no video model)",
        "motion_rule": spec.rule,
        **{k: v for k, v in mot.info.items() if k != "local"},
    }
    return VideoResult(seq.frames, float(rc.video.fps), "synthetic", jsonable(info), seq)


@dataclass
class Chosen:
    """Stage 2: the video the motion is extracted from, the seed that made it, every candidate's scores
    (report.json's `candidates`) and the chosen one's; `extraction`: the chosen candidate's motion, kept
    for the next stages of this run (not cached)."""

    video: VideoResult
    seed: int
    candidates: list[dict] | None = None
    chosen: dict | None = None
    extraction: Extraction | None = None


def video_key(rc: RunConfig) -> tuple:
    K = rc.num_candidates
    chosen = rc.candidate if rc.candidate >= 0 else None
    return rc.video, rc.prompt, rc.seed, K, rc.quality, rc.quality_gate, rc.tracker if K > 1 else None, chosen


def choose_video(run: Run, rendered: Rendered) -> Chosen:
    """Stage 2: num_candidates videos (seeds seed..seed+K-1), each scored by the quality checks; the best
    passing one is kept (video.mp4). A run whose candidates all fail stops here (quality_gate)."""
    rc = run.rc
    K = rc.num_candidates
    if K > 1 and rc.video.backend in ("reference", "file"):
        log.warning("num_candidates=%d: the %s backend makes one video; using 1", K, rc.video.backend)
        K = 1
    cond = rendered.conditioning(run)
    # the door judges the video by the colour tracker whatever `tracker` extracts the motion with: a
    # baseline tracker (lk) losing disks is no fault of the video (its own figures go to report.json's track)
    jrc = rc if rc.tracker.name == "color" else dataclasses.replace(rc, tracker=TrackerConfig())
    scored = []
    for k in range(K):
        seed = rc.seed + k
        video = _candidate(run, cond, k, seed, rendered.meta)
        if run.stop < STAGES.index("track"):
            return _store_video(run, Chosen(video, seed))
        timer, stop = (run.timer, run.stop) if jrc is rc else (Timer(), STAGES.index("track"))
        ex, q = judge(video.frames, rendered.meta, run.rig, cond.base_local, cond.camera, jrc, timer, stop, cond.image)
        if jrc is not rc:  # the configured tracker's extraction is made by the track stage; this was judging
            ex = None
            run.timer.timings["quality"] = run.timer.timings.get("quality", 0.0) + sum(timer.timings.values())
        log.info(
            "candidate %d (seed %d): score %.3f, %s",
            k,
            seed,
            q.total,
            "passes" if q.ok else "fails " + ", ".join(q.failures()),
        )
        scored.append((q, video, ex, seed))
    candidates = [{"index": i, "seed": sd, **q.as_dict()} for i, (q, _, _, sd) in enumerate(scored)]
    q, video, ex, seed = _gate(rc, scored, candidates)
    chosen = {"seed": seed, "score": q.total, "passed": q.ok}
    return _store_video(run, Chosen(video, seed, candidates, chosen, ex))


def _candidate(run: Run, cond: Conditioning, k: int, seed: int, meta: dict) -> VideoResult:
    """Candidate k: generated, or read back from candidates/video_k.npz when an earlier run in this run
    dir generated it from the same image, prompt, video config and seed (a paid or slow generation is
    never repeated: a run whose candidates all failed reruns with quality_gate=false or candidate=K in
    seconds). Each generated candidate is also written as candidates/video_k.mp4 to look at."""
    rc, folder = run.rc, run.run_dir / "candidates"
    if rc.video.backend not in GENERATED:  # a reference render or a user's file: nothing to keep
        with run.timer("video"):
            return make_video(rc, run.rig, cond, seed, meta)
    key = digest(
        "candidate",
        hashlib.sha256(cond.image.tobytes()).hexdigest(),
        path_digest(rc.model.path),
        rc.video,
        rc.prompt,
        seed,
    )
    stored = _read_candidate(folder / f"video_{k}.npz", key)
    if stored is not None:
        log.info("candidate %d (seed %d): generated by an earlier run, read from candidates/", k, seed)
        return stored
    with run.timer("video"):
        video = make_video(rc, run.rig, cond, seed, meta)
    write_npz(
        folder / f"video_{k}.npz",
        key=key,
        frames=video.frames,
        fps=video.fps,
        backend=video.backend,
        info=json.dumps(jsonable(video.info)),
    )
    write_video(folder / f"video_{k}.mp4", video.frames, video.fps, crf=18)
    return video


def _read_candidate(path: Path, key: str) -> VideoResult | None:
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            frames = z["frames"]
            video = VideoResult(frames, float(z["fps"]), str(z["backend"]), json.loads(str(z["info"])))
    except (OSError, ValueError, KeyError, EOFError) as e:
        warn(path, None, f"unreadable candidate ({type(e).__name__}); it is generated again")
        return None
    if frames.ndim != 4 or frames.dtype != np.uint8 or len(frames) < 2:
        return None
    return video


def judge(
    frames: np.ndarray,
    meta: dict,
    rig: Rig,
    base_local: np.ndarray,
    camera: Camera,
    rc: RunConfig,
    timer: Timer | None = None,
    stop: int = len(STAGES) - 1,
    conditioning: np.ndarray | None = None,
) -> tuple[Extraction, QualityReport]:
    """A candidate video through the door: its motion extracted (up to `stop`) and scored by the quality
    checks (conditioning: the conditioning image, for the frame-0 check). The one path candidates,
    curation, training's validation and the door benchmark share."""
    timer = timer or Timer()
    ex = extract_motion(frames, meta, rig, base_local, camera, rc, timer, stop)
    with timer("quality"):
        q = judge_extraction(frames, meta, ex, rc, conditioning)
    return ex, q


def judge_extraction(
    frames: np.ndarray, meta: dict, ex: Extraction, rc: RunConfig, conditioning: np.ndarray | None = None
) -> QualityReport:
    """The quality checks of an extraction already made (judge's second half; the door benchmark caches
    extractions and judges them again as the checks change)."""
    solved = ex.kin.positions_px if ex.kin is not None else None
    return assess(frames, meta, ex.detection, ex.tracks, rc.quality, conditioning=conditioning, positions=solved)


def _gate(rc: RunConfig, scored: list[tuple], candidates: list[dict]) -> tuple:
    """The best passing candidate; the errors that stop a run whose candidates all fail (the scores go
    into report.json, the candidates stay) or whose frame 0 shows too few joints."""
    if rc.candidate >= 0:  # the user named the candidate to export, whatever its scores
        log.info("candidate=%d: exporting it as asked (scores in report.json)", rc.candidate)
        return scored[rc.candidate]
    passing = [c for c in scored if c[0].ok]
    # the gate is for generated and user videos; a reference video (the ground truth) is scored, not refused
    if not passing and rc.quality_gate and rc.video.backend != "reference":
        if rc.video.backend == "file":
            q = scored[0][0]
            err = AnimaSparkError(
                rc.video.path,
                "quality",
                f"the video fails the quality checks (score {q.total:.2f}, "
                f"fails {', '.join(q.failures())}; scores in report.json); quality_gate=false "
                "uses it anyway",
            )
        else:
            lines = "; ".join(
                f"seed {sd}: score {q.total:.2f}, fails {', '.join(q.failures())}" for q, _, _, sd in scored
            )
            err = AnimaSparkError(
                "video",
                "candidates",
                f"no candidate passed the quality checks ({lines}); every candidate is kept in candidates/: "
                "quality_gate=false exports the best of them, candidate=K candidate K, without generating "
                "again; or try a larger num_candidates or another seed",
            )
        err.keep = ("report.json", "candidates")  # the scores (and the candidates) stay for the user to look at
        err.report = {"candidates": candidates}
        raise err
    best = max(passing or scored, key=lambda c: c[0].total)
    q = best[0]
    if rc.quality_gate and not q.passed.get("frame0_found", True):
        # joints not found in frame 0 have no motion to export, whatever the backend (reference included)
        shown = q.scores["frame0_found"]  # the share the check judged (quality.verdict: early_found)
        err = AnimaSparkError(
            "video",
            "frame 0",
            f"found {shown:.0%} of the joints the conditioning image shows (in frame 0 or tracked in frames 1-2), "
            f"expected at least {rc.quality.min_frame0_found:.0%} (quality.min_frame0_found); "
            "nothing exported; quality_gate=false goes on anyway",
        )
        err.keep = ("report.json",)
        err.report = {"candidates": candidates}
        raise err
    return best


def _store_video(run: Run, chosen: Chosen) -> Chosen:
    """video.mp4, and .cache/video.npz that a rerun reads back (read_video_stage)."""
    video = chosen.video
    extra = {"seed": chosen.seed}
    if chosen.candidates is not None:
        extra.update(candidates=chosen.candidates, chosen_candidate=chosen.chosen)
    write_npz(
        run.run_dir / ".cache" / "video.npz",
        frames=video.frames,
        fps=video.fps,
        backend=video.backend,
        info=json.dumps(jsonable(video.info)),
        extra=json.dumps(extra),
    )
    write_video(run.run_dir / "video.mp4", video.frames, video.fps, crf=getattr(run.rc.video, "crf", 18))
    return chosen


def read_video_stage(run: Run) -> Chosen:
    with np.load(run.run_dir / ".cache" / "video.npz", allow_pickle=False) as z:
        video = VideoResult(z["frames"], float(z["fps"]), str(z["backend"]), json.loads(str(z["info"])))
        extra = json.loads(str(z["extra"]))
    if video.frames.ndim != 4 or video.frames.dtype != np.uint8:
        raise ValueError("video.npz: expected frames T H W 3 uint8")
    return Chosen(video, extra["seed"], extra.get("candidates"), extra.get("chosen_candidate"))


def video_report(chosen: Chosen) -> dict:
    video = chosen.video
    out: dict[str, Any] = {}
    if chosen.candidates is not None:
        out.update(candidates=chosen.candidates, chosen_candidate=chosen.chosen)
    out["video"] = {
        "backend": video.backend,
        "frames": int(len(video.frames)),
        "fps": video.fps,
        "seed": chosen.seed,
        **{k: v for k, v in video.info.items() if k != "times_s"},
    }
    if video.backend == "synthetic":
        log.info("video: made by the synthetic generator (no video model): %s", video.info.get("motion"))
    return out


# ---------------------------------------------------------------------------------------------- 3 track
@dataclass
class Extraction:
    """Everything after the video: frame-0 detection, tracks, 2D kinematics and the lift."""

    detection: Any
    tracks: Any
    kin: Any
    lift: Any
    parents: np.ndarray
    report: dict


def extract_motion(
    frames: np.ndarray,
    meta: dict,
    rig: Rig,
    base_local: np.ndarray,
    camera: Camera,
    rc: RunConfig,
    timer: Timer | None = None,
    stop: int = len(STAGES) - 1,
    tracks: Tracks | None = None,
    detection: Detection | None = None,
) -> Extraction:
    """Frames (T H W 3) + render.json's frame-0 metadata -> detection, tracks, kinematics, lift.

    The one code path the CLI and the round-trip evaluation share. detection / tracks: given ones
    (a run's cache, or a perfect tracker in evaluation) are used instead of detecting / tracking."""
    timer = timer or Timer()
    js = DrawnJoints.of(meta)
    drawn_hidden = np.array([j["hidden_by_joint"] or not j.get("in_frame", True) for j in meta["joints"]], bool)
    det = detection if detection is not None else _detect(frames[0], js, timer, drawn_hidden)
    if tracks is None:
        with timer("track"):
            # joints covered by nearer disks in frame 0 start hidden at their render.json position
            queries = np.where(det.found[:, None], det.positions, js.pixels)
            tracks = run_tracker(
                frames,
                js.colors,
                queries,
                js.radius_px,
                rc.tracker,
                progress=rc.progress,
                seen0=det.found,
                parents=js.parents,
            )
    report: dict[str, Any] = {"track": track_summary(det, tracks, js, drawn_hidden)}
    kin = res = None
    if stop >= STAGES.index("kinematics"):
        with timer("kinematics"):
            kin = solve_kinematics(
                tracks.tracks,
                tracks.visibility,
                js.pixels,
                js.parents,
                rc.kinematics,
                tracks.confidence,
                tracks.estimated,
                js.radius_px,
                bone_length_px(rig, base_local, camera, js.rig_joints, js.parents),
            )
        filled = {js.names[j]: int(kin.filled[:, j].sum()) for j in range(len(js.names)) if kin.filled[:, j].any()}
        held = {js.names[j]: h for j, h in kin.info.pop("held", {}).items()}
        report["kinematics"] = {**kin.info, "filled_frames_per_joint": filled, "held_joints": held}
    if stop >= STAGES.index("lift"):
        with timer("lift"):
            res = _lift(rig, base_local, camera, rc, js, tracks, kin)
        report["lift"] = res.info
        if res.info.get("drift_fallback"):
            log.info(
                "lift: %d bones held planar (length drift of the order of their foreshortening): %s",
                len(res.info["drift_fallback"]),
                ", ".join(res.info["drift_fallback"][:10]),
            )
    return Extraction(det, tracks, kin, res, js.parents, report)


def bone_length_px(rig: Rig, base_local: np.ndarray, camera: Camera, joints: np.ndarray, parents: np.ndarray):
    """(J,) each drawn bone's 3D length in the base pose, in pixels of the orthographic camera (0 at roots):
    the longest its image can be."""
    x0 = rig.joint_positions(rig.world(base_local))[joints]
    return np.where(parents >= 0, np.linalg.norm(x0 - x0[np.maximum(parents, 0)], axis=-1), 0.0) / camera.alpha


def _detect(frame0: np.ndarray, js: DrawnJoints, timer: Timer, drawn_hidden: np.ndarray) -> Detection:
    """Frame 0's disks; drawn_hidden (J,): render.json's disks behind nearer ones or off the frame (their
    absence is the view's, not the video's: they start hidden, as the conditioning image draws them)."""
    with timer("detect"):
        det = detect_joints(frame0, js.colors, js.radius_px, seeds=js.pixels)
    names = lambda idx: ", ".join(js.names[j] for j in idx[:10]) + (f" (+{len(idx) - 10})" if len(idx) > 10 else "")
    covered = [j for j in det.missing if drawn_hidden[j]]
    shown = [j for j in det.missing if not drawn_hidden[j]]
    if covered:
        log.info(
            "frame 0: %d joints start behind nearer disks, as the image draws them: %s", len(covered), names(covered)
        )
    if shown:
        log.info("frame 0: %d joints the image shows were not found in the video: %s", len(shown), names(shown))
    return det


def track_summary(det: Detection, tracks: Tracks, js: DrawnJoints, drawn_hidden: np.ndarray | None = None) -> dict:
    """report.json's `track` section: frame-0 detection (frame0_not_found: joints conditioning.png shows
    that frame 0 does not), visibility, joints never seen."""
    vis_share = tracks.visibility.mean(0)
    err = np.linalg.norm(det.positions - js.pixels, axis=1)
    err = err[np.isfinite(err)]  # joints not found in frame 0 have no position
    hidden = np.zeros(len(js.names), bool) if drawn_hidden is None else drawn_hidden
    return {
        "tracker": tracks.tracker,
        "frame0_found": int(det.found.sum()),
        "frame0_missing": [js.names[j] for j in det.missing],
        "frame0_not_found": [js.names[j] for j in det.missing if not hidden[j]],
        "extra_disks": det.extra_disks,
        "frame0_error_px_median": float(np.median(err)) if err.size else float("nan"),
        "visible_share_mean": float(vis_share.mean()),
        "joints_lost": [js.names[j] for j in np.flatnonzero(vis_share == 0)],
        "joints_mostly_hidden": [js.names[j] for j in np.flatnonzero((vis_share > 0) & (vis_share < 0.5))],
    }


def _lift(rig: Rig, base_local: np.ndarray, camera: Camera, rc: RunConfig, js: DrawnJoints, tracks: Tracks, kin):
    pos = None
    visible, estimated = trusted_tracks(tracks.visibility, tracks.estimated, kin)
    if rc.lift.mode != "planar":  # depth / auto read bone lengths off the measured disks
        pos = measured_positions(tracks.tracks, visible, estimated)
    return lift(
        rig,
        base_local,
        camera,
        js.rig_joints,
        js.parents,
        kin.phi,
        kin.root_px,
        rc.lift,
        kin.bone,
        positions_px=pos,
        valid=visible,
        names=js.names,
        covered=estimated,
        radius_px=js.radius_px,
        exclude_clip=rc.video.clip if rc.video.backend == "reference" else "",
        confidence=tracks.confidence,
    )


@dataclass
class Tracked:
    """Stage 3: the tracks, frame 0's detection and report.json's `track` section."""

    tracks: Tracks
    detection: Detection
    report: dict


def track(run: Run, rendered: Rendered, chosen: Chosen) -> Tracked:
    """Stage 3: frame-0 detection and tracks (.cache/track.npz); the chosen candidate's, when this run
    scored it."""
    ex = chosen.extraction
    if ex is None:
        frames = chosen.video.frames
        base_local, camera = rendered.base_local(run.rig), rendered.camera()
        ex = extract_motion(
            frames, rendered.meta, run.rig, base_local, camera, run.rc, run.timer, STAGES.index("track")
        )
    out = Tracked(ex.tracks, ex.detection, ex.report["track"])
    _save_tracks(run.run_dir / ".cache" / "track.npz", out)
    return out


def _save_tracks(path: Path, tracked: Tracked) -> None:
    tracks, det = tracked.tracks, tracked.detection
    write_npz(
        path,
        tracks=tracks.tracks,
        visibility=tracks.visibility,
        confidence=tracks.confidence,
        estimated=tracks.estimated,
        tracker=tracks.tracker,
        info=json.dumps(jsonable(tracks.info)),
        det_positions=det.positions,
        det_found=det.found,
        det_error=det.color_error,
        det_method=np.array(det.method),
        det_extra=det.extra_disks,
        report=json.dumps(tracked.report),
    )


def read_tracks(run: Run) -> Tracked:
    with np.load(run.run_dir / ".cache" / "track.npz", allow_pickle=False) as z:
        tracks = Tracks(
            z["tracks"], z["visibility"], z["confidence"], str(z["tracker"]), json.loads(str(z["info"])), z["estimated"]
        )
        det = Detection(
            z["det_positions"], z["det_found"], z["det_error"], [str(m) for m in z["det_method"]], int(z["det_extra"])
        )
        rep = json.loads(str(z["report"]))
    return Tracked(tracks, det, rep)


# ---------------------------------------------------------------------------------------------- 4 motion
@dataclass
class Exported:
    """Stage 4: report.json's kinematics, lift and export sections (the files are in the run dir)."""

    report: dict


def motion_outputs(rc: RunConfig) -> list[str]:
    """The files the motion stage writes for this config (run-dir relative)."""
    out = ["motion.npz"]
    if rc.stage == "export":
        out += ["animation.glb"] + (["animation.bvh"] if rc.export.bvh else [])
        out += ["preview.mp4", "contact_sheet.png"] if rc.export.preview else []
        out += ["viewer.html"]
    return out + [".cache/motion_report.json"]


def motion(run: Run, rendered: Rendered, chosen: Chosen, tracked: Tracked) -> Exported:
    """Stage 4: motion.npz with the tracks and, as far as `stage` asks, the 2D kinematics and the lift;
    for stage=export also animation.glb, animation.bvh, the preview and the viewer."""
    ex = chosen.extraction
    if ex is None or ex.tracks is not tracked.tracks or ex.lift is None:
        ex = extract_motion(
            chosen.video.frames,
            rendered.meta,
            run.rig,
            rendered.base_local(run.rig),
            rendered.camera(),
            run.rc,
            run.timer,
            run.stop,
            tracks=tracked.tracks,
            detection=tracked.detection,
        )
    report = {k: ex.report[k] for k in ("kinematics", "lift") if k in ex.report}  # lift: bones held planar and why
    if ex.lift is not None and run.stop == STAGES.index("export"):
        report["export"] = _export(run, rendered, chosen.video, ex)
    report["digests"] = _save_motion(run.run_dir, rendered.meta, tracked.tracks, ex.kin, ex.lift)
    write_json(run.run_dir / ".cache" / "motion_report.json", report)
    return Exported(report)


def _export(run: Run, rendered: Rendered, video: VideoResult, ex: Extraction) -> dict:
    rc, rig, res, run_dir = run.rc, run.rig, ex.lift, run.run_dir
    with run.timer("export_glb"):
        glb = export_glb(
            rig,
            res.local,
            video.fps,
            run_dir / "animation.glb",
            nodes=sorted(set(res.rotated_nodes) | set(res.nodes.tolist())),
            translate_nodes=res.translated_nodes,
            keep_clips=rc.export.keep_clips,
            name=rc.export.name,
        )
    if rc.export.bvh:
        joints = DrawnJoints.of(rendered.meta).rig_joints
        with run.timer("export_bvh"):
            export_bvh(rig, res.local, video.fps, run_dir / "animation.bvh", joints=joints, parents=ex.parents)
    if rc.export.preview:
        with run.timer("preview"):
            seq = rendered.conditioning(run).renderer.render_sequence(
                rig.world(res.local), progress=rc.progress, desc="preview"
            )
            write_preview(run_dir, video.frames, seq.frames, video.fps, getattr(rc.video, "crf", 18), rc.export)
    with run.timer("viewer"):  # viewer.html: the GLB in three.js beside video.mp4 (report/viewer.py)
        viewer = write_viewer(run_dir, video.fps, len(video.frames), rendered.meta["camera"]).name
    return {"glb": glb, "viewer": viewer}


def read_motion(run: Run) -> Exported:
    return Exported(json_object(run.run_dir / ".cache" / "motion_report.json"))


def _save_motion(run_dir: Path, meta: dict, tracks: Tracks, kin, res) -> dict[str, str]:
    """motion.npz; returns the SHA-256 of its tracks, 2D angles and animation (report.json's `digests`: a
    sweep's page flags a swept key under which they do not change)."""
    arrays = {
        "tracks": tracks.tracks.astype(np.float32),
        "visibility": tracks.visibility,
        "confidence": tracks.confidence.astype(np.float32),
        "alpha": np.float64(meta["alpha"]),
        "camera": np.array(json.dumps(meta["camera"])),
        "joint_names": np.array([j["name"] for j in meta["joints"]]),
        "parents": np.array([j["parent"] for j in meta["joints"]]),
        "base_px": np.array([j["pixel"] for j in meta["joints"]]),
    }
    if kin is not None:
        arrays.update(
            phi=kin.phi.astype(np.float32),
            delta=kin.delta.astype(np.float32),
            root_px=kin.root_px.astype(np.float32),
            filled=kin.filled,
        )
        if kin.positions_px is not None:  # the solved 2D skeleton and its distance to each disk
            arrays.update(
                positions_px=kin.positions_px.astype(np.float32), residual_px=kin.residual_px.astype(np.float32)
            )
    if res is not None:
        arrays.update(M=res.M.astype(np.float32), joint_nodes=res.nodes)
    write_npz(run_dir / "motion.npz", **arrays)
    named = {"tracks": "tracks", "kinematics": "phi", "animation": "M"}
    return {
        k: hashlib.sha256(np.ascontiguousarray(arrays[a]).tobytes()).hexdigest()
        for k, a in named.items()
        if a in arrays
    }

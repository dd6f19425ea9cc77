"""The wide round-trip benchmark (scripts/roundtrip.py is its command line): render an asset's own
clip as a reference video from its natural view, degrade it, extract the animation with the real
pipeline code (detect, track, 2D kinematics, lift) and score it against the clip.

Shape legend (T frames, J drawn joints)
    frames      T H W 3   uint8 RGB reference video (cached on disk, see `reference_case`)
    joints_px   T J 2     the renderer's projected joints (x right, y down): ground truth for the `gt`
                          tracker and the tracking error only, never given to the pipeline's tracker
    gt          T J 3     world joint positions of the clip, sampled from the clip's first key

Time convention: frame k shows the clip at clip.start + k / fps (video.clip_times), as the
reference renderer does; the ground truth is sampled at the same times (re-indexed by `src` when a
degradation duplicates or drops frames).

Rows are plain dicts (one per case x rung x tracker); scoring functions live in
animaspark/evaluation/evaluate.py. `run_case(..., hooks=[f])` lets a caller add columns: each hook is called as
f(ctx, extraction, row) after the row is scored and returns a dict merged into the row (e.g. a depth
oracle for the lift).
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..assets.load import load_rig
from ..assets.rig import subset_parents
from ..config import CameraConfig, ExportConfig, ModelConfig, RenderConfig
from ..io import file_sha256, write_npz
from ..motion.kinematics import KinematicsConfig
from ..motion.lift import LiftConfig
from ..motion.track import TrackerConfig, Tracks
from ..paths import REPO_ROOT, shared_assets_dir
from ..render.camera import Camera
from ..render.conditioning import VISIBLE_FRACTION
from ..render.views import select_view
from ..stages import RunConfig, extract_motion, prepare_conditioning
from ..video.backends import VideoConfig, clip_times, render_reference
from . import degrade
from .evaluate import score_joints, score_round_trip

# Clips with motion: locomotion, flight, swimming, jumps, attacks, dances (idles, deaths, hit
# reactions, eating and poses are left out: little or no motion to recover).
MOTION_WORDS = (
    "walk",
    "run",
    "gallop",
    "trot",
    "jump",
    "fly",
    "flying",
    "flap",
    "glide",
    "swim",
    "attack",
    "kick",
    "headbutt",
    "punch",
    "dance",
    "hello",
    "wave",
    "slash",
    "animation_0",
    "anim_0",
)
SKIP_WORDS = ("idle", "death", "hitreact", "hitrecieve", "eating", "rest pose", "toidle")

# The category of each asset (views.select_view decides the view from it and the clip's verb).
CATEGORIES = {
    "bird_mesh2motion": "bird", "cactus_meshopt": "plant", "cesium_man": "human", "fish_quaternius": "fish",
    "fox_quaternius": "fox", "husky_draco": "dog", "rigged_simple": "simple", "snake_quaternius": "snake",
    "spider_quaternius": "spider", "alpaca_quaternius": "alpaca", "apatosaurus_quaternius": "dinosaur",
    "bull_quaternius": "bull", "cow_quaternius": "cow", "donkey_quaternius": "donkey", "leela_quaternius": "robot",
    "parasaurolophus_quaternius": "dinosaur", "rat_quaternius": "rat", "shark_quaternius": "shark",
    "shibainu_quaternius": "dog", "stegosaurus_quaternius": "dinosaur", "triceratops_quaternius": "dinosaur",
    "wasp_quaternius": "insect", "whale_quaternius": "whale",
}  # fmt: skip
# Clip words whose natural prompt verb differs (a snake's "walk" slithers; "hello" waves).
VERBS = {
    ("snake", "walk"): "slithering",
    ("spider", "walk"): "crawling top",
    ("robot", "hello"): "waving",
    ("plant", "wave"): "waving",
}
# Views the clip name cannot tell (a spider's legs spread in the ground plane).
# Leela's SwordSlash swings diagonally, more forward than sideways (joint variance forward 1.16, left 0.79,
# up 1.07): the side view holds more of it than the slash's usual coronal plane.
VIEW_OVERRIDES = {("spider", "walk"): "top", ("spider", "jump"): "side", ("robot", "slash"): "side"}

RUNGS = ["none", "h264:30+blur:1", "h264:36+blur:2+color:10"]
DIAGNOSTIC = ["noise:6", "dup:2", "drop:2", "cover:10"]


@dataclass
class Case:
    asset: Path
    clip: str  # the clip's full name
    view: str
    rule: str = ""
    natural: bool = True  # the clip's natural view (natural_view); False: another cardinal view (expand_views)

    @property
    def name(self) -> str:
        return f"{self.asset.stem}:{self.clip.split('|')[-1]}:{self.view}"


def natural_view(asset_stem: str, clip_name: str) -> tuple[str, str]:
    """(view, rule) for a clip: views.select_view on a prompt made of the asset's category and the
    clip's words (VERBS / VIEW_OVERRIDES for the few the words mislead)."""
    cat = CATEGORIES.get(asset_stem, "unknown")
    words = re.sub(r"[_|]+", " ", clip_name.split("|")[-1]).lower()
    words = re.sub(r"^(apatosaurus|stegosaurus|triceratops|parasaurolophus|rat|snake|spider|wasp) ", "", words)
    for (c, w), v in VIEW_OVERRIDES.items():
        if c == cat and w in words:
            return v, f"override for {c} {w}"
    for (c, w), verb in VERBS.items():
        if c == cat and w in words:
            words = verb
    ch = select_view(f"a {cat} {words}", cat)
    return ch.view, ch.rule


def has_motion_name(name: str) -> bool:
    n = name.split("|")[-1].lower()
    return any(w in n for w in MOTION_WORDS) and not any(w in n.replace("_", "") or w in n for w in SKIP_WORDS)


def add_case_arguments(ap: argparse.ArgumentParser) -> None:
    """The clip selection the benchmarks' command lines share (--dirs, --assets, --clips, --per-rig), as
    discover_cases reads it."""
    root = shared_assets_dir()
    ap.add_argument("--dirs", default=f"{root},{root / 'wide'}", help="comma-separated asset folders")
    ap.add_argument("--assets", default="", help="comma-separated substrings of asset names to keep")
    ap.add_argument("--clips", default="", help="comma-separated substrings of clip names to keep")
    ap.add_argument("--per-rig", type=int, default=0, help="at most this many clips per rig (0: all)")


def discover_cases(
    dirs: list[Path], assets: str = "", clips: str = "", per_rig: int = 0
) -> tuple[list[Case], list[str]]:
    """Every clip with motion of every .glb in `dirs`. assets / clips: comma-separated substrings to keep
    (empty: all). per_rig > 0 keeps that many clips per rig (in file order). Returns (cases, notes on
    files that could not be loaded)."""
    keep_a = [a for a in assets.split(",") if a]
    keep_c = [c.lower() for c in clips.split(",") if c]
    cases, notes = [], []
    for d in dirs:
        for p in sorted(Path(d).glob("*.glb")):
            if keep_a and not any(a in p.stem for a in keep_a):
                continue
            try:
                rig = load_rig(p)
            except Exception as e:  # a file the loader refuses is reported, not benchmarked
                notes.append(f"{p.name}: not loaded ({str(e).splitlines()[0][:160]})")
                continue
            n = 0
            for c in rig.clips:
                if not has_motion_name(c.name) or c.duration <= 0:
                    continue
                if keep_c and not any(k in c.name.lower() for k in keep_c):
                    continue
                view, rule = natural_view(p.stem, c.name)
                cases.append(Case(p, c.name, view, rule))
                n += 1
                if per_rig and n >= per_rig:
                    break
    return cases, notes


def render_code_hash() -> str:
    """The render code's content: a cached reference video is stale when it changes."""
    h = hashlib.sha1()
    for f in ("layers.py", "conditioning.py", "camera.py", "colors.py"):
        p = Path(__file__).parents[1] / "render" / f
        if p.exists():
            h.update(p.read_bytes())
    for fn in (clip_times, render_reference):
        h.update(inspect.getsource(fn).encode())
    return h.hexdigest()[:12]


def run_config(case: Case, video=None, tracker=None, kinematics=None, lift=None):
    """The pipeline's RunConfig for a case (defaults elsewhere; the gate off: every case is scored)."""
    return RunConfig(
        model=ModelConfig(name=case.asset.stem, path=str(case.asset)),
        camera=CameraConfig(view=case.view),
        render=RenderConfig(),
        video=video or VideoConfig(),
        tracker=tracker or TrackerConfig(),
        kinematics=kinematics or KinematicsConfig(),
        lift=lift or LiftConfig(),
        export=ExportConfig(),
        progress=False,
        quality_gate=False,
    )


@dataclass
class Reference:
    """A rendered reference clip and what evaluation needs (see the module legend)."""

    frames: np.ndarray
    joints_px: np.ndarray
    visible: np.ndarray
    meta: dict
    fps: float


def case_ident(case: Case) -> list:
    """What a cached render or row of the case depends on: the model file's content (not its path or
    mtime: a fresh copy of ../shared keeps its caches), the clip and the view."""
    return [file_sha256(case.asset), case.clip, case.view]


def reference_case(case: Case, frames: int, fps: float, cache: Path | None) -> Reference:
    """Render (or load from `cache`) the case's reference video with the pipeline's own conditioning."""
    ident = [*case_ident(case), frames, fps]
    key = hashlib.sha1(json.dumps([*ident, render_code_hash()]).encode()).hexdigest()[:16]
    path = cache / f"{case.asset.stem}_{re.sub(r'[^A-Za-z0-9]+', '_', case.clip)}_{key}.npz" if cache else None
    if path is not None and path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                return Reference(z["frames"], z["joints_px"], z["visible"], json.loads(str(z["meta"])), float(z["fps"]))
        except Exception:
            pass  # a broken cache file is rendered again
    rig = load_rig(case.asset)
    rc = run_config(case, VideoConfig(backend="reference", clip=case.clip, num_frames=frames, fps=fps))
    cond, meta = prepare_conditioning(rc, rig)
    try:
        video = render_reference(rig, cond.renderer, rc.video, progress=False)
    finally:
        cond.renderer.close()
    seq = video.sequence
    meta = json.loads(json.dumps(meta, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
    ref = Reference(video.frames, seq.joints_px, seq.visible, meta, float(fps))
    if path is not None:
        write_npz(
            path,
            frames=ref.frames,
            joints_px=ref.joints_px,
            visible=ref.visible,
            meta=json.dumps(ref.meta),
            fps=ref.fps,
        )
    return ref


@dataclass
class CaseContext:
    """What hooks see: the case, its rig, reference, rung, the ground truth (T' J 3) and the camera."""

    case: Case
    rig: Any
    ref: Reference
    rung: str
    src: np.ndarray
    gt: np.ndarray
    camera: Any
    diag: float
    joints: np.ndarray
    parents: np.ndarray
    extra: dict = field(default_factory=dict)


def covered_joint(ref: Reference) -> int:
    """The joint `cover:K` hides: the drawn joint seen in every frame that moves most in the image."""
    seen = (ref.visible >= 0.5).all(axis=0)
    motion = np.nan_to_num(np.linalg.norm(ref.joints_px.std(axis=0), axis=-1))
    return int(np.argmax(np.where(seen, motion, -1.0)))


def run_case(
    case: Case,
    rungs: list[str],
    trackers: list[str],
    frames: int = 49,
    fps: float = 16.0,
    solver: str = "",
    sigma: float | None = None,
    cache: Path | None = None,
    hooks: list[Callable[[CaseContext, Any, dict], dict]] | None = None,
    lift=None,
) -> list[dict]:
    """Rows (dicts) for one case: each rung x tracker ('color', 'lk', 'gt': the projected joints, all
    visible: separates tracking from the 2D solve and the lift). lift: the LiftConfig (default planar);
    every row carries both ceilings, the planar oracle (`oracle`) and the depth oracle (`oracle_depth`)."""
    ref = reference_case(case, frames, fps, cache)
    cs = case_setup(case, ref, fps)
    kin_kw: dict = {}
    if solver:
        kin_kw["solver"] = solver
    if sigma is not None:
        kin_kw["sigma"] = sigma
    radius = float(ref.meta["style"]["joint_radius_px"])
    jc = covered_joint(ref)
    rows = []
    for rung in rungs:
        fr, src = degrade.apply_indexed(ref.frames, rung, fps, centres=ref.joints_px[:, jc], radius=radius)
        jpx, vis_f = ref.joints_px[src], ref.visible[src]
        gt_vis = _in_view(jpx, vis_f, cs.camera)
        ctx = CaseContext(case, cs.rig, ref, rung, src, cs.gt_all[src], cs.camera, cs.diag, cs.joints, cs.parents)
        for tr in trackers:
            rc = run_config(
                case,
                video=VideoConfig(backend="reference", clip=case.clip),  # what the lift must not read
                tracker=TrackerConfig(name="color" if tr == "gt" else tr),
                kinematics=KinematicsConfig(**kin_kw),
                lift=lift,
            )
            t0 = time.perf_counter()
            ex = _extract(fr, cs, ref.meta, rc, tr, jpx, vis_f)
            dt = time.perf_counter() - t0
            row = _row(ctx, cs, ex, rc, tr, solver, jpx, gt_vis, len(fr), dt)
            for h in hooks or []:
                row.update(h(ctx, ex, row))
            rows.append(row)
    return rows


@dataclass
class CaseSetup:
    """What every row of a case shares: the rig and its clip, the reference's camera and base pose, the drawn
    joints (J, rig indices) and their parents, the ground truth at the reference's frames (T J 3), the rest
    skeleton's bbox diagonal, and the joints scored (evaluate.score_joints)."""

    rig: Any
    clip: Any
    camera: Camera
    base_local: np.ndarray
    joints: np.ndarray
    parents: np.ndarray
    gt_all: np.ndarray
    diag: float
    scored: np.ndarray


def case_setup(case: Case, ref: Reference, fps: float) -> CaseSetup:
    rig = load_rig(case.asset)
    clip = rig.find_clip(case.clip)
    meta = ref.meta
    camera = Camera.from_dict(meta["camera"])
    base_local = rig.base_local(meta["model"]["base_pose"])
    joints = np.array([j["rig_joint"] for j in meta["joints"]], dtype=np.int64)
    parents = np.array([j["parent"] for j in meta["joints"]], dtype=np.int64)
    T = len(ref.frames)
    gt_all = clip_positions(rig, clip, joints, T, fps)
    rest = rig.joint_positions(rig.world(rig.rest_local))[joints]
    diag = float(np.linalg.norm(np.ptp(rest, axis=0)))
    scored = score_joints(rig, joints)
    return CaseSetup(rig, clip, camera, base_local, joints, parents, gt_all, diag, scored)


def clip_positions(rig, clip, joints: np.ndarray, frames: int, fps: float) -> np.ndarray:
    """(T J 3) world positions of `joints` (rig indices) over a clip from its first key, as rendered."""
    times = clip_times(clip.duration, clip.start, frames, fps, True)
    return rig.joint_positions(rig.world(rig.clip_local(clip, times)))[:, joints]


def round_trip_scores(cs: CaseSetup, ex, gt: np.ndarray) -> dict:
    """evaluate.score_round_trip of an extraction's lift against the ground truth `gt` (T' J 3: cs.gt_all
    re-indexed by the frames the video shows) on the scored joints: recovery3d, oracle_recovery3d, ..."""
    rec = cs.rig.joint_positions(cs.rig.world(ex.lift.local))[:, cs.joints]
    sc = cs.scored
    return score_round_trip(rec[:, sc], gt[:, sc], subset_parents(cs.parents, sc), cs.camera, cs.diag).as_dict()


def _in_view(jpx: np.ndarray, vis_f: np.ndarray, camera: Camera) -> np.ndarray:
    """T J bool: the joint's disk shows (VISIBLE_FRACTION) and its centre is inside the frame."""
    W, H = camera.width, camera.height
    gt_vis = (vis_f >= VISIBLE_FRACTION) & (jpx[..., 0] >= 0) & (jpx[..., 0] < W) & (jpx[..., 1] >= 0)
    gt_vis &= jpx[..., 1] < H
    return gt_vis


def _extract(fr, cs: CaseSetup, meta: dict, rc, tracker: str, jpx: np.ndarray, vis_f: np.ndarray):
    """The pipeline's extraction of the degraded frames; the `gt` tracker hands it the projected joints."""
    if tracker == "gt":  # a perfect tracker: the projected joints, all visible
        all_vis = np.ones(vis_f.shape, bool)
        return extract_motion(
            fr, meta, cs.rig, cs.base_local, cs.camera, rc, tracks=Tracks(jpx, all_vis, all_vis.astype(float), "gt")
        )
    return extract_motion(fr, meta, cs.rig, cs.base_local, cs.camera, rc)


def _row(
    ctx: CaseContext,
    cs: CaseSetup,
    ex,
    rc,
    tracker: str,
    solver: str,
    jpx: np.ndarray,
    gt_vis: np.ndarray,
    n_frames: int,
    seconds: float,
) -> dict:
    """One row: the 3D and 2D scores of the extraction against the ground truth, and the tracking error where
    the joints are in view."""
    case, meta, clip, joints = ctx.case, ctx.ref.meta, cs.clip, cs.joints
    d = round_trip_scores(cs, ex, ctx.gt)
    err_px = np.linalg.norm(ex.tracks.tracks - jpx, axis=-1)
    used = gt_vis & ex.tracks.visibility
    e = err_px[used]
    shown = np.array([not j["hidden_by_joint"] and j["in_frame"] for j in meta["joints"]])
    found0 = float(ex.detection.found[shown].mean()) if shown.any() else 0.0
    ratio = d["recovery3d"] / d["oracle_recovery3d"] if d["oracle_recovery3d"] > 1e-9 else float("nan")
    return {
        "case": case.name,
        "asset": case.asset.stem,
        "clip": clip.short_name,
        "view": case.view,
        "natural": bool(case.natural),
        "rung": ctx.rung,
        "tracker": tracker,
        "solver": solver or "default",
        "status": "ok",
        "recovery": d["recovery3d"],
        "oracle": d["oracle_recovery3d"],
        "ratio": ratio,
        "gap": d["gap3d"],
        "oracle_depth": d["depth_oracle_recovery3d"],
        "lift": rc.lift.mode,
        "recovery2d": d["recovery2d"],
        "oracle2d": d["oracle_recovery2d"],
        "gap2d": d["gap2d"],
        "frame0_found": found0 if tracker != "gt" else 1.0,
        "track_median_px": float(np.median(e)) if len(e) else float("nan"),
        "track_p95_px": float(np.percentile(e, 95)) if len(e) else float("nan"),
        "track_recall": float(used.sum() / max(gt_vis.sum(), 1)),
        "extract_s": seconds,
        "joints": int(len(joints)),
        "scored": int(cs.scored.sum()),
        "frames": int(n_frames),
        "clip_start_s": float(clip.start),
    }


# ------------------------------------------------------------------------------------------ tables
def mean_of(rows: list[dict], k: str) -> float:
    """The mean of column k over the rows where it is finite (NaN where none is)."""
    v = np.array([r[k] for r in rows], dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else float("nan")


def case_table(rows: list[dict]) -> str:
    lines = [
        "| case | rung | tracker | recovery | oracle | depth oracle | ratio | gap | rec 2D | oracle 2D | "
        "frame-0 found | track med px | track p95 px | recall | extract s |",
        "|" + "---|" * 15,
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['rung']} | {r['tracker']} | {r['recovery']:.3f} | {r['oracle']:.3f} | "
            f"{r.get('oracle_depth', float('nan')):.3f} | {r['ratio']:.2f} | {r['gap']:+.3f} | {r['recovery2d']:.3f} | {r['oracle2d']:.3f} | "
            f"{r['frame0_found']:.2f} | {r['track_median_px']:.2f} | {r['track_p95_px']:.2f} | "
            f"{r['track_recall']:.2f} | {r['extract_s']:.2f} |"
        )
    return "\n".join(lines)


MIN_ORACLE = 0.1  # clips whose clean planar oracle recovers less than this are not scored (see scored_rows)


def scored_rows(rows: list[dict]) -> tuple[list[dict], list[str]]:
    """The rows of clips a view-axis lift can recover at all (clean planar oracle >= MIN_ORACLE: the
    clip's motion is mostly along the view axis or too small), and the names of those left out."""
    oracle = {r["case"]: r["oracle"] for r in rows if r["rung"] == "none"}
    out = sorted(c for c, o in oracle.items() if not o >= MIN_ORACLE)
    return [r for r in rows if r["case"] not in out], out


def summary_table(rows: list[dict]) -> str:
    """Per rung x tracker: mean recovery, mean planar oracle, their ratio, mean / median / worst gap,
    the worst clip's ratio to its clean oracle, clips worse than standing still, frame-0 misses
    (over scored_rows)."""
    rows, _ = scored_rows(rows)
    clean_oracle = {r["case"]: r["oracle"] for r in rows if r["rung"] == "none"}
    lines = [
        "| rung | tracker | clips | mean recovery | mean oracle | ratio | mean gap | median gap | worst gap | "
        "worst clip (ratio) | clips < 0.70x | clips < 0 | frame-0 found < 0.9 |",
        "|" + "---|" * 13,
    ]
    keys = []
    for r in rows:
        if (r["rung"], r["tracker"]) not in keys:
            keys.append((r["rung"], r["tracker"]))
    for rung, tr in keys:
        sel = [r for r in rows if r["rung"] == rung and r["tracker"] == tr]
        rec, orc = mean_of(sel, "recovery"), mean_of(sel, "oracle")
        gaps = np.array([r["gap"] for r in sel])
        per = [(r["recovery"] / max(clean_oracle.get(r["case"], r["oracle"]), 1e-9), r["case"]) for r in sel]
        worst = min(per)
        lines.append(
            f"| {rung} | {tr} | {len(sel)} | {rec:.3f} | {orc:.3f} | {rec / orc:.3f} | {np.nanmean(gaps):+.3f} | "
            f"{np.nanmedian(gaps):+.3f} | {np.nanmax(gaps):+.3f} | {worst[1]} ({worst[0]:.2f}) | "
            f"{sum(p < 0.7 for p, _ in per)} | {sum(r['recovery'] < 0 for r in sel)} | "
            f"{sum(r['frame0_found'] < 0.9 for r in sel)} |"
        )
    return "\n".join(lines)


def pivot_table(rows: list[dict], tracker: str = "color") -> str:
    """One line per case: recovery / clean oracle at each rung for one tracker."""
    rungs = list(dict.fromkeys(r["rung"] for r in rows))
    cases = list(dict.fromkeys(r["case"] for r in rows))
    by = {(r["case"], r["rung"], r["tracker"]): r for r in rows}
    lines = ["| case | oracle | " + " | ".join(rungs) + " |", "|" + "---|" * (2 + len(rungs))]
    for c in cases:
        o = next((by[(c, "none", t)]["oracle"] for t in (tracker, "gt") if (c, "none", t) in by), float("nan"))
        cells = []
        for rg in rungs:
            r = by.get((c, rg, tracker))
            cells.append("" if r is None else f"{r['recovery']:.3f}")
        lines.append(f"| {c} | {o:.3f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def default_cache() -> Path:
    return REPO_ROOT / ".cache" / "roundtrip"

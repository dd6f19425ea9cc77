"""The quality checks (paper §3.2's failure modes): one set that ranks a run's candidates, gates what it
exports, filters curation's teacher clips and scores training's validation videos.

    frame0_found    joints blurred or vanishing: share of the joints conditioning.png shows found in frame 0 (or
                    tracked in frames 1-2: early_found)
    visible         joints blurred or vanishing: mean share of frames those joints are tracked (or covered)
    lost_joint      joints blurred or vanishing: longest run of frames a frame-0 joint is lost and no disk is drawn
                    where it is solved (erased or smeared), share of the clip
    extra_disks     hallucinated joints: disks of joint colours matching no joint, beyond frame 0's
    in_silhouette   skeleton and mesh out of step: share of tracked joints with the mesh around them
    bone_stability  skeleton and mesh out of step: 1 - median relative spread of bone lengths in the image
    in_step         skeleton and mesh out of step: how much better the mesh's optical flow around the joints
                    follows the joints' motion some frames earlier or later than at the same frame (sync.py)
    plane           motion out of the view's plane: 90th percentile of |bone length / frame-0 length - 1|
    motion          a still video: mean per-joint motion in the image (std over time, pixels)
    frame0_match    frame 0 against the conditioning image (PSNR over the model's pixels, dB)

Shape legend (T frames, J drawn joints): frames T H W 3 uint8, tracks T J 2 pixels, visibility T J.
Every check gives a value, a score in [0, 1], a pass against its threshold (QualityConfig) and, when it
fails, a one-line reason naming the measured value and the threshold.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..motion.detect import calibrate_colors, color_tolerance, hough_circles
from ..video.backends import psnr
from .sync import ring_mask, skeleton_mask, skeleton_mesh_sync
from .verdict import QualityConfig, QualityReport, judge_values

MIN_DISK_CHROMA = 90 / 255  # a joint disk's colour is saturated (max - min channel), the mesh's is not
MESH_RING = (1.6, 4.5)  # the annulus around a joint where in_silhouette looks for its mesh, in disk radii
MIN_MESH_FRAME0 = 0.2  # a joint is judged when the mesh fills this share of its annulus in frame 0
MIN_MESH_SEEN = 0.05  # ... and is outside the mesh in a frame where it fills less


@dataclass
class _Drawn:
    """render.json's drawn joints as the checks read them."""

    colors: np.ndarray  # J 3
    base: np.ndarray  # J 2
    parents: np.ndarray  # J
    radius: float
    background: np.ndarray  # 3, 0..1
    shown: np.ndarray  # J: conditioning.png shows the disk (not covered, inside the frame)
    view: str

    @classmethod
    def of(cls, meta: dict) -> _Drawn:
        joints = meta["joints"]
        return cls(
            np.array([j["color"] for j in joints]),
            np.array([j["pixel"] for j in joints]),
            np.array([j["parent"] for j in joints]),
            float(meta["style"]["joint_radius_px"]),
            np.asarray(meta["style"].get("background", [1.0, 1.0, 1.0])),
            np.array([not j["hidden_by_joint"] and j.get("in_frame", True) for j in joints]),
            str(meta.get("view", {}).get("requested", "")),
        )


def assess(
    frames: np.ndarray,
    meta: dict,
    detection,
    tracks,
    cfg: QualityConfig | None = None,
    sample_frames: int = 8,
    conditioning: np.ndarray | None = None,
    positions: np.ndarray | None = None,
) -> QualityReport:
    """Score a video given its frame-0 detection and tracks (stages.extract_motion's outputs).
    conditioning: the conditioning image (frame0_match is checked only where it is given); positions:
    the solved 2D skeleton (T J 2, kin.positions_px), where an unseen joint is looked for behind the
    disks seen that frame (the tracks' last positions where it is not given)."""
    cfg = cfg or QualityConfig()
    d = _Drawn.of(meta)
    solved = tracks.tracks if positions is None else positions
    lost = _lost(tracks, solved, d.radius)
    values = {
        "frame0_found": float(detection.found[d.shown].mean()) if d.shown.any() else 0.0,
        # what the frame0_found check judges: found in frame 0, or tracked in frames 1-2 (harsh colour drift can
        # hide a disk from frame 0's detection that the tracker finds a frame later)
        "early_found": float((detection.found | tracks.visibility[1:3].any(0))[d.shown].mean())
        if d.shown.any()
        else 0.0,
        "visible": _visible(~lost, d.shown),
        "lost_run": _lost_run(_vanished(frames, lost, solved, d.radius), d.shown & detection.found),
        "bone_spread": _bone_spread(tracks, d.base, d.parents),
        "in_silhouette": _in_silhouette(frames, tracks, d),
        "extra_disks": _extra_disks(frames, tracks, solved, d, sample_frames),
        "motion_px": _motion_px(tracks),
        "foreshortening": foreshortening(tracks, meta),
    }
    # the skeleton layer as the video shows it: the tracked disks, the solved skeleton where none is seen
    layer = np.where(tracks.visibility[..., None], tracks.tracks, solved)
    sync = skeleton_mesh_sync(frames, layer, d.parents, d.radius)
    values.update(
        sync_lead=sync.lead, sync_lag=float(sync.best_lag), sync_corr=sync.at_zero, sync_steps=float(len(frames) - 1)
    )
    if conditioning is not None:
        values["frame0_psnr"] = psnr(frames[0], conditioning, d.background)
    return judge_values(values, cfg, d.view)


def _visible(seen: np.ndarray, shown: np.ndarray) -> float:
    """Mean share of frames a joint conditioning.png shows is seen (tracked, or behind a nearer disk)."""
    return float(seen[:, shown].mean()) if shown.any() and seen.size else 0.0


def _lost(tracks, solved: np.ndarray, radius: float) -> np.ndarray:
    """T J bool: a joint not seen, and not behind another disk seen that frame (its solved position within
    two radii of one: the disks overlap). A joint a nearer disk covers is drawn as the render draws it;
    one erased or blurred away is lost."""
    vis = tracks.visibility
    gap = np.linalg.norm(solved[:, :, None] - tracks.tracks[:, None], axis=-1)  # T J J: joint j to disk k
    gap[:, np.arange(vis.shape[1]), np.arange(vis.shape[1])] = np.inf
    covered = (np.where(vis[:, None, :], gap, np.inf) < 2.0 * radius).any(-1)
    return ~vis & ~covered


def _vanished(frames: np.ndarray, lost: np.ndarray, solved: np.ndarray, radius: float) -> np.ndarray:
    """T J bool: the lost joints whose place shows no disk (mean max - min channel within 0.7 radius of the
    solved position below MIN_DISK_CHROMA): the disk erased or smeared into the mesh. A lost joint whose disk
    is still drawn there (blurred or faded past the tracker's colours) is the tracker's loss, not the video's."""
    gone = lost.copy()
    r = max(1, int(0.7 * radius))
    dy, dx = np.nonzero(ring_mask(r, 0.0, 0.7 * radius))
    dy, dx = dy - r, dx - r
    H, W = frames.shape[1:3]
    scale = 255.0 if frames.dtype == np.uint8 else 1.0
    for t, j in zip(*np.nonzero(lost)):
        x, y = solved[t, j]
        if not (np.isfinite(x) and np.isfinite(y)):
            continue  # nowhere to look: lost
        cy, cx = int(round(float(y))), int(round(float(x)))
        px = frames[t, np.clip(cy + dy, 0, H - 1), np.clip(cx + dx, 0, W - 1)].astype(np.float32)
        gone[t, j] = (px.max(-1) - px.min(-1)).mean() / scale < MIN_DISK_CHROMA
    return gone


def _lost_run(lost: np.ndarray, joints: np.ndarray) -> float:
    """The longest run of frames one of `joints` (J bool) is lost (T J), as a share of the clip."""
    longest = 0
    for j in np.flatnonzero(joints):
        run = 0
        for gone in lost[:, j]:
            run = run + 1 if gone else 0
            longest = max(longest, run)
    return longest / max(1, len(lost))


def _bone_spread(tracks, base: np.ndarray, parents: np.ndarray) -> float:
    """Median over bones of the relative spread of their image length, over frames where both ends are seen."""
    vis, T = tracks.visibility, len(tracks.visibility)
    rel = []
    for c in np.flatnonzero(parents >= 0):
        p = parents[c]
        if np.linalg.norm(base[c] - base[p]) < 8.0:
            continue
        both = vis[:, c] & vis[:, p]
        if both.sum() >= max(3, T // 4):
            ln = np.linalg.norm(tracks.tracks[both, c] - tracks.tracks[both, p], axis=-1)
            rel.append(np.std(ln) / max(np.mean(ln), 1e-6))
    return float(np.median(rel)) if rel else 1.0


def _mesh_around(frame: np.ndarray, pts: np.ndarray, parents: np.ndarray, radius: float, background) -> np.ndarray:
    """(J,) share of the annulus MESH_RING radii around each point that shows the mesh: neither background nor
    the skeleton layer drawn at `pts` (disks, bones); NaN where the annulus leaves the frame or the skeleton
    covers it (a limb thinner than its bone shows no mesh of its own)."""
    H, W = frame.shape[:2]
    skeleton = skeleton_mask((H, W), pts, parents, radius) > 0
    mesh = np.linalg.norm(frame.astype(np.float64) / 255.0 - background, axis=-1) >= 0.08
    R = int(np.ceil(MESH_RING[1] * radius))
    ring = ring_mask(R, MESH_RING[0] * radius, MESH_RING[1] * radius)
    out = np.full(len(pts), np.nan)
    for j, (x, y) in enumerate(pts):
        if not np.isfinite(x) or not np.isfinite(y):
            continue
        xi, yi = int(round(x)), int(round(y))
        if yi - R < 0 or xi - R < 0 or yi + R >= H or xi + R >= W:
            continue
        sel = ring & ~skeleton[yi - R : yi + R + 1, xi - R : xi + R + 1]
        if sel.sum() >= 5:
            out[j] = mesh[yi - R : yi + R + 1, xi - R : xi + R + 1][sel].mean()
    return out


def _in_silhouette(frames: np.ndarray, tracks, d: _Drawn) -> float:
    """Share of seen joints with the mesh around them, on 8 frames. Only joints with the mesh plainly around
    them in frame 0 are judged (thin limbs hide under their bones; joints drawn beyond the mesh stay there);
    one is outside a frame where its annulus shows (almost) no mesh."""
    vis, T = tracks.visibility, len(frames)
    with np.errstate(invalid="ignore"):
        judged = _mesh_around(frames[0], d.base, d.parents, d.radius, d.background) >= MIN_MESH_FRAME0
    inside, n = 0, 0
    for t in np.linspace(0, T - 1, min(T, 8)).round().astype(int):
        seen = vis[t] & judged
        if seen.any():
            share = _mesh_around(frames[t], tracks.tracks[t], d.parents, d.radius, d.background)
            inside += int((~(share < MIN_MESH_SEEN) & seen).sum())  # an unreadable annulus counts as inside
            n += int(seen.sum())
    return inside / n if n else 1.0


def _extra_disks(frames: np.ndarray, tracks, positions: np.ndarray, d: _Drawn, samples: int) -> float:
    """Hallucinated joints: the disks of joint colours away from every joint (tracked or solved) in a
    sampled frame, beyond as many as frame 0 shows (a model's own saturated details move with it); the
    second-highest count over the sampled frames (a ghost seen once may be a joint the tracker lost; one
    seen twice is a disk the video made up)."""
    T = len(frames)
    n0 = len(_stray_disks(frames[0], tracks.tracks[0], positions[0], d))
    counts = [
        max(0, len(_stray_disks(frames[t], tracks.tracks[t], positions[t], d)) - n0)
        for t in np.linspace(0, T - 1, min(T, samples + 1)).round().astype(int)[1:]
    ]
    return float(np.sort(counts)[-2]) if len(counts) >= 2 else float(sum(counts))


def _stray_disks(frame: np.ndarray, tracked: np.ndarray, solved: np.ndarray, d: _Drawn) -> np.ndarray:
    """(N, 2) centres of the chromatic disks in `frame` of a joint colour (as the frame shows the colours,
    calibrated at the tracked joints) that lie 2.5 radii or more from every tracked or solved joint."""
    cal, _ = calibrate_colors(frame, d.colors, tracked, d.radius, d.background)
    tol = color_tolerance(cal)
    joints = np.vstack([tracked, solved])
    joints = joints[np.all(np.isfinite(joints), axis=1)]
    rr = max(1, int(0.5 * d.radius))
    out = []
    for x, y, _ in hough_circles(frame, d.radius):
        xi, yi = int(round(x)), int(round(y))
        patch = frame[max(0, yi - rr) : yi + rr + 1, max(0, xi - rr) : xi + rr + 1].reshape(-1, 3)
        c = np.median(patch, axis=0) / 255.0
        if c.max() - c.min() < MIN_DISK_CHROMA or np.linalg.norm(cal - c, axis=1).min() > 2 * tol:
            continue
        if len(joints) and np.hypot(*(joints - [x, y]).T).min() < 2.5 * d.radius:
            continue
        out.append((x, y))
    return np.array(out, dtype=np.float64).reshape(-1, 2)


def _motion_px(tracks) -> float:
    tr = np.where(tracks.visibility[..., None], tracks.tracks, np.nan)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # joints never seen: all-NaN columns
        motion = np.nanmean(np.sqrt(np.nanvar(tr[..., 0], axis=0) + np.nanvar(tr[..., 1], axis=0)))
    return float(np.nan_to_num(motion))


def foreshortening(tracks, meta: dict) -> float:
    """90th percentile over bones and frames of |image bone length / frame-0 length - 1|: bones swinging
    toward or away from the camera (motion out of the view's plane) shrink in the image."""
    base = np.array([j["pixel"] for j in meta["joints"]])
    parents = np.array([j["parent"] for j in meta["joints"]])
    vis, tr = tracks.visibility, tracks.tracks
    devs = []
    for c in np.flatnonzero(parents >= 0):
        p = parents[c]
        l0 = np.linalg.norm(base[c] - base[p])
        if l0 < 8.0:
            continue
        both = vis[:, c] & vis[:, p]
        if both.sum() >= 2:
            ln = np.linalg.norm(tr[both, c] - tr[both, p], axis=-1)
            devs.append(np.abs(ln / l0 - 1.0))
    return float(np.percentile(np.concatenate(devs), 90)) if devs else 0.0

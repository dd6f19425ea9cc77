"""The door benchmark's copies (scripts/door_bench.py is its command line): labelled copies of a reference
clip, faithful ones the door must let through and failures (paper §3.2's four modes) it must refuse, each
run through the door (quality.register.register_frames, then stages.judge) and scored against the prompt
clip's ground truth.

A copy is built from a layered reference: the clip's mesh layer rendered alone (the reference's camera,
style and clip times, skeleton off; cached like benchmark.reference_case caches frames) and the per-frame
joint pixels and depths, so the skeleton can be drawn again, altered, over any mesh frame
(`Layered.frame`: mesh layer + render.layers.draw_skeleton gives the reference frame back up to rounding,
see `rebuild_error`).

Shape legend (T frames, J drawn joints, H x W frame)
    mesh        T H W 3   uint8 the mesh layer alone (background + semi-transparent mesh), no skeleton
    joints_px   T J 2     the joints' pixel centres (x right, y down), as the reference drew them
    depth       T J       their depth along the view axis (far disks are drawn first)
    visible     T J       the reference's visible share of each disk
    frames      T' H W 3  uint8 a copy (T' = T except dup / drop / late_start)
    src         T'        the frame of the prompt's clip each copy frame is scored against

Kinds (`KINDS`; KxP: K joints for P% of the frames, centred, never frame 0; every generated-like copy and
every failure is then encoded with H.264 at crf COMPRESS_CRF, as generated video always is):
    faithful, ladder     benchmark.RUNGS + benchmark.DIAGNOSTIC (degrade.apply_indexed, as the round trip)
    faithful, generated  flicker:PCT (per-frame global gain), zoom:PCT / pan:PCT (slow, whole frame, frame 0
                         untouched), radius:PCT (disk radius drifting +-PCT, skeleton redrawn), shimmer:PCT
                         (low-frequency colour noise on the mesh layer only, under the skeleton)
    failure 1, joints    erase:KxP (disks drawn as mesh, bones kept), smear:KxP (disks blurred into the mesh)
    failure 2, ghost     ghost:KxP (K disks of joint colours where no joint is, moving with the body)
    failure 3, desync    shift:D (frame t's mesh under frame t+D's skeleton; the lag ramps in over D frames)
    failure 4, motion    other_clip:K (the rig's K-th other clip, from the conditioning pose), still (frame 0
                         repeated), other_model (another rig's reference, resized), late_start:PCT (the clip
                         from PCT% later: frame 0 is not the conditioning image), mirror (left-right flip)
"""

from __future__ import annotations

import hashlib
import json
import pickle
import re
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from ..assets.load import load_rig
from ..assets.rig import Rig
from ..assets.transforms import decompose, slerp, trs_to_mat
from ..errors import AnimaSparkError
from ..io import atomic_path, write_npz, write_video
from ..motion.kinematics import KinematicsConfig
from ..motion.lift import LiftConfig
from ..quality.register import register_frames
from ..quality.verdict import QualityConfig, QualityReport, judge_values
from ..render.camera import Camera
from ..render.conditioning import VISIBLE_FRACTION, DrawnJoints, style_from_config
from ..render.layers import MultiLayerRenderer, RenderStyle, Skeleton2D, draw_skeleton
from ..stages import Extraction, RunConfig, extract_motion, judge_extraction, make_video, prepare_conditioning
from ..video.backends import VideoConfig, background_rgb, clip_times, warp_frame
from . import benchmark as bm
from . import degrade

COMPRESS_CRF = 30  # generated-like copies and failures: mild H.264, as every generated video is compressed
BLEND_FRAMES = 8  # other_clip: frames from the conditioning pose into the other clip
LAYER_VERSION = 1  # bump when the cached mesh layer changes meaning

LADDER = [*bm.RUNGS, *bm.DIAGNOSTIC]
GENERATED = ["flicker:4", "zoom:5", "pan:5", "radius:15", "shimmer:8"]
FAILURES = [
    "erase:1x15",
    "erase:3x50",
    "erase:6x80",
    "smear:2x50",
    "smear:6x80",
    "ghost:1x50",
    "ghost:4x60",
    "shift:2",
    "shift:4",
    "shift:8",
    "other_clip:1",
    "other_clip:2",
    "still",
    "other_model",
    "late_start:25",
    "mirror",
]
KINDS = LADDER + GENERATED + FAILURES
MODES = {
    "flicker": "generated",
    "zoom": "generated",
    "pan": "generated",
    "radius": "generated",
    "shimmer": "generated",
    "erase": "joints",
    "smear": "joints",
    "ghost": "ghost",
    "shift": "desync",
    "other_clip": "motion",
    "still": "motion",
    "other_model": "motion",
    "late_start": "motion",
    "mirror": "motion",
}


def kind_mode(kind: str) -> tuple[str, str]:
    """(family, mode) of a kind: faithful ladder / generated, or failure joints / ghost / desync / motion."""
    name = kind.split(":")[0]
    if name in MODES:
        mode = MODES[name]
        return ("faithful" if mode == "generated" else "failure"), mode
    return "faithful", "ladder"  # a degrade spec (apply_indexed refuses what it does not know)


def select_kinds(spec: str) -> list[str]:
    """Comma-separated kinds or groups (all, faithful, failure, ladder, generated, joints, ghost, desync,
    motion, or a kind's name such as erase for all its strengths); 'none' always comes first (damage)."""
    out: list[str] = []
    for s in [s.strip() for s in spec.split(",") if s.strip()]:
        if s == "all":
            out += KINDS
        elif s in ("faithful", "failure"):
            out += [k for k in KINDS if kind_mode(k)[0] == s]
        elif s in ("ladder", "generated", "joints", "ghost", "desync", "motion"):
            out += [k for k in KINDS if kind_mode(k)[1] == s]
        elif s in MODES and s not in KINDS:
            out += [k for k in KINDS if k.split(":")[0] == s]
        else:
            out.append(s)
    return list(dict.fromkeys(["none", *out]))


# ------------------------------------------------------------------------------------- layered reference
@dataclass
class Layered:
    """A clip as layers (module legend): the mesh layer and what draw_skeleton needs to draw it again."""

    mesh: np.ndarray
    joints_px: np.ndarray
    depth: np.ndarray
    visible: np.ndarray
    parents: np.ndarray
    colors: np.ndarray  # J 3 float RGB in [0, 1]
    style: RenderStyle

    @property
    def radius(self) -> float:
        return self.style.radius_px(self.mesh.shape[1])

    @property
    def background8(self) -> np.ndarray:
        return np.clip(np.round(255 * np.asarray(self.style.background[:3])), 0, 255).astype(np.uint8)

    def mesh_mask(self, t: int) -> np.ndarray:
        """H W bool: the mesh covers the pixel in frame t (the layer differs from the background)."""
        return np.any(self.mesh[t] != self.background8, axis=-1)

    def frame(
        self,
        t: int,
        t_skel: int | None = None,
        scale: float = 1.0,
        hide: np.ndarray | None = None,
        mesh: np.ndarray | None = None,
    ) -> np.ndarray:
        """H W 3 uint8: mesh frame t (or `mesh`) under frame t_skel's skeleton, disk radius times `scale`,
        the disks of `hide` (joint indices) left out (their bones kept)."""
        ts = t if t_skel is None else t_skel
        img = (self.mesh[t] if mesh is None else mesh).astype(np.float32) / 255.0
        px = self.joints_px[ts].astype(np.float64).copy()
        style = self.style if scale == 1.0 else replace(self.style, joint_radius=self.style.joint_radius * scale)
        if hide is not None and len(hide):
            gone = np.zeros(len(px), bool)
            gone[hide] = True
            draw_bones(img, px, [(j, p) for j, p in enumerate(self.parents) if p >= 0 and (gone[j] or gone[p])], style)
            px[gone] = np.nan
        draw_skeleton(img, px, self.depth[ts], self.parents, self.colors, style)
        return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


def draw_bones(img: np.ndarray, px: np.ndarray, pairs: list[tuple[int, int]], style: RenderStyle) -> None:
    """The grey bones (child, parent) of `pairs` onto img (H W 3 float, in place), as draw_skeleton draws them."""
    bw, shift = style.bone_px(img.shape[0]), 4
    bone = tuple(float(c) for c in style.bone_color)
    for j, p in pairs:
        if not (np.all(np.isfinite(px[j])) and np.all(np.isfinite(px[p]))):
            continue
        a = tuple(int(round(v * (1 << shift))) for v in px[p])
        b = tuple(int(round(v * (1 << shift))) for v in px[j])
        cv2.line(img, a, b, bone, thickness=bw, lineType=cv2.LINE_AA, shift=shift)


def rebuild_error(layers: Layered, frames: np.ndarray) -> tuple[int, float]:
    """How far mesh layer + draw_skeleton is from the reference frames: (max abs difference in 0..255 units,
    share of pixel channels that differ at all)."""
    worst, differ = 0, 0
    for t in range(len(frames)):
        d = np.abs(layers.frame(t).astype(np.int16) - frames[t].astype(np.int16))
        worst, differ = max(worst, int(d.max())), differ + int((d > 0).sum())
    return worst, differ / frames.size


def clip_poses(rig: Rig, clip_name: str, frames: int, fps: float) -> np.ndarray:
    """Local matrices (T Nn 4 4) of a clip at the reference's times (video.clip_times, looped)."""
    clip = rig.find_clip(clip_name)
    return rig.clip_local(clip, clip_times(clip.duration, clip.start, frames, fps, True))


def blended_poses(rig: Rig, base_clip: str, other_clip: str, frames: int, fps: float) -> np.ndarray:
    """(T Nn 4 4): frame 0 the base clip's first pose (the conditioning image), turning into `other_clip` over
    BLEND_FRAMES frames (translation and scale lerped, rotation slerped, smoothstep weights)."""
    base = clip_poses(rig, base_clip, 1, fps)[0]
    other = clip_poses(rig, other_clip, frames, fps)
    u = np.clip(np.arange(frames) / BLEND_FRAMES, 0.0, 1.0)
    w = u * u * (3 - 2 * u)
    t0, q0, s0 = decompose(base)
    t1, q1, s1 = decompose(other)
    ww = w[:, None, None]
    q = slerp(q0[None], q1, np.broadcast_to(w[:, None], q1.shape[:-1]))
    out = trs_to_mat(t0 + ww * (t1 - t0), q, s0 + ww * (s1 - s0))
    out[w >= 1.0] = other[w >= 1.0]
    out[0] = base
    return out


def render_layers(rig: Rig, meta: dict, local: np.ndarray, style: RenderStyle) -> tuple[np.ndarray, ...]:
    """(mesh T H W 3 uint8, joints_px T J 2, depth T J) of poses `local` (T Nn 4 4) from render.json's camera:
    the mesh layer alone (the skeleton is drawn again by Layered.frame)."""
    js = DrawnJoints.of(meta)
    skel = Skeleton2D(js.rig_joints, js.parents, js.colors, js.names)
    renderer = MultiLayerRenderer(rig, Camera.from_dict(meta["camera"]), skel, replace(style, draw_skeleton=False))
    try:
        seq = renderer.render_sequence(rig.world(local), progress=False, desc="mesh layer")
    finally:
        renderer.close()
    return seq.frames, seq.joints_px, seq.depth


def layered_case(
    case: bm.Case, ref: bm.Reference, fps: float, cache: Path | None, other: str = "", rig: Rig | None = None
) -> Layered:
    """The case's clip as layers (or, with `other`, that clip of the rig blended in from the case's
    conditioning pose), rendered or loaded from `cache` (keyed like benchmark.reference_case)."""
    frames = len(ref.frames)
    ident = [*bm.case_ident(case), other, frames, fps]
    key = hashlib.sha1(json.dumps([*ident, bm.render_code_hash(), LAYER_VERSION]).encode()).hexdigest()[:16]
    tag = re.sub(r"[^A-Za-z0-9]+", "_", f"{case.clip}_{other}" if other else case.clip)
    path = cache / f"{case.asset.stem}_{tag}_{key}_layers.npz" if cache else None
    style = style_from_config(bm.run_config(case).render)
    js = DrawnJoints.of(ref.meta)
    arrays = None
    if path is not None and path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = (z["mesh"], z["joints_px"], z["depth"])
        except Exception:
            arrays = None  # a broken cache file is rendered again
    if arrays is None:
        rig = rig or load_rig(case.asset)
        local = blended_poses(rig, case.clip, other, frames, fps) if other else clip_poses(rig, case.clip, frames, fps)
        arrays = render_layers(rig, ref.meta, local, style)
        if path is not None:
            write_npz(path, mesh=arrays[0], joints_px=arrays[1], depth=arrays[2])
    visible = ref.visible if not other else np.ones(arrays[2].shape)
    return Layered(arrays[0], arrays[1], arrays[2], visible, js.parents, js.colors, style)


def other_clips(rig: Rig, clip_name: str) -> list[str]:
    """The rig's other clips, those with motion (benchmark.has_motion_name) first, in file order."""
    own = rig.find_clip(clip_name).name
    rest = [c.name for c in rig.clips if c.name != own and c.duration > 0]
    return [c for c in rest if bm.has_motion_name(c)] + [c for c in rest if not bm.has_motion_name(c)]


# ------------------------------------------------------------------------------------------------ copies
@dataclass
class Copy:
    """One copy: its kind, family (faithful / failure), mode, what was done (params), frames and src."""

    kind: str
    family: str
    mode: str
    params: str
    frames: np.ndarray
    src: np.ndarray


@dataclass
class CopySource:
    """What copies are made from: the case's name (seeds), its reference and layers, and lazy getters for
    the rig's k-th other clip as layers (None: the rig has none) and another model's reference frames."""

    name: str
    ref: bm.Reference
    layers: Layered
    fps: float
    other_clip: Callable[[int], Layered | None] = field(default=lambda k: None)
    donor: Callable[[], np.ndarray | None] = field(default=lambda: None)


def seed_of(name: str, kind: str) -> int:
    return int(hashlib.sha1(f"{name}|{kind}".encode()).hexdigest()[:8], 16)


def make_copy(kind: str, src: CopySource) -> Copy | None:
    """The copy `kind` (module docstring) of the source, seeded by (case, kind); None where it cannot be made
    (a rig without another clip, no other model)."""
    family, mode = kind_mode(kind)
    ref = src.ref
    if mode == "ladder":
        jc = bm.covered_joint(ref)
        radius = float(ref.meta["style"]["joint_radius_px"])
        frames, idx = degrade.apply_indexed(ref.frames, kind, src.fps, centres=ref.joints_px[:, jc], radius=radius)
        return Copy(kind, family, mode, "degrade ladder", frames, idx)
    name, _, arg = kind.partition(":")
    built = BUILDERS[name](src, arg, np.random.default_rng(seed_of(src.name, kind)))
    if built is None:
        return None
    frames, idx, params = built
    frames = degrade.h264(frames, COMPRESS_CRF, src.fps)
    return Copy(kind, family, mode, f"{params}; h264:{COMPRESS_CRF}", frames, idx)


def _ramp(T: int) -> np.ndarray:
    return np.arange(T) / max(T - 1, 1)


def _whole(frames: np.ndarray) -> np.ndarray:
    return np.arange(len(frames))


def flicker(src: CopySource, arg: str, rng: np.random.Generator):
    amp = float(arg or 4) / 100
    fr = src.ref.frames
    g = 1.0 + amp * rng.uniform(-1, 1, len(fr))
    g[0] = 1.0
    out = np.clip(fr.astype(np.float32) * g[:, None, None, None].astype(np.float32) + 0.5, 0, 255).astype(np.uint8)
    return out, _whole(fr), f"global gain 1 +- {amp:.0%} per frame (frame 0: 1)"


def _warped(src: CopySource, mats: list[np.ndarray]) -> np.ndarray:
    border = background_rgb(src.ref.meta)
    out = src.ref.frames.copy()
    for t in range(1, len(out)):
        out[t] = warp_frame(out[t], mats[t], border)
    return out


def zoom(src: CopySource, arg: str, rng: np.random.Generator):
    amp = float(arg or 5) / 100
    T, H, W = src.ref.frames.shape[:3]
    cx, cy = (W - 1) / 2, (H - 1) / 2
    mats = [np.array([[s, 0, (1 - s) * cx], [0, s, (1 - s) * cy]]) for s in 1.0 + amp * _ramp(T)]
    return _warped(src, mats), _whole(src.ref.frames), f"zoom in to {1 + amp:.2f}x about the centre, linear"


def pan(src: CopySource, arg: str, rng: np.random.Generator):
    amp = float(arg or 5) / 100
    T, H, W = src.ref.frames.shape[:3]
    mats = [np.array([[1.0, 0, amp * W * u], [0, 1.0, 0.4 * amp * H * u]]) for u in _ramp(T)]
    return _warped(src, mats), _whole(src.ref.frames), f"pan by {amp:.0%} of the width, {0.4 * amp:.0%} of the height"


def radius(src: CopySource, arg: str, rng: np.random.Generator):
    amp = float(arg or 15) / 100
    lay = src.layers
    T = len(lay.mesh)
    scale = 1.0 + amp * np.sin(2 * np.pi * _ramp(T))
    out = np.stack([lay.frame(t, scale=float(scale[t])) for t in range(T)])
    return out, np.arange(T), f"disk radius x (1 + {amp:.2f} sin(2 pi t / (T-1))), skeleton redrawn"


def shimmer_field(T: int, H: int, W: int, amp: float, rng: np.random.Generator, every: int = 8) -> np.ndarray:
    """T H W 3 float32 gains 1 + amp * noise, smooth in space (a 3x5 grid, cubic) and time (keys every
    `every` frames, linear), ramping in from 1 at frame 0 over 4 frames."""
    keys = rng.uniform(-1, 1, (T // every + 2, 3, 5, 3)).astype(np.float32)
    out = np.empty((T, H, W, 3), np.float32)
    for t in range(T):
        k, u = divmod(t / every, 1.0)
        grid = (1 - u) * keys[int(k)] + u * keys[int(k) + 1]
        a = amp * min(1.0, t / 4)
        out[t] = 1.0 + a * cv2.resize(grid, (W, H), interpolation=cv2.INTER_CUBIC)
    return out


def shimmer(src: CopySource, arg: str, rng: np.random.Generator):
    amp = float(arg or 8) / 100
    lay = src.layers
    T, H, W = lay.mesh.shape[:3]
    gains = shimmer_field(T, H, W, amp, rng)
    out = np.empty_like(lay.mesh)
    for t in range(T):
        m = lay.mesh_mask(t)
        mesh = lay.mesh[t].copy()
        mesh[m] = np.clip(mesh[m].astype(np.float32) * gains[t][m] + 0.5, 0, 255).astype(np.uint8)
        out[t] = lay.frame(t, mesh=mesh)
    return out, np.arange(T), f"mesh layer x (1 +- {amp:.0%} low-frequency colour noise), skeleton on top"


def parse_kxp(arg: str, default: str) -> tuple[int, float]:
    k, _, p = (arg or default).partition("x")
    return int(k), float(p or 50) / 100


def window(T: int, share: float) -> np.ndarray:
    """The frames (centred in the clip, never frame 0) of a share of it."""
    n = int(np.clip(round(share * T), 1, max(T - 1, 1)))
    t0 = max(1, (T - n) // 2)
    return np.arange(t0, min(T, t0 + n))


def moving_joints(lay: Layered, k: int, rng: np.random.Generator) -> np.ndarray:
    """k joints (sorted) drawn at random among the 2k that move most in the image and are seen in most frames."""
    J = len(lay.parents)
    k = int(np.clip(k, 1, max(J - 1, 1)))
    seen = (lay.visible >= VISIBLE_FRACTION).mean(axis=0) >= 0.8
    motion = np.nan_to_num(np.linalg.norm(lay.joints_px.std(axis=0), axis=-1))
    order = np.argsort(-np.where(seen, motion, -1.0 + motion * 1e-6), kind="stable")
    pool = order[: min(J, max(2 * k, k + 2))]
    return np.sort(rng.choice(pool, size=min(k, len(pool)), replace=False))


def erase(src: CopySource, arg: str, rng: np.random.Generator):
    k, share = parse_kxp(arg, "1x15")
    lay = src.layers
    T = len(lay.mesh)
    js, win = moving_joints(lay, k, rng), window(T, share)
    out = np.stack([lay.frame(t, hide=js if t in win else None) for t in range(T)])
    return out, np.arange(T), f"disks of joints {js.tolist()} drawn as mesh in frames {win[0]}..{win[-1]}"


def smear_disk(img: np.ndarray, centre: np.ndarray, r: float) -> None:
    """Blur (sigma = r) a joint's disk into what is around it, inside a soft circle of 2.5 r (in place)."""
    H, W = img.shape[:2]
    if not np.all(np.isfinite(centre)):
        return
    R = int(np.ceil(4 * r))
    cx, cy = centre
    x0, x1 = max(0, int(cx) - R), min(W, int(cx) + R + 1)
    y0, y1 = max(0, int(cy) - R), min(H, int(cy) + R + 1)
    if x0 >= x1 or y0 >= y1:
        return
    patch = img[y0:y1, x0:x1].astype(np.float32)
    blurred = cv2.GaussianBlur(patch, (0, 0), r)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    m = np.clip((2.5 * r - np.hypot(xx - cx, yy - cy)) / r, 0, 1)[..., None]
    img[y0:y1, x0:x1] = np.clip(patch * (1 - m) + blurred * m + 0.5, 0, 255).astype(np.uint8)


def smear(src: CopySource, arg: str, rng: np.random.Generator):
    k, share = parse_kxp(arg, "2x50")
    lay = src.layers
    T = len(lay.mesh)
    js, win = moving_joints(lay, k, rng), window(T, share)
    out = np.stack([lay.frame(t) for t in range(T)])
    for t in win:
        for j in js:
            smear_disk(out[t], lay.joints_px[t, j], lay.radius)
    return out, np.arange(T), f"disks of joints {js.tolist()} blurred (sigma = r) in frames {win[0]}..{win[-1]}"


def place_ghosts(lay: Layered, n: int, win: np.ndarray, rng: np.random.Generator, tries: int = 400) -> list:
    """Up to n (track W' 2, colour joint) pairs: disks riding on the joint nearest to a random mesh pixel of
    the window's first frame, at least 3 radii from every joint and each other in every frame of the window."""
    H, W = lay.mesh.shape[1:3]
    r = lay.radius
    ys, xs = np.nonzero(lay.mesh_mask(win[0]))
    if len(xs) == 0:  # no mesh (a synthetic layer): anywhere in the frame
        ys, xs = np.mgrid[0:H, 0:W].reshape(2, -1)
    px = lay.joints_px[win]
    ghosts: list[tuple[np.ndarray, int]] = []
    for _ in range(tries):
        if len(ghosts) == n:
            break
        i = rng.integers(len(xs))
        p0 = np.array([xs[i], ys[i]], np.float64)
        host = int(np.nanargmin(np.linalg.norm(px[0] - p0, axis=-1)))
        track = px[:, host] + (p0 - px[0, host])
        inside = np.all((track >= 2 * r) & (track < np.array([W, H]) - 2 * r))
        near = np.nanmin(np.linalg.norm(px - track[:, None], axis=-1))
        apart = all(np.linalg.norm(g - track, axis=-1).min() >= 3 * r for g, _ in ghosts)
        if inside and near >= 3 * r and apart:
            ghosts.append((track, int(rng.integers(len(lay.parents)))))
    return ghosts


def ghost(src: CopySource, arg: str, rng: np.random.Generator):
    k, share = parse_kxp(arg, "1x50")
    lay = src.layers
    T = len(lay.mesh)
    win = window(T, share)
    ghosts = place_ghosts(lay, k, win, rng)
    if not ghosts:
        return None
    out = np.stack([lay.frame(t) for t in range(T)])
    for i, t in enumerate(win):
        img = out[t].astype(np.float32) / 255.0
        for track, c in ghosts:
            draw_skeleton(img, track[i][None], np.zeros(1), np.array([-1]), lay.colors[c][None], lay.style)
        out[t] = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    cols = [c for _, c in ghosts]
    return out, np.arange(T), f"{len(ghosts)} disk(s) of joint colours {cols} in frames {win[0]}..{win[-1]}"


def skeleton_frames(T: int, d: int) -> np.ndarray:
    """shift:D's skeleton frame under each mesh frame: t + min(t, D), held at the last frame."""
    t = np.arange(T)
    return np.minimum(t + np.minimum(t, d), T - 1)


def shift(src: CopySource, arg: str, rng: np.random.Generator):
    d = int(arg or 4)
    lay = src.layers
    T = len(lay.mesh)
    ts = skeleton_frames(T, d)
    out = np.stack([lay.frame(t, int(ts[t])) for t in range(T)])
    return out, np.arange(T), f"skeleton {d} frames ahead of the mesh (ramping in over {d} frames)"


def other_clip(src: CopySource, arg: str, rng: np.random.Generator):
    lay = src.other_clip(int(arg or 1))
    if lay is None:
        return None
    out = np.stack([lay.frame(t) for t in range(len(lay.mesh))])
    return out, np.arange(len(out)), f"the rig's other clip #{int(arg or 1)}, blended in over {BLEND_FRAMES} frames"


def still(src: CopySource, arg: str, rng: np.random.Generator):
    fr = src.ref.frames
    return np.repeat(fr[:1], len(fr), axis=0), _whole(fr), "frame 0 repeated"


def other_model(src: CopySource, arg: str, rng: np.random.Generator):
    donor = src.donor()
    if donor is None:
        return None
    T, H, W = src.ref.frames.shape[:3]
    idx = np.minimum(np.arange(T), len(donor) - 1)
    out = np.stack([cv2.resize(donor[i], (W, H), interpolation=cv2.INTER_AREA) for i in idx])
    return out, np.arange(T), "another rig's reference clip, resized to this frame"


def late_start(src: CopySource, arg: str, rng: np.random.Generator):
    fr = src.ref.frames
    d = int(np.clip(round(float(arg or 25) / 100 * len(fr)), 1, len(fr) - 2))
    return fr[d:].copy(), np.arange(len(fr) - d), f"the clip from frame {d} on, scored from the clip's start"


def mirror(src: CopySource, arg: str, rng: np.random.Generator):
    fr = src.ref.frames
    return np.ascontiguousarray(fr[:, :, ::-1]), _whole(fr), "left-right flip"


BUILDERS = {
    "flicker": flicker,
    "zoom": zoom,
    "pan": pan,
    "radius": radius,
    "shimmer": shimmer,
    "erase": erase,
    "smear": smear,
    "ghost": ghost,
    "shift": shift,
    "other_clip": other_clip,
    "still": still,
    "other_model": other_model,
    "late_start": late_start,
    "mirror": mirror,
}


# --------------------------------------------------------------------------------------- through the door
@dataclass
class DoorCase:
    """One clip ready for its copies: the case, its reference, the shared setup (rig, camera, ground truth),
    the run config the door is judged with and the copies' source."""

    case: bm.Case
    ref: bm.Reference
    cs: bm.CaseSetup
    rc: RunConfig
    source: CopySource
    fps: float
    rebuild: tuple[int, float] = (0, 0.0)

    @property
    def set(self) -> str:
        return "wide" if self.case.asset.parent.name == "wide" else "assets"


def door_config(case: bm.Case, solver: str = "skeleton", lift_mode: str = "auto") -> RunConfig:
    """The run config of benchmark.run_case's rows (colour tracker, the configs' kinematics solver and lift
    mode, as scripts/roundtrip.py defaults to), the reference clip named for the lift's stretch table."""
    return bm.run_config(
        case,
        video=VideoConfig(backend="reference", clip=case.clip),
        kinematics=KinematicsConfig(solver=solver) if solver else KinematicsConfig(),
        lift=LiftConfig(mode=lift_mode),
    )


def door_case(
    case: bm.Case,
    frames: int,
    fps: float,
    cache: Path | None,
    donor: bm.Case | None = None,
    solver: str = "skeleton",
    lift_mode: str = "auto",
    ref_cache: Path | None = None,
) -> DoorCase:
    """The case's reference (benchmark.reference_case, cached in `ref_cache`), layers (cached in `cache`,
    checked against the reference: `rebuild`) and copy source; `donor`: the case whose reference is the
    other_model copy."""
    ref = bm.reference_case(case, frames, fps, ref_cache)
    cs = bm.case_setup(case, ref, fps)
    layers = layered_case(case, ref, fps, cache, rig=cs.rig)
    others = other_clips(cs.rig, case.clip)

    def other(k: int) -> Layered | None:
        return layered_case(case, ref, fps, cache, other=others[k - 1], rig=cs.rig) if 0 < k <= len(others) else None

    def donor_frames() -> np.ndarray | None:
        return bm.reference_case(donor, frames, fps, ref_cache).frames if donor is not None else None

    source = CopySource(case.name, ref, layers, fps, other, donor_frames)
    return DoorCase(case, ref, cs, door_config(case, solver, lift_mode), source, fps, rebuild_error(layers, ref.frames))


def register_copy(frames: np.ndarray, meta: dict, source: str) -> tuple[np.ndarray, dict | None, str]:
    """quality.register.register_frames: (frames in the conditioning image's frame, the registration's
    as_dict, '') or, when it refuses, (the frames as they are, None, its one-line message)."""
    try:
        out, reg = register_frames(frames, meta, source)
    except AnimaSparkError as e:
        return frames, None, e.line()
    return out, reg.as_dict(), ""


def through_file(dc: DoorCase, copy: Copy, folder: Path) -> tuple[np.ndarray, dict | None, str]:
    """The copy written as an mp4 (io.write_video) and read back as infer.py video=file does (stages.make_video
    with a file VideoConfig, registering frame 0 to the conditioning image): (frames, registration, refusal)."""
    path = folder / f"{re.sub(r'[^A-Za-z0-9]+', '_', copy.kind)}.mp4"
    write_video(path, copy.frames, dc.fps, crf=0)  # lossless: the file holds the copy, not a second encode of it
    rig = dc.cs.rig
    cond, _ = prepare_conditioning(door_config(dc.case), rig)
    try:
        vc = VideoConfig(backend="file", path=str(path), num_frames=0)
        try:
            video = make_video(replace(dc.rc, video=vc), rig, cond, 0, dc.ref.meta)
        except AnimaSparkError as e:  # the registration refused: the frames as they are, for the labels
            video = make_video(replace(dc.rc, video=replace(vc, register=False)), rig, cond, 0, dc.ref.meta)
            return video.frames, None, e.line()
    finally:
        cond.renderer.close()
    return video.frames, video.info.get("registration"), ""


def registration_columns(reg: dict | None, refusal: str) -> dict:
    """reg_refused, reg_message and every scalar of Registration.as_dict (shift_px as reg_shift_x / _y)."""
    out: dict = {"reg_refused": bool(refusal), "reg_message": refusal}
    for k, v in (reg or {}).items():
        if k == "shift_px":
            out["reg_shift_x"], out["reg_shift_y"] = float(v[0]), float(v[1])
        elif isinstance(v, bool | int | float):
            out[f"reg_{k}"] = v
    return out


def rejudge(rows: list[dict], cfg: QualityConfig | None = None) -> None:
    """Apply today's thresholds (quality.verdict) to each row's measured values (value_*), in place: the
    score_*, pass_*, total, checks_ok and passed columns a cached row was judged with are replaced."""
    cfg = cfg or QualityConfig()
    for r in rows:
        values = {k[len("value_") :]: v for k, v in r.items() if k.startswith("value_")}
        if r.get("status") != "ok" or not values:
            continue
        for k in [k for k in r if k.startswith(("score_", "pass_"))]:
            del r[k]
        r.update(quality_columns(judge_values(values, cfg, "")))
        r["passed"] = bool(not r.get("reg_refused") and r["checks_ok"])


def quality_columns(q: QualityReport) -> dict:
    """Every key of QualityReport.values / scores / passed (value_*, score_*, pass_*), total and ok."""
    out: dict = {f"value_{k}": float(v) for k, v in q.values.items()}
    out.update({f"score_{k}": float(v) for k, v in q.scores.items()})
    out.update({f"pass_{k}": bool(v) for k, v in q.passed.items()})
    out.update(total=float(q.total), checks_ok=bool(q.ok))
    return out


@dataclass
class Extracted:
    """A copy's registration and extraction, all the checks need besides the frames (cached by the bench,
    so the checks can change without extracting again): status 'ok' or the exception's line."""

    status: str
    reg: dict | None
    refusal: str
    n: int
    ex: Extraction | None = None
    recovery: float = float("nan")
    oracle: float = float("nan")


def registered(dc: DoorCase, copy: Copy, route: str, folder: Path | None) -> tuple[np.ndarray, dict | None, str]:
    """The copy as the checks see it (route memory: register_frames; file: through_file)."""
    if route == "file":
        return through_file(dc, copy, folder or Path(tempfile.gettempdir()))
    return register_copy(copy.frames, dc.ref.meta, copy.kind)


def extract_copy(dc: DoorCase, frames: np.ndarray, reg: dict | None, refusal: str, copy: Copy) -> Extracted:
    """The registered copy's motion (stages.extract_motion) and its recovery against the prompt clip's truth."""
    n = min(len(frames), len(copy.src))
    try:
        ex = extract_motion(frames[:n], dc.ref.meta, dc.cs.rig, dc.cs.base_local, dc.cs.camera, dc.rc)
        sc = bm.round_trip_scores(dc.cs, ex, dc.cs.gt_all[copy.src[:n]])
    except Exception as e:  # a copy the pipeline cannot extract: refused by the door, no recovery
        msg = str(e).splitlines()[0][:200] if str(e) else ""
        return Extracted(f"{type(e).__name__}: {msg}", reg, refusal, n)
    return Extracted("ok", reg, refusal, n, replace(ex, lift=None), sc["recovery3d"], sc["oracle_recovery3d"])


def door_row(
    dc: DoorCase, copy: Copy, route: str = "memory", folder: Path | None = None, cache: Path | None = None
) -> dict:
    """One copy through the door (registered as `registered` says, then stages.judge's extraction and
    checks): the registration's outcome, every check, and the recovery against the prompt clip's truth.
    cache: a pickle of the copy's Extracted (read when there, written when not)."""
    t0 = time.perf_counter()
    row = {
        "case": dc.case.name,
        "set": dc.set,
        "asset": dc.case.asset.stem,
        "kind": copy.kind,
        "family": copy.family,
        "mode": copy.mode,
        "params": copy.params,
        "route": route,
        "frames": int(len(copy.frames)),
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # frame-0 PSNR and registration notes: the columns say it
        frames, reg, refusal = registered(dc, copy, route, folder)
        got = load_extracted(cache)
        if got is None:
            got = extract_copy(dc, frames, reg, refusal, copy)
            save_extracted(cache, got)
        row.update(registration_columns(got.reg, got.refusal), status=got.status, recovery=got.recovery)
        if got.ex is not None:
            q = judge_extraction(frames[: got.n], dc.ref.meta, got.ex, dc.rc, conditioning=dc.ref.frames[0])
            row.update(oracle=got.oracle, **quality_columns(q))
    row["passed"] = bool(got.ex is not None and not row["reg_refused"] and row.get("checks_ok", False))
    row["door_s"] = time.perf_counter() - t0
    return row


def load_extracted(path: Path | None) -> Extracted | None:
    """A cached Extracted (None when absent or unreadable: extracted again)."""
    if path is None or not path.is_file():
        return None
    try:
        with open(path, "rb") as f:
            got = pickle.load(f)  # the bench's own cache, written by save_extracted
    except Exception:
        return None
    return got if isinstance(got, Extracted) else None


def save_extracted(path: Path | None, got: Extracted) -> None:
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            pickle.dump(got, f, protocol=pickle.HIGHEST_PROTOCOL)


# what the checks' values do not depend on: an extraction cached under extract_hash() stays valid when they change
JUDGED_ONLY = (
    "quality/checks.py",
    "quality/verdict.py",
    "quality/sync.py",
    "config.py",  # the config keys' bounds
    "evaluation/door_report.py",
    "export/",
    "report/",
    "distill/",
)


def code_hash(skip: tuple[str, ...] = ("evaluation/door_report.py", "quality/verdict.py")) -> str:
    """The package's code (every .py under animaspark/ but those under `skip`: by default the tables of
    door_report.py and the thresholds of quality/verdict.py, applied to a row's values by `rejudge`): a
    cached row is stale when any of it changes."""
    h = hashlib.sha1()
    root = Path(__file__).parents[1]
    for p in sorted(root.rglob("*.py")):
        rel = p.relative_to(root).as_posix()
        if any(rel.startswith(s) for s in skip):
            continue
        h.update(rel.encode() + b"\0" + p.read_bytes())
    return h.hexdigest()[:12]


def extract_hash() -> str:
    """The code an extraction depends on (code_hash without the checks, the reports and the exports)."""
    return code_hash(JUDGED_ONLY)

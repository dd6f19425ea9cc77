"""Skeleton and mesh in step (paper §3.2's third failure mode): does the mesh around each joint move with
the joint's disk, or a few frames before or after it?

The mesh's own motion is read by dense optical flow (DIS) on frames whose skeleton layer (disks and bones,
at the positions given) is filled in from the mesh around it, so the flow cannot follow the opaque layer
drawn over the mesh; it is sampled in a ring around each joint (outside its disk, inside the reach of the
limb it moves). The disks' motion is the positions' (the tracked disks, the solved skeleton where none is
seen); each joint's steady drift is taken out of both, and a joint whose ring moves far less than its
disk over the clip (the ring reads background, not the mesh the joint moves) is left out. Their
correlation over the clip, with the mesh's flow delayed by `lag` frames, peaks at lag 0 on a faithful
video and at the shift on one whose skeleton layer runs ahead of (or behind) its mesh.

Shape legend (T frames, J drawn joints, L lags)
    frames     T H W 3   uint8 the video in the conditioning image's frame
    positions  T J 2     the skeleton layer's joints (pixels; NaN where unknown)
    flow       T-1 J 2   the mesh's median flow in each joint's ring, frame t -> t+1 (pixels)
    velocity   T-1 J 2   the joints' motion, frame t -> t+1 (pixels)
    corr       L         the normalised correlation of flow(t) and velocity(t + lag)
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np

SCALE = 0.5  # the flow is computed at half resolution (the rings are a few disk radii wide)
RING = (1.6, 3.0)  # the ring around a joint where its mesh is read, in disk radii
MIN_RING_PIXELS = 5  # a ring with fewer unmasked pixels gives no flow that frame
MIN_FOLLOW = 0.3  # a joint is read where its ring's flow adds up to this share of its disk's motion
MIN_MOVING_PX = 0.2  # joints moving less than this per frame (mean) leave nothing to judge: in step


@dataclass
class SyncResult:
    lags: np.ndarray  # L
    corr: np.ndarray  # L
    moving_px: float  # the mean |velocity| of the joints read (pixels per frame): how much there is to judge

    @property
    def at_zero(self) -> float:
        return float(self.corr[self.lags == 0][0])

    @property
    def best_lag(self) -> int:
        return int(self.lags[int(np.argmax(self.corr))])

    @property
    def lead(self) -> float:
        """How much better another lag explains the mesh's motion than lag 0: 0 when lag 0 is best, and
        when the joints barely move (nothing to judge). The correlation at lag 0 itself is no verdict: a
        thin limb or a fast small motion gives the flow little to follow even when in step."""
        if self.moving_px < MIN_MOVING_PX:
            return 0.0
        return float(self.corr.max() - self.at_zero)


def _demeaned(x: np.ndarray) -> np.ndarray:
    """x (T-1 J 2) less each joint's mean over the clip: a steady drift (the root travelling on) moves the
    mesh and the disks alike at every lag and says nothing about their timing."""
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # joints never known: all-NaN columns
        return x - np.nanmean(x, axis=0, keepdims=True)


def skeleton_mask(shape: tuple[int, int], pos: np.ndarray, parents: np.ndarray, radius: float) -> np.ndarray:
    """uint8 H W: 255 over the skeleton layer drawn at `pos` (J 2): disks a little wider than drawn, bones."""
    m = np.zeros(shape, np.uint8)
    disk = int(np.ceil(1.4 * radius))
    for j, (x, y) in enumerate(pos):
        if not np.isfinite(x) or not np.isfinite(y):
            continue
        cv2.circle(m, (int(round(x)), int(round(y))), disk, 255, -1)
        p = parents[j]
        if p >= 0 and np.all(np.isfinite(pos[p])):
            cv2.line(m, (int(round(x)), int(round(y))), (int(round(pos[p][0])), int(round(pos[p][1]))), 255, 5)
    return m


def without_skeleton(gray: np.ndarray, mask: np.ndarray, radius: float) -> np.ndarray:
    """gray (H W uint8) with the pixels under `mask` filled from the mesh around them (normalised box
    blurs): the flow then follows the mesh alone, not the opaque disks and bones drawn over it (DIS's
    patches would carry their motion into the rings around them)."""
    free = (mask == 0).astype(np.float32)
    k = 2 * int(np.ceil(2 * radius)) + 1
    num = cv2.blur(gray.astype(np.float32) * free, (k, k))
    den = cv2.blur(free, (k, k))
    fill = np.where(den > 1e-3, num / np.maximum(den, 1e-3), float(np.median(gray)))
    return np.where(mask > 0, fill, gray).round().clip(0, 255).astype(np.uint8)


def ring_mask(half: int, inner: float, outer: float) -> np.ndarray:
    """(2 half + 1, 2 half + 1) bool: the offsets from a centre pixel whose distance lies in [inner, outer]."""
    yy, xx = np.mgrid[-half : half + 1, -half : half + 1]
    dist = np.hypot(xx, yy)
    return (dist >= inner) & (dist <= outer)


def ring_flow(frames: np.ndarray, positions: np.ndarray, parents: np.ndarray, radius: float) -> np.ndarray:
    """flow T-1 J 2 (NaN where a ring has too few unmasked pixels), at SCALE, in full-resolution pixels."""
    pos, r = positions * SCALE, radius * SCALE
    small = [
        cv2.resize(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_AREA)
        for f in frames
    ]
    H, W = small[0].shape
    masks = [skeleton_mask((H, W), p, parents, r) for p in pos]
    small = [without_skeleton(g, m, r) for g, m in zip(small, masks, strict=True)]
    R = max(2, int(RING[1] * r))
    ring = ring_mask(R, RING[0] * r, RING[1] * r)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_FAST)
    out = np.full((len(frames) - 1, len(parents), 2), np.nan)
    for t in range(len(frames) - 1):
        flow = dis.calc(small[t], small[t + 1], None)
        free = (masks[t] == 0) & (masks[t + 1] == 0)
        for j, (x, y) in enumerate(pos[t]):
            if not np.isfinite(x) or not np.isfinite(y):
                continue
            xi, yi = int(round(x)), int(round(y))
            if yi - R < 0 or xi - R < 0 or yi + R >= H or xi + R >= W:
                continue
            sel = ring & free[yi - R : yi + R + 1, xi - R : xi + R + 1]
            if sel.sum() >= MIN_RING_PIXELS:
                out[t, j] = np.median(flow[yi - R : yi + R + 1, xi - R : xi + R + 1][sel], axis=0) / SCALE
    return out


def skeleton_mesh_sync(
    frames: np.ndarray, positions: np.ndarray, parents: np.ndarray, radius: float, max_lag: int = 10
) -> SyncResult:
    """The correlation of the mesh's flow around the joints with the joints' motion, at lags -max_lag..max_lag
    (at most a third of the clip's steps, so every lag compares two thirds of the clip or more)."""
    T = len(frames)
    reach = min(max_lag, (T - 1) // 3)
    lags = np.arange(-reach, reach + 1)
    flow = _demeaned(ring_flow(frames, positions, parents, radius))
    vel = _demeaned(np.diff(positions, axis=0))
    flow, vel = np.nan_to_num(flow), np.nan_to_num(vel)  # unknown steps count for nothing
    # a joint whose ring moves much less than its disk over the clip reads background, not the mesh it moves
    # (a hand swinging in front of the sky): its timing says nothing, whatever the lag
    reads = np.linalg.norm(flow, axis=-1).sum(0) >= MIN_FOLLOW * np.linalg.norm(vel, axis=-1).sum(0)
    flow, vel = flow[:, reads], vel[:, reads]
    corr = np.zeros(len(lags))
    for i, lag in enumerate(lags):
        a, b = (flow[: T - 1 - lag], vel[lag:]) if lag >= 0 else (flow[-lag:], vel[: T - 1 + lag])
        corr[i] = (a * b).sum() / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-9)
    moving = float(np.linalg.norm(vel, axis=-1).mean()) if vel.size else 0.0
    return SyncResult(lags, corr, moving)

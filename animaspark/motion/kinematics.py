"""Stage 3b (paper §3.3): per-joint in-plane rotations and root translation from 2D tracks.

Shape legend (T frames, J drawn joints)
    tracks      T J 2   pixels (x right, y down)
    base_px     J 2     the base pose's projected joints (render.json): the reference of every angle
    phi         T J     world in-plane rotation change of each joint since the base pose, radians,
                        counter-clockwise in the camera plane seen from the camera, i.e. about
                        n = right x up = -view_dir (the lift turns it into a world rotation)
    delta       T J     the paper's local angle: phi_j - phi_parent(j)
    root_px     T J 2   pixel displacement of each root joint since the base pose (zero elsewhere)

Which joint owns a bone (../shared/notes/lifting.md): in glTF a joint's rotation moves its children,
so the angle of the bone j -> child belongs to j. A joint with several children gets one angle that
best turns all its base bones onto the tracked ones: the weighted 2D Procrustes (Kabsch) angle
    phi_j = atan2(sum_c w_c cross(b0_c, b_c), sum_c w_c dot(b0_c, b_c)),
with w_c from visibility divided by |b0_c| so that each bone counts in proportion to its length.
Leaf joints keep their parent's world angle (local angle 0). Angles are taken in the camera plane
with y flipped up, so that a positive angle is a positive rotation about n.

Solvers (`kinematics.solver`): `direct` (alias `procrustes`) reads every angle off its own tracked
bones as above; `longest` the same with one child bone (ablation); `skeleton` fits the skeleton's 2D
forward kinematics to all disks at once with a robust loss and a temporal prior (solve2d.py), started
from `direct`: hidden joints are carried by their chain, short bones get their angle from the joints
beyond them. Every solver also returns `positions_px` (T J 2), the 2D skeleton its angles put
forward (forward kinematics from base_px), and `residual_px` (T J), its distance to each observed disk.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..errors import AnimaSparkError
from .solve2d import Skeleton2D, SolveConfig, solve_skeleton, x_from_angles

SOLVERS = ("direct", "procrustes", "longest", "skeleton")


@dataclass
class KinematicsConfig:
    sigma: float = 0.5  # direct/longest: Gaussian smoothing along time, in frames (0: none)
    # direct (= procrustes: all child bones) | longest (one child bone) | skeleton (solve2d.py). The
    # config (configs/kinematics/default.yaml) runs skeleton; the plain API keeps the exact readout.
    solver: str = "direct"
    min_bone_px: float = 3.0  # bones shorter than this in the base image carry no reliable angle
    fill: str = "interpolate"  # interpolate | hold: lost tracks between visible frames
    translate_root: bool = True
    estimated_weight: float = 0.25  # weight of positions the tracker estimated under an occluding disk
    # solver=skeleton (solve2d.SolveConfig): robust loss, priors per pixel of lever arm
    robust: str = "huber"  # huber | cauchy | l2
    robust_px: float = 2.0  # residual (px) where the robust loss starts to discount a disk
    smooth: float = 0.1  # angular acceleration prior
    velocity: float = 0.05  # angular velocity prior (holds a joint through gaps)
    local: float = 0.002  # local angle towards the base pose (a joint seen nowhere)
    rigid: float = 0.3  # sibling bones of one joint turning apart
    hidden_weight: float = 0.0  # weight of positions the tracker estimated but did not see
    hold: float = 0.01  # an angle no disk reaches for long is damped toward the base pose (solve2d.SolveConfig.hold)
    hold_after: int = 8  # ... after this many frames (ramped in over as many again)
    cover: float = 0.5  # weight keeping a covered joint under a disk seen that frame (solve2d.SolveConfig.cover)
    iterations: int = 5  # Gauss-Newton steps at most
    # skeleton: where more than this share of the seen bones are longer in the image than a rigid bone can be
    # (overlong_share), the tracks contradict the skeleton: the joints whose own disks lie more than a disk
    # radius off the fit in most frames are left out and the skeleton solved again, their angles then held
    # toward the base pose (contradicted_tracks; 0: off)
    max_overlong: float = 0.1
    extra: dict = field(default_factory=dict)


@dataclass
class Kinematics2D:
    """phi, delta (T, J); root_px (T, J, 2); filled (T, J) frames whose track was interpolated/held;
    angle_source (T, J): 0 measured, 1 from time interpolation, 2 inherited (leaf / no usable bone);
    bone (T, J): in-plane angle change of each joint's own bone (parent -> joint), NaN where the bone
    is too short in the image; the lift uses it for the children of branching joints;
    positions_px (T, J, 2): the solved 2D skeleton (forward kinematics of phi/bone/root_px from the
    base pose), pixels, x right y down; residual_px (T, J): its distance to each observed disk (NaN
    where the joint was not observed): a large one flags a disk the skeleton cannot reach (a swap)."""

    phi: np.ndarray
    delta: np.ndarray
    root_px: np.ndarray
    filled: np.ndarray
    angle_source: np.ndarray
    info: dict = field(default_factory=dict)
    bone: np.ndarray | None = None
    positions_px: np.ndarray | None = None
    residual_px: np.ndarray | None = None
    # (J,) joints whose tracks contradict the skeleton (solver=skeleton, contradicted_tracks): left out of the
    # solve and of the lift's evidence (trusted_tracks)
    contradicted: np.ndarray | None = None


def fill_tracks(tracks: np.ndarray, visible: np.ndarray, mode: str = "interpolate") -> tuple[np.ndarray, np.ndarray]:
    """Replace samples not marked `visible` (T J; here: seen or estimated by the tracker) by linear
    interpolation between the others (held at the ends). Returns (filled tracks T J 2, filled mask T J).
    A joint never known keeps NaN."""
    if mode not in ("interpolate", "hold"):
        raise AnimaSparkError("config", "kinematics.fill", f"expected interpolate or hold, got {mode!r}")
    T, J = visible.shape
    out = tracks.astype(np.float64).copy()
    vis = visible & np.all(np.isfinite(tracks), axis=-1)
    t = np.arange(T)
    for j in range(J):
        v = np.flatnonzero(vis[:, j])
        if len(v) == 0:
            out[:, j] = np.nan
            continue
        if len(v) == T:
            continue
        for k in range(2):
            if mode == "interpolate":
                out[:, j, k] = np.interp(t, v, tracks[v, j, k])
            else:
                idx = np.maximum.accumulate(np.where(vis[:, j], t, -1))
                idx = np.where(idx < 0, v[0], idx)
                out[:, j, k] = tracks[idx, j, k]
    return out, ~vis


def to_plane(v: np.ndarray) -> np.ndarray:
    """Pixel vectors (..., 2) with y down -> camera-plane vectors (..., 2) with y up."""
    return np.stack([v[..., 0], -v[..., 1]], axis=-1)


def solve_kinematics(
    tracks: np.ndarray,
    visible: np.ndarray,
    base_px: np.ndarray,
    parents: np.ndarray,
    cfg: KinematicsConfig | None = None,
    confidence: np.ndarray | None = None,
    estimated: np.ndarray | None = None,
    radius_px: float = 0.0,
    length_px: np.ndarray | None = None,
) -> Kinematics2D:
    """2D forward kinematics: see the module docstring for shapes and conventions.

    estimated (T, J): samples not seen but estimated by the tracker (a disk hidden under another);
    they are used as positions, with the weight `estimated_weight`, instead of being interpolated.
    radius_px: the disks' radius (solver=skeleton keeps a covered joint under a seen disk; 0: not).
    length_px (J,): each bone's 3D length in pixels (the longest its image can be; default: its base-image
    length), for the contradicted-tracks check (overlong_share)."""
    cfg = cfg or KinematicsConfig()
    if cfg.solver not in SOLVERS:
        raise AnimaSparkError(
            "config", "kinematics.solver", f"expected one of {', '.join(SOLVERS)}, got {cfg.solver!r}"
        )
    if cfg.sigma < 0:
        raise AnimaSparkError("config", "kinematics.sigma", f"expected >= 0, got {cfg.sigma}")
    for key in ("smooth", "velocity", "local", "rigid", "hidden_weight", "cover", "hold", "hold_after"):
        if not getattr(cfg, key) >= 0:
            raise AnimaSparkError("config", f"kinematics.{key}", f"expected >= 0, got {getattr(cfg, key)}")
    if not cfg.robust_px > 0 or cfg.iterations < 1:
        key, val = ("robust_px", cfg.robust_px) if not cfg.robust_px > 0 else ("iterations", cfg.iterations)
        raise AnimaSparkError("config", f"kinematics.{key}", f"expected > 0, got {val}")
    if cfg.solver == "skeleton":
        return _solve_skeleton(tracks, visible, base_px, parents, cfg, confidence, estimated, radius_px, length_px)
    kin = _solve_direct(tracks, visible, base_px, parents, cfg, confidence, estimated)
    sk = Skeleton2D.build(base_px, parents, cfg.min_bone_px)
    x = x_from_angles(sk, kin.phi, kin.bone, kin.root_px)
    kin.positions_px = _to_px(sk.fk(x))
    obs = (visible | _estimated(visible, estimated)) & np.isfinite(tracks).all(-1)
    kin.residual_px = np.where(obs, np.linalg.norm(kin.positions_px - tracks, axis=-1), np.nan)
    return kin


def _estimated(visible: np.ndarray, estimated: np.ndarray | None) -> np.ndarray:
    return np.zeros_like(visible) if estimated is None else (estimated & ~visible)


def _to_px(q: np.ndarray) -> np.ndarray:
    return np.stack([q[..., 0], -q[..., 1]], axis=-1)


def _solve_skeleton(
    tracks: np.ndarray,
    visible: np.ndarray,
    base_px: np.ndarray,
    parents: np.ndarray,
    cfg: KinematicsConfig,
    confidence: np.ndarray | None,
    estimated: np.ndarray | None,
    radius_px: float = 0.0,
    length_px: np.ndarray | None = None,
) -> Kinematics2D:
    """solver=skeleton: solve2d.solve_skeleton started from the unsmoothed direct solution."""
    T, J = visible.shape
    est = _estimated(visible, estimated)
    init = _solve_direct(tracks, visible, base_px, parents, replace(cfg, sigma=0.0), confidence, estimated)
    scfg = SolveConfig(
        robust=cfg.robust,
        robust_px=cfg.robust_px,
        smooth=cfg.smooth,
        velocity=cfg.velocity,
        local=cfg.local,
        rigid=cfg.rigid,
        hidden_weight=cfg.hidden_weight,
        cover=cfg.cover,
        hold=cfg.hold,
        hold_after=cfg.hold_after,
        min_bone_px=cfg.min_bone_px,
        iterations=cfg.iterations,
    )
    sk = Skeleton2D.build(base_px, parents, cfg.min_bone_px)
    w = np.ones((T, J)) if confidence is None else np.clip(confidence, 0.05, 1.0)
    w = np.where(visible, w, np.where(est, cfg.hidden_weight, 0.0))
    x0 = x_from_angles(sk, init.phi, init.bone, init.root_px)
    res = solve_skeleton(tracks, w, base_px, parents, x0, scfg, sk, est, radius_px)
    bad = np.zeros(J, bool)
    overlong = overlong_share(tracks, visible, base_px, parents, radius_px, length_px) if radius_px > 0 else 0.0
    if cfg.max_overlong > 0 and overlong > cfg.max_overlong:
        res, bad = contradicted_tracks(
            res,
            w,
            radius_px,
            lambda w2, out: solve_skeleton(
                tracks, w2, base_px, parents, _start_without(sk, init, out), scfg, sk, est & ~out[None], radius_px
            ),
        )
        w = np.where(bad[None], 0.0, w)
    source = np.full((T, J), 2, dtype=np.int8)  # leaves inherit their parent's rotation
    has = sk.col_phi >= 0
    source[:, has] = np.where(res.constrained[:, sk.col_phi[has]], 0, 1)
    phi = res.phi
    delta = phi - np.where(parents[None] >= 0, phi[:, np.maximum(parents, 0)], 0.0)
    root_px = res.root_px if cfg.translate_root else np.zeros_like(res.root_px)
    r = res.residual_px[np.isfinite(res.residual_px)]
    info = {
        "solver": "skeleton",
        "joints_never_visible": [int(j) for j in np.flatnonzero(~visible.any(0))],
        "filled_share": float(init.filled.mean()),
        "estimated_share": float(est.mean()),
        "measured_share": float((source == 0).mean()),
        "iterations": int(res.iterations),
        "residual_px_median": float(np.median(r)) if len(r) else float("nan"),
        "residual_px_p95": float(np.percentile(r, 95)) if len(r) else float("nan"),
        "outlier_share": float((res.irls[w > 0] < 0.5).mean()) if (w > 0).any() else 0.0,
        "held": held_joints(sk, res.unreached),
        "overlong_share": overlong,
        "contradicted_joints": [int(j) for j in np.flatnonzero(bad)],
    }
    return Kinematics2D(
        phi, delta, root_px, init.filled, source, info, res.bone, res.positions_px, res.residual_px, bad
    )


def trusted_tracks(visible: np.ndarray, estimated: np.ndarray | None, kin: Kinematics2D):
    """(visible, estimated) (T, J): the tracker's samples less those of the joints whose tracks contradict the
    skeleton (kin.contradicted): what the lift may read positions and lengths from."""
    est = np.zeros_like(visible) if estimated is None else estimated
    if kin.contradicted is None or not kin.contradicted.any():
        return visible, est
    return visible & ~kin.contradicted[None], est & ~kin.contradicted[None]


def _start_without(sk: Skeleton2D, init: Kinematics2D, out: np.ndarray) -> np.ndarray:
    """The solve's start from the direct solution with the joints `out` (J,) at their base pose (no angle
    change, no translation): nothing of their contradicted tracks is left to start from."""
    keep = ~out[None]
    bone = None if init.bone is None else np.where(keep, init.bone, 0.0)
    return x_from_angles(sk, np.where(keep, init.phi, 0.0), bone, np.where(keep[..., None], init.root_px, 0.0))


def overlong_share(
    tracks: np.ndarray,
    visible: np.ndarray,
    base_px: np.ndarray,
    parents: np.ndarray,
    radius_px: float,
    length_px: np.ndarray | None = None,
) -> float:
    """The share of bone-frames with both disks seen (T, J: tracks, visible) whose image length exceeds 1.5 x
    the longest the bone can show (length_px, J: its 3D length in pixels; default its base-image length,
    from base_px J 2) plus two disk radii: an orthographic image of a rigid bone is never longer than the
    bone (bones under two radii are left out). Foreshortening only shortens bones; disks the tracker
    swapped or followed onto other blobs lengthen them."""
    par = np.maximum(parents, 0)
    l0 = np.linalg.norm(base_px - base_px[par], axis=-1)
    if length_px is not None:
        l0 = np.maximum(l0, np.nan_to_num(np.asarray(length_px, dtype=np.float64)))
    both = visible & visible[:, par] & ((parents >= 0) & (l0 >= 2 * radius_px))[None]
    if not both.any():
        return 0.0
    length = np.linalg.norm(tracks - tracks[:, par], axis=-1)
    return float((both & (length > 1.5 * l0[None] + 2 * radius_px)).sum() / both.sum())


def contradicted_tracks(res, w: np.ndarray, max_px: float, solve, rounds: int = 3):
    """(the solve, (J,) bool: the joints left out) where the tracks contradict the skeleton (overlong_share):
    the joints whose own disks (w > 0, T J) lie farther than max_px from the fit in most frames they are
    seen are left out and the skeleton solved again (`solve(w, out)`: the weights with them zeroed, the
    joints out), up to `rounds` times: their angles, reached by no disk left, are damped toward the base
    pose (SolveConfig.hold) instead of following disks that are not theirs."""
    J = w.shape[1]
    out = np.zeros(J, bool)

    def seen_residual() -> np.ndarray:
        return np.where((w > 0) & ~out[None], res.residual_px, np.nan)

    for _ in range(rounds):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # joints never seen: all NaN
            med = np.nanmedian(seen_residual(), axis=0)
        bad = np.isfinite(med) & (med > max_px)
        if not bad.any():
            break
        out |= bad
        res = solve(np.where(out[None], 0.0, w), out)
    return res, out


def held_joints(sk: Skeleton2D, unreached: np.ndarray | None, share: float = 0.5) -> dict[int, float]:
    """{joint: share of frames 1.. its angle was held}: joints with children whose own angle no seen (or
    covered) disk reached in more than `share` of the frames after the first (lost, erased, never drawn
    apart): the priors kept them at, or damped them toward, their base pose."""
    if unreached is None or len(unreached) < 2:
        return {}
    out = {}
    for j in np.flatnonzero(sk.col_phi >= 0):
        h = float(unreached[1:, sk.col_phi[j]].mean())
        if h > share:
            out[int(j)] = round(h, 3)
    return out


def _solve_direct(
    tracks: np.ndarray,
    visible: np.ndarray,
    base_px: np.ndarray,
    parents: np.ndarray,
    cfg: KinematicsConfig,
    confidence: np.ndarray | None,
    estimated: np.ndarray | None,
) -> Kinematics2D:
    """solver=direct/longest: every angle read off its own tracked bones (the module docstring)."""
    T, J = visible.shape
    est = _estimated(visible, estimated)
    filled_tracks, filled = fill_tracks(tracks, visible | est, cfg.fill)
    w_t = np.ones((T, J)) if confidence is None else np.clip(confidence, 0.05, 1.0)
    w_t = np.where(est, cfg.estimated_weight, w_t)
    w_t = np.where(filled, 0.0, w_t)
    P = to_plane(filled_tracks)  # T J 2
    B = to_plane(base_px)  # J 2
    children: list[list[int]] = [[] for _ in range(J)]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    phi_own = np.full((T, J), np.nan)  # measured from the joint's own bones
    bone = np.full((T, J), np.nan)  # in-plane angle change of the bone parent(c) -> c, per child c
    for j in range(J):
        kids = [c for c in children[j] if np.linalg.norm(B[c] - B[j]) >= cfg.min_bone_px]
        if not kids:
            continue
        if cfg.solver == "longest":
            kids = [max(kids, key=lambda c: np.linalg.norm(B[c] - B[j]))]
        b0 = np.stack([B[c] - B[j] for c in kids])  # K 2
        b = np.stack([P[:, c] - P[:, j] for c in kids], axis=1)  # T K 2
        # bones carry weight when both ends were seen; 1/|b0| makes a bone count by its length
        w = np.stack([np.minimum(w_t[:, c], w_t[:, j]) for c in kids], axis=1) / np.linalg.norm(b0, axis=1)[None]
        w = np.where(np.isfinite(b).all(-1), w, 0.0)
        cross = b0[None, :, 0] * b[..., 1] - b0[None, :, 1] * b[..., 0]
        dot = (b0[None] * b).sum(-1)
        # a bone end never seen has NaN positions: weight 0 must drop it, not poison the sum
        s = np.where(w > 0, w * cross, 0.0).sum(1)
        c_ = np.where(w > 0, w * dot, 0.0).sum(1)
        # frames where no bone end was seen give weight 0: interpolated below, not measured
        meas = (w.sum(1) > 0) & np.isfinite(s) & np.isfinite(c_)
        phi_own[meas, j] = np.arctan2(s[meas], c_[meas])
        for k, c in enumerate(kids):
            mk = w[:, k] > 0
            bone[mk, c] = np.arctan2(cross[mk, k], dot[mk, k])
    # unwrap measured angles over time and fill unmeasured frames by interpolation
    source = np.zeros((T, J), dtype=np.int8)
    unmeasured = _unwrap_fill(phi_own)
    source[unmeasured & np.isfinite(phi_own)] = 1
    _unwrap_fill(bone)
    # joints without usable bones inherit their parent's world angle (local angle 0)
    phi = phi_own.copy()
    order = topological(parents)
    for j in order:
        if np.all(np.isnan(phi[:, j])):
            p = parents[j]
            phi[:, j] = phi[:, p] if p >= 0 else 0.0
            source[:, j] = 2
    if cfg.sigma > 0:
        phi = gaussian_filter1d(phi, cfg.sigma, axis=0, mode="nearest")
        has = np.isfinite(bone).all(0)
        bone[:, has] = gaussian_filter1d(bone[:, has], cfg.sigma, axis=0, mode="nearest")
    delta = phi - np.where(parents[None] >= 0, phi[:, np.maximum(parents, 0)], 0.0)
    root_px = np.zeros((T, J, 2))
    if cfg.translate_root:
        for r in np.flatnonzero(parents < 0):
            if np.all(np.isfinite(filled_tracks[:, r])):
                d = filled_tracks[:, r] - base_px[r][None]
                root_px[:, r] = gaussian_filter1d(d, cfg.sigma, axis=0, mode="nearest") if cfg.sigma > 0 else d
    info = {
        "solver": cfg.solver,
        "joints_never_visible": [int(j) for j in np.flatnonzero(~visible.any(0))],
        "filled_share": float(filled.mean()),
        "estimated_share": float(est.mean()),
        "measured_share": float((source == 0).mean()),
    }
    return Kinematics2D(phi, delta, root_px, filled, source, info, bone)


def _unwrap_fill(a: np.ndarray) -> np.ndarray:
    """In place, per column of (T, J): unwrap the measured (finite) angles over time, starting on the
    branch nearest 0 (the base pose), and interpolate the unmeasured frames. Returns the mask of
    frames that were not measured."""
    T = a.shape[0]
    t = np.arange(T)
    unmeasured = ~np.isfinite(a)
    for j in range(a.shape[1]):
        m = ~unmeasured[:, j]
        if m.any():
            vals = np.unwrap(a[m, j])
            vals -= 2 * np.pi * np.round(vals[0] / (2 * np.pi))
            a[:, j] = np.interp(t, np.flatnonzero(m), vals)
    return unmeasured


def topological(parents: np.ndarray) -> list[int]:
    """Joint indices ordered parents first (by depth in the tree; stable within a depth)."""
    depth = np.zeros(len(parents), dtype=int)
    for j in range(len(parents)):
        p = parents[j]
        while p >= 0:
            depth[j] += 1
            p = parents[p]
    return [int(j) for j in np.argsort(depth, kind="stable")]


def rotation_matrices_2d(kin: Kinematics2D, alpha: float) -> np.ndarray:
    """The paper's M_2D (J, T, 3, 3): local rotation R(delta) and, for roots, translation alpha * d
    in the camera plane (x right, y up)."""
    T, J = kin.delta.shape
    m = np.zeros((J, T, 3, 3))
    c, s = np.cos(kin.delta.T), np.sin(kin.delta.T)
    m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1] = c, -s, s, c
    m[..., :2, 2] = alpha * to_plane(kin.root_px).transpose(1, 0, 2)
    m[..., 2, 2] = 1.0
    return m

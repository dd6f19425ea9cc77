"""Stage 4a (paper §3.4): lift the in-plane rotations to 3D rotations about the camera's view axis.

Shape legend (T frames, J drawn joints, Nn all nodes)
    base_local  Nn 4 4    local transforms of the base pose (what frame 0 shows)
    phi         T J       world in-plane angle change of each drawn joint (kinematics.py)
    root_px     T J 2     pixel displacement of root joints
    local       T Nn 4 4  animated local transforms of every node
    M           J T 4 4   the paper's output: local transforms of the drawn joints

Frames (../shared/notes/lifting.md): with n = right x up (the camera plane's normal towards the camera,
the axis about which a counter-clockwise image angle turns) and W0_p the base world rotation of a
node's parent (every ancestor, armature nodes included, scale removed), the target world rotation
of node k is R_n(phi_k) W0_k, so its local rotation is

    L_k(t) = R_{a_p}(phi_k - phi_p) L0_k,   a_p = W0_p^T n   (n in the parent's base frame).

Every node takes the angle of its nearest drawn ancestor-or-self (undrawn helpers follow rigidly);
translations stay as in the base pose, except drawn roots, which move by alpha x the tracked pixel
displacement along the camera's right and up (the component along the view axis is kept).

mode (LiftConfig.mode, ../shared/notes/depth_lift.md, depth.py):
    planar  the above (the paper's lift; kept for ablations).
    depth   every bone's 3D vector from the solved 2D skeleton (positions_px, T J 2): its in-plane
            part measured, its view-axis part sqrt(L^2 - |uv|^2) from its base-pose length L, the sign
            by continuity from the base pose (depth.signed_depth).
    auto    per bone and frame, depth only where the image shows clear foreshortening of a rigid bone
            long enough in pixels (depth.auto_choice), the planar bone elsewhere; bones whose length
            varies (in the rig's own clips, or above the 3D length in the video) move by translation
            of their node: their in-plane part measured, their base depth kept, their subtrees solved
            again in 2D with them free (_translated_solve).
In both, roots and translated joints sit on their measured disks where those lie within reach of the
planar solve (_lost_disks), depth bones hang from them by their measured in-plane parts, and the
other joints keep the planar solve's in-plane positions (_positions).
Each drawn joint j then gets a world rotation change Q_j = R_j Q_p: the parent's, followed by the
rotation carrying the parent-turned base bones onto their new 3D vectors (the minimal rotation for
one child bone, weighted Kabsch for several, pulled towards no extra turn where they cannot fix it).
Node world transforms are (Q_a W0_n, X_a + Q_a (x0_n - x0_a)) for a its nearest drawn ancestor-or-self
(X: the chained 3D joint positions) and the local transforms follow as W_parent^-1 W_n: rotations
only where bones are rigid, a translation where a node must move off its parent's frame (stretchy
bones, the children of branching joints that one rotation cannot all reach).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..assets.rig import Rig
from ..assets.transforms import axis_angle_to_mat, rotation_part
from ..errors import AnimaSparkError
from ..render.camera import Camera
from . import depth as dp
from .kinematics import fill_tracks, topological
from .solve2d import Skeleton2D, SolveConfig, solve_skeleton, x_from_angles

LIFT_MODES = ("planar", "depth", "auto")
# Gauss-Newton steps of the second 2D solve (depth/auto, translated bones free): it starts from the
# first solve's angles; on the wide round trip 2 steps recover what 5 do (within 0.001), at 2/5 the time
SECOND_SOLVE_ITERATIONS = 2
# a root or translated joint whose disk is seen in fewer frames than this share has too little evidence to
# be placed by it (a swapped or lost disk seen now and then would carry its error over the whole clip,
# interpolated): it keeps the planar solve's position, which fits every disk at once
MIN_SEEN_SHARE = 0.5


@dataclass
class LiftConfig:
    translate_root: bool = True
    # A branching joint (hips: spine and thighs) has one rotation for several bones; with
    # branch_offsets each of its children also turns its offset (its local translation) about the
    # view axis by the rest of its own bone's angle, so every bone reaches its measured angle with
    # its length kept. Off: the paper's rotation-only solution.
    branch_offsets: bool = True
    mode: str = "planar"  # planar | depth | auto (module docstring)
    # auto: bones whose 3D length varies by more than this share over the rig's own clips are not
    # rigid (translation/scale channels, IK targets under the root): they move by translation
    rig_stretch: float = 0.005
    translate_stretch: float = 0.05  # ... and by more than this share: they move by translation
    min_px: float = 8.0  # auto: shorter bones (3D length in pixels) stay planar
    margin: float = 0.02  # auto: depth where the image length moved by > margin + k_noise * noise (of L)
    k_noise: float = 2.0
    stretch: float = 0.06  # auto: image length above (1 + stretch) x the 3D length: not rigid
    drift_share: float = 0.5  # auto: the safety rule (depth.AutoRule)
    # auto: the least tracking noise assumed per joint (pixels): the centre accuracy of a disk in a
    # compressed frame; the measured noise (second differences) misses smooth errors such as H.264's
    noise_px: float = 0.5
    # auto: joints noisier than this (pixels) carry no depth and no translation; 0: off (the default:
    # the noise estimate also sees fast motion, and the benchmark lost more than it gained with it)
    max_noise_px: float = 0.0
    # the tracker's covered samples as depth-order hints for the sign (lift(covered=...)); off by
    # default: in colour-drifted video a tracker also marks disks it lost as covered
    depth_order: bool = False
    extra: dict = field(default_factory=dict)

    def rule(self) -> dp.AutoRule:
        return dp.AutoRule(
            min_px=self.min_px,
            margin=self.margin,
            k_noise=self.k_noise,
            stretch=self.stretch,
            drift_share=self.drift_share,
        )


@dataclass
class LiftResult:
    """local (T, Nn, 4, 4) for every node; M (J, T, 4, 4) for the drawn joints; nodes: node index of
    each drawn joint; rotated_nodes / translated_nodes: the nodes whose channels change; info: what the
    lift did (mode, share of bone-frames lifted from foreshortening, bones held planar and why)."""

    local: np.ndarray
    M: np.ndarray
    nodes: np.ndarray
    rotated_nodes: list[int]
    translated_nodes: list[int]
    info: dict = field(default_factory=dict)


def node_angles(rig: Rig, joints: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """(T, Nn): each node's world angle, that of its nearest drawn ancestor-or-self joint (0 if none)."""
    T = phi.shape[0]
    nn = len(rig.node_names)
    of_node = -np.ones(nn, dtype=np.int64)
    of_node[rig.joint_nodes[joints]] = np.arange(len(joints))
    out = np.zeros((T, nn))
    for n in rig.order:
        if of_node[n] >= 0:
            out[:, n] = phi[:, of_node[n]]
        elif rig.node_parent[n] >= 0:
            out[:, n] = out[:, rig.node_parent[n]]
    return out


def lift(
    rig: Rig,
    base_local: np.ndarray,
    camera: Camera,
    joints: np.ndarray,
    parents: np.ndarray,
    phi: np.ndarray,
    root_px: np.ndarray,
    cfg: LiftConfig | None = None,
    bone: np.ndarray | None = None,
    positions_px: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    names: list[str] | None = None,
    covered: np.ndarray | None = None,
    radius_px: float = 0.0,
    exclude_clip: str = "",
    confidence: np.ndarray | None = None,
) -> LiftResult:
    """See the module docstring. joints: (J,) rig joint indices of the drawn skeleton, parents (J,);
    bone: (T, J) per-bone angle changes (kinematics), used with cfg.branch_offsets; positions_px
    (T, J, 2): the measured 2D joints in pixels (x right, y down; `measured_positions`), needed by
    modes depth and auto; valid (T, J): samples that were measured (auto's evidence); names: joint
    names for the report; covered (T, J): samples the tracker saw covered by another disk (its
    `estimated`), with radius_px the disks' radius: where a bone's two disks overlap and one covers
    the other, the covered end is the farther (the renderer draws far-to-near), a hint for the sign.
    exclude_clip: the rig clip a reference video was rendered from; auto's table of the bones the rig's
    clips stretch leaves it out (nothing after the video may read the motion the video shows).
    confidence (T, J): the tracker's, weighing the disks in the second 2D solve (as kinematics does)."""
    cfg = cfg or LiftConfig()
    if cfg.mode not in LIFT_MODES:
        raise AnimaSparkError("config", "lift.mode", f"expected one of {', '.join(LIFT_MODES)}, got {cfg.mode!r}")
    res = _planar(rig, base_local, camera, joints, parents, phi, root_px, cfg, bone)
    if cfg.mode == "planar":
        res.info = {"mode": "planar"}
        return res
    if positions_px is None:
        raise AnimaSparkError("config", "lift.mode", f"mode {cfg.mode} needs the solved 2D joint positions")
    return _depth_lift(
        rig,
        base_local,
        camera,
        joints,
        parents,
        phi,
        res,
        cfg,
        positions_px,
        valid,
        names,
        covered,
        radius_px,
        exclude_clip,
        bone,
        root_px,
        confidence,
    )


def _planar(
    rig: Rig,
    base_local: np.ndarray,
    camera: Camera,
    joints: np.ndarray,
    parents: np.ndarray,
    phi: np.ndarray,
    root_px: np.ndarray,
    cfg: LiftConfig,
    bone: np.ndarray | None,
) -> LiftResult:
    T = phi.shape[0]
    n_axis = np.cross(camera.right, camera.up)
    n_axis /= np.linalg.norm(n_axis)
    base_world = rig.world(base_local)
    R0 = rotation_part(base_world)  # Nn 3 3
    ang = node_angles(rig, joints, phi)
    local = np.repeat(base_local[None], T, axis=0).copy()
    rotated = []
    for n in range(len(rig.node_names)):
        p = rig.node_parent[n]
        d = ang[:, n] - (ang[:, p] if p >= 0 else 0.0)
        if not np.any(np.abs(d) > 1e-12):
            continue
        a_p = R0[p].T @ n_axis if p >= 0 else n_axis
        rot = axis_angle_to_mat(np.broadcast_to(a_p, (T, 3)), d)  # T 3 3
        local[:, n, :3, :3] = rot @ base_local[n, :3, :3]
        rotated.append(n)
    translated = []
    if cfg.branch_offsets and bone is not None:
        nkids = np.bincount(parents[parents >= 0], minlength=len(joints))
        for c in np.flatnonzero(parents >= 0):
            p = parents[c]
            if nkids[p] < 2 or not np.all(np.isfinite(bone[:, c])):
                continue
            node, pnode = int(rig.joint_nodes[joints[c]]), int(rig.joint_nodes[joints[p]])
            if rig.node_parent[node] != pnode:
                continue  # an undrawn node sits between them: leave the offset alone
            d = bone[:, c] - phi[:, p]
            if not np.any(np.abs(d) > 1e-9):
                continue
            a_p = R0[pnode].T @ n_axis
            rot = axis_angle_to_mat(np.broadcast_to(a_p, (T, 3)), d)
            local[:, node, :3, 3] = rot @ base_local[node, :3, 3]
            translated.append(node)
    if cfg.translate_root:
        for j in np.flatnonzero(parents < 0):
            if not np.any(root_px[:, j]):
                continue
            node = int(rig.joint_nodes[joints[j]])
            dworld = camera.pixel_delta_to_world(root_px[:, j])  # T 3, in the camera plane
            p = rig.node_parent[node]
            lin = base_world[p, :3, :3] if p >= 0 else np.eye(3)
            local[:, node, :3, 3] = base_local[node, :3, 3][None] + dworld @ np.linalg.inv(lin).T
            translated.append(node)
    nodes = rig.joint_nodes[joints]
    M = local[:, nodes].transpose(1, 0, 2, 3).copy()
    return LiftResult(local, M, nodes, rotated, translated)


def measured_positions(
    tracks: np.ndarray, visible: np.ndarray, estimated: np.ndarray | None = None, sigma: float = 0.0
) -> np.ndarray:
    """(T, J, 2) pixels: the tracked disk centres, gaps filled by interpolation, smoothed over time by
    sigma frames (0, the default: none): what modes depth/auto read bone lengths from. (kinematics'
    positions_px are forward kinematics of the solved angles with the base image's bone lengths: they
    carry no foreshortening.) Unsmoothed on purpose: on the wide round trip half a frame of smoothing
    cost more in fast motion (jumps) than it saved in tracking noise, with both trackers."""
    seen = visible if estimated is None else (visible | estimated)
    pos, _ = fill_tracks(tracks, seen)
    ok = np.isfinite(pos).all(axis=(0, 2))
    if sigma > 0 and ok.any():
        pos[:, ok] = gaussian_filter1d(pos[:, ok], sigma, axis=0, mode="nearest")
    return pos


def _owner(rig: Rig, joints: np.ndarray) -> np.ndarray:
    """(Nn,): each node's nearest drawn ancestor-or-self (index into joints), -1 for none."""
    of_node = -np.ones(len(rig.node_names), dtype=np.int64)
    of_node[rig.joint_nodes[joints]] = np.arange(len(joints))
    out = -np.ones(len(rig.node_names), dtype=np.int64)
    for n in rig.order:
        p = rig.node_parent[n]
        out[n] = of_node[n] if of_node[n] >= 0 else (out[p] if p >= 0 else -1)
    return out


def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T, 3, 3): the smallest rotations turning directions a (T, 3) onto b (T, 3) (identity where either
    vanishes; a half turn about an axis normal to a where they are opposite)."""
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    ok = (na > 1e-12) & (nb > 1e-12)
    a = a / np.where(ok, na, 1.0)[:, None]
    b = b / np.where(ok, nb, 1.0)[:, None]
    ax = np.cross(a, b)
    s = np.linalg.norm(ax, axis=-1)
    c = np.clip((a * b).sum(-1), -1.0, 1.0)
    ang = np.arctan2(s, c)
    other = np.cross(a, np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0, 0]], [[0.0, 1, 0]]))
    ax = np.where((s > 1e-9)[:, None], ax, other)
    ang = np.where(ok & ((s > 1e-9) | (c < 0)), ang, 0.0)
    return axis_angle_to_mat(ax / np.linalg.norm(ax, axis=-1, keepdims=True), ang)


def _kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray, prior: float) -> np.ndarray:
    """(T, 3, 3): the rotation R minimising sum_k w_k |R src_k - dst_k|^2 + prior |R - I|^2 over
    src, dst (T, K, 3), w (T, K)."""
    m = np.einsum("tk,tki,tkj->tij", w, dst, src) + prior[:, None, None] * np.eye(3)
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    return u @ vt


def _translated_solve(
    px: np.ndarray,
    seen: np.ndarray,
    camera: Camera,
    x0: np.ndarray,
    parents: np.ndarray,
    cut: np.ndarray,
    phi: np.ndarray,
    bone: np.ndarray | None,
    root_px: np.ndarray,
    planar_pos: np.ndarray,
    n: np.ndarray,
    confidence: np.ndarray | None = None,
    covered: np.ndarray | None = None,
    radius_px: float = 0.0,
) -> np.ndarray:
    """(T, J, 3): the planar lift's joints, those of the translated bones' (cut, J) subtrees with their
    in-plane positions from the 2D skeleton solve run again with those bones free: each becomes a
    root of its own subtree, placed by its disk, so the solve no longer bends the bones around it to
    fake the translation."""
    # only the translated subtrees are solved again (and take the new solve): the rest of the skeleton
    # would lose the bones that held its joints (a root left with a few IK feet turns with their disks)
    below = cut.copy()
    for j in topological(parents):
        if parents[j] >= 0:
            below[j] |= below[parents[j]]
    idx = np.flatnonzero(below)
    remap = -np.ones(len(parents), dtype=np.int64)
    remap[idx] = np.arange(len(idx))
    sub = np.where(cut[idx], -1, remap[np.maximum(parents[idx], 0)])
    base_px = camera.project(x0[idx])[0]
    sk = Skeleton2D.build(base_px, sub)
    rpx = np.zeros((len(px), len(idx), 2))
    rpx[:, cut[idx]] = np.nan_to_num(px[:, idx][:, cut[idx]] - base_px[cut[idx]])
    ok = seen[:, idx]
    cov = None if covered is None else covered[:, idx] & ~ok
    obs = np.where((ok | (False if cov is None else cov))[..., None], px[:, idx], np.nan)
    w = ok.astype(np.float64)
    if confidence is not None:  # as kinematics weighs the disks
        w *= np.clip(np.nan_to_num(confidence[:, idx]), 0.05, 1.0)
    x_init = x_from_angles(sk, phi[:, idx], None if bone is None else bone[:, idx], rpx)
    sol = solve_skeleton(
        obs, w, base_px, sub, x_init, SolveConfig(iterations=SECOND_SOLVE_ITERATIONS), sk, cov, radius_px
    )
    q = x0[idx][None] + camera.pixel_delta_to_world(sol.positions_px - base_px[None])
    q -= (q @ n)[..., None] * n
    out = planar_pos.copy()
    out[:, idx] = q + (planar_pos[:, idx] @ n)[..., None] * n
    return out


def _positions(
    x0: np.ndarray,
    px: np.ndarray,
    seen: np.ndarray,
    camera: Camera,
    parents: np.ndarray,
    planar_pos: np.ndarray,
    bones: np.ndarray,
    deep: np.ndarray,
    stretchy: np.ndarray,
    n: np.ndarray,
    planar0: np.ndarray,
) -> np.ndarray:
    """(T, J, 3) world joint positions of the depth lift. Along the view axis n every joint is its
    parent's depth plus its bone's (bones, T J 3). In the image plane:
      - roots and translated bones (stretchy, J) sit where their disks were measured (px, T J 2):
        the 2D solve keeps every bone at its base-image length, so where the clip translates a bone
        (a hip bobbing off the root, IK feet) it moves the root and bends the bones near it to fit;
        the planar lift's positions there are a compromise the measured disks do not need;
      - a depth bone (deep, T J) and every joint below one: parent + the bone's measured in-plane part;
      - every other joint: where the planar lift puts it (its solve fits all the disks at once, a
        better planar estimate than any single bone's measured direction).
    Where a root's or translated bone's disk was not seen (seen, T J: hidden, or out of reach of the
    planar lift's position), it keeps the planar lift's position (planar0, T J 3: the first, rigid
    solve's; planar_pos may be the translated solve's) plus the offset to the measured one
    interpolated from the frames where it was seen (seen in under MIN_SEEN_SHARE of the frames: the planar
    lift's, as a disk seen now and then, swapped or lost, would carry its error over the whole clip)."""
    T, J = deep.shape
    meas = x0[None] + camera.pixel_delta_to_world(px - px[:1])  # T J 3: in plane, base depth
    t = np.arange(T)
    for j in np.flatnonzero((parents < 0) | stretchy):
        ok = seen[:, j] & np.isfinite(meas[:, j]).all(-1)
        if ok.all():
            continue
        off = meas[:, j] - planar0[:, j]
        meas[:, j] = planar0[:, j]
        if ok.any() and ok.mean() >= MIN_SEEN_SHARE:
            meas[:, j] += np.stack([np.interp(t, t[ok], off[ok, k]) for k in range(3)], -1)

    def plane(v: np.ndarray) -> np.ndarray:
        return v - (v @ n)[..., None] * n

    X = planar_pos.copy()
    below = np.zeros((T, J), bool)  # a depth bone on the way from the root
    for j in topological(parents):
        p = parents[j]
        if p < 0:
            if np.isfinite(meas[:, j]).all():
                X[:, j] = meas[:, j]
            continue
        below[:, j] = below[:, p] | deep[:, j]
        depth = (X[:, p] @ n + bones[:, j] @ n)[:, None] * n
        own = plane(meas[:, j] if stretchy[j] and np.isfinite(meas[:, j]).all() else planar_pos[:, j]) + depth
        chained = X[:, p] + bones[:, j]
        use_own = ~below[:, j] | (stretchy[j] & ~below[:, p])
        X[:, j] = np.where(use_own[:, None], own, chained)
    return X


def _lost_disks(
    px: np.ndarray,
    x0: np.ndarray,
    planar_pos: np.ndarray,
    camera: Camera,
    parents: np.ndarray,
    rs: np.ndarray,
    stretchy: np.ndarray,
    length: np.ndarray,
    radius_px: float,
    anchors: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """px (T, J, 2) with the samples of roots and translated joints (stretchy, J) whose disk lies out of
    reach of the planar lift's joint (planar_pos, T J 3) refilled by interpolation in time, and (T, J)
    bool: those samples. These disks place joints directly (_positions) and every bone hanging from
    them reads its length off them; the planar solve's robust fit is the reference. Reach (world
    units): two disk radii, plus the translations the rig's clips show on the way (rs x length: their
    bones' length range), plus for a root half its longest bone (the rigid solve shifts a root that
    far to fit foreshortened children); farther, the tracker lost or swapped the disk. Roots without
    bones are left alone. anchors (depth.rig_anchors): a translated joint's disk is also lost where it
    lies farther from its anchor joint's disk than the rig's clips ever take the two apart (a swapped
    IK target far from the leg it drives)."""
    T, J = px.shape[:2]
    margin = 2.0 * max(radius_px, 4.0) * camera.alpha
    reach = np.where(parents < 0, margin, 0.0)
    for c in np.flatnonzero(parents >= 0):
        if parents[parents[c]] < 0:
            extra = rs[c] * length[c] if stretchy[c] else 0.0
            reach[parents[c]] = max(reach[parents[c]], margin + 0.5 * length[c] + extra)
    for j in topological(parents):
        if parents[j] >= 0 and stretchy[j]:
            reach[j] = reach[parents[j]] + rs[j] * length[j] + margin
    # a root with no bones (an IK target) has nothing the solve fits it against but its own disk,
    # smoothed: no reference to call its disk lost by
    placed = ((parents < 0) & np.isin(np.arange(J), parents)) | stretchy
    d = x0[None] + camera.pixel_delta_to_world(px - px[:1]) - planar_pos
    n = np.cross(camera.right, camera.up)
    n /= np.linalg.norm(n)
    gap = np.linalg.norm(d - (d @ n)[..., None] * n, axis=-1)
    lost = placed[None] & np.isfinite(gap) & (gap > reach[None])
    if anchors is not None:  # a translated joint's disk farther from its anchor's than the rig's clips go
        anchor, far = anchors
        for c in np.flatnonzero(stretchy & (anchor >= 0)):
            span = np.linalg.norm(camera.pixel_delta_to_world(px[:, c] - px[:, anchor[c]]), axis=-1)
            lost[:, c] |= np.isfinite(span) & (span > far[c] + margin)
    out = px.copy()
    t = np.arange(T)
    for j in np.flatnonzero(lost.any(0)):
        keep = np.isfinite(px[:, j]).all(-1) & ~lost[:, j]
        if keep.sum() < 2:
            continue
        for k in range(2):
            out[lost[:, j], j, k] = np.interp(t[lost[:, j]], t[keep], px[keep, j, k])
    return out, lost


@dataclass(eq=False)
class _BaseBones:
    """The drawn skeleton's base pose as the depth lift reads it (J drawn joints, world units)."""

    parents: np.ndarray  # J
    par: np.ndarray  # J: each joint's parent, 0 for roots (index only: roots' bones are zeroed)
    x0: np.ndarray  # J 3: base-pose joint positions
    b0: np.ndarray  # J 3: base-pose bone vectors (0 at roots)
    length: np.ndarray  # J: their lengths
    n: np.ndarray  # 3: the view axis, right x up (towards the camera)
    names: list[str]  # J: for the report


def _base_bones(camera: Camera, x0: np.ndarray, parents: np.ndarray, names: list[str]) -> _BaseBones:
    n_axis = np.cross(camera.right, camera.up)
    n_axis /= np.linalg.norm(n_axis)
    par = np.maximum(parents, 0)
    b0 = x0 - x0[par]
    b0[parents < 0] = 0.0
    return _BaseBones(parents, par, x0, b0, np.linalg.norm(b0, axis=-1), n_axis, names)


def _depth_lift(
    rig: Rig,
    base_local: np.ndarray,
    camera: Camera,
    joints: np.ndarray,
    parents: np.ndarray,
    phi: np.ndarray,
    planar: LiftResult,
    cfg: LiftConfig,
    positions_px: np.ndarray,
    valid: np.ndarray | None,
    names: list[str] | None,
    covered: np.ndarray | None = None,
    radius_px: float = 0.0,
    exclude_clip: str = "",
    bone: np.ndarray | None = None,
    root_px: np.ndarray | None = None,
    confidence: np.ndarray | None = None,
) -> LiftResult:
    """Modes depth and auto (module docstring): the bones' 3D vectors from the measured disks, the joint
    rotations that carry the base bones onto them, the nodes' local transforms; `planar` where none moves."""
    J = phi.shape[1]
    base_world = rig.world(base_local)
    nodes = rig.joint_nodes[joints]
    sk = _base_bones(camera, base_world[nodes, :3, 3], parents, names or [str(j) for j in range(J)])
    x0, par, b0, length, n_axis = sk.x0, sk.par, sk.b0, sk.length, sk.n
    px = np.asarray(positions_px, dtype=np.float64)
    planar_world = rig.world(planar.local)  # T Nn 4 4
    planar_pos = rig.joint_positions(planar_world)[:, joints]
    auto = cfg.mode == "auto"
    rs = dp.rig_stretch(rig, joints, parents, exclude=exclude_clip) if auto and rig.clips else np.zeros(J)
    anchors = dp.rig_anchors(rig, joints, exclude=exclude_clip) if auto and rig.clips else None
    px, lost = _lost_disks(
        px, x0, planar_pos, camera, parents, rs, rs > cfg.translate_stretch, length, radius_px, anchors
    )
    if valid is not None:
        valid = valid & ~lost
    uv, known, seen, valid, sig, noise, hint, hints = _bone_evidence(sk, px, valid, camera, cfg, covered, radius_px)
    bd, guess = dp.bone_vectors(uv, b0, n_axis, length, hint=hint, noise=noise * length)
    bp = planar_pos - planar_pos[:, par]
    info: dict = {"mode": cfg.mode, "disks_lost": int(lost.sum())}
    if hint is not None:
        info["depth_order_hints"] = hints
    w, stretchy = _bone_weights(sk, uv, valid, known, seen, guess, rs, sig, noise, camera, cfg, info)
    # the 2D solve keeps every bone at its base-image length: where the clip translates one (a hip
    # bobbing off the root, IK feet), it moves the root and bends the bones around it to fit. Solved
    # again with those bones free, their subtrees' planar bones come from a solve that does not have
    # to fake the translation.
    cut = stretchy.copy()
    planar0 = planar_pos
    if cut.any() and root_px is not None:
        planar_pos = _translated_solve(
            px, seen, camera, x0, parents, cut, phi, bone, root_px, planar_pos, n_axis, confidence, covered, radius_px
        )
        bp = planar_pos - planar_pos[:, par]
        info["solved_again"] = [sk.names[j] for j in np.flatnonzero(cut)]
    bones = dp.mix(bd, bp, w, length)
    bones[:, stretchy] = uv[:, stretchy] + (b0[stretchy] @ n_axis)[None, :, None] * n_axis
    lifted = (w > 0) | stretchy[None]
    if "solved_again" in info:
        lifted |= (parents >= 0)[None]  # every bone's rotation follows the new solve
    info["depth_share"] = float((w > 0)[:, parents >= 0].mean()) if (parents >= 0).any() else 0.0
    if not lifted.any():
        planar.info = info
        return planar
    X = _positions(
        x0, px, seen, camera, parents, planar_pos, bones, (w > 0) & ~stretchy[None], stretchy, n_axis, planar0
    )
    Q = _joint_rotations(sk, phi, bones, lifted, stretchy)
    own = _owner(rig, joints)
    world = _node_worlds(rig, own, base_world, planar_world, x0, Q, X)
    return _node_locals(rig, base_local, planar, planar_world, world, nodes, own, x0, info)


def _bone_evidence(
    sk: _BaseBones,
    px: np.ndarray,
    valid: np.ndarray | None,
    camera: Camera,
    cfg: LiftConfig,
    covered: np.ndarray | None,
    radius_px: float,
):
    """What the measured disks px (T, J, 2) say of each bone: its in-plane vector uv (T, J, 3, world;
    gaps interpolated), known (T, J): both ends ever seen, seen (T, J): the disk itself, valid (T, J):
    both ends measured, the position noise sig (J, pixels) and that of the length noise (J, share of
    it), the depth-order hint (T, J; None when off) and the number of its hints."""
    T = px.shape[0]
    parents, par, length = sk.parents, sk.par, sk.length
    uv = camera.pixel_delta_to_world(px - px[:, par])  # T J 3
    uv[:, parents < 0] = 0.0
    known = np.isfinite(uv).all(-1)  # T J: both ends ever seen
    uv = np.where(known[..., None], uv, 0.0)
    seen = np.isfinite(px).all(-1) if valid is None else valid & np.isfinite(px).all(-1)  # T J: the disk itself
    valid = known if valid is None else (valid & valid[:, par] & known)
    sig = dp.track_noise_px(px, cfg.noise_px)  # J: position noise, pixels
    noise = np.sqrt(sig**2 + sig[par] ** 2) / np.maximum(length / camera.alpha, 1e-9)  # J: of the length
    hint, hints = None, 0
    if covered is not None and radius_px > 0 and cfg.depth_order:
        hint = dp.overlap_hint(px, covered, parents, radius_px)
        hints = int((hint != 0).sum())
    # frames where a bone's ends were not seen carry no evidence of its length: the sign's continuity
    # (and depth mode) read it interpolated from the frames around them instead
    t = np.arange(T)
    for j in np.flatnonzero((parents >= 0) & valid.any(0) & ~valid.all(0)):
        ok = valid[:, j]
        for k in range(3):
            uv[~ok, j, k] = np.interp(t[~ok], t[ok], uv[ok, j, k])
    return uv, known, seen, valid, sig, noise, hint, hints


def _bone_weights(sk: _BaseBones, uv, valid, known, seen, guess, rs, sig, noise, camera: Camera, cfg: LiftConfig, info):
    """Per bone and frame, the weight w (T, J) of its depth vector against the planar one (depth: every
    bone; auto: depth.auto_choice, none where the sign is a guess), and the translated bones stretchy
    (J,); what was chosen and why in info (in place)."""
    T, J = uv.shape[:2]
    parents, par, length, names = sk.parents, sk.par, sk.length, sk.names
    if cfg.mode != "auto":
        w = np.where((parents >= 0) & (length > 0), 1.0, 0.0)[None].repeat(T, 0)
        stretchy = np.zeros(J, bool)
    else:
        st, loose = rs > cfg.translate_stretch, rs > cfg.rig_stretch
        r0 = np.linalg.norm(sk.b0 - (sk.b0 @ sk.n)[:, None] * sk.n, axis=-1) / np.maximum(length, 1e-12)
        if cfg.max_noise_px > 0:
            noisy = (sig > cfg.max_noise_px) | (sig[par] > cfg.max_noise_px)  # J: either end too noisy
            noise = np.where(noisy & (parents >= 0), np.inf, noise)
        ch = dp.auto_choice(uv, length, parents, camera.alpha, cfg.rule(), valid, st, noise, r0, loose)
        w, stretchy = np.where(guess, 0.0, ch.weight), ch.stretchy
        info["sign_guess_share"] = float((guess & (ch.weight > 0)).mean())
        info["planar_bones"] = {names[j]: why for j, why in sorted(ch.planar_bones.items())}
        info["drift_fallback"] = [
            names[j] for j, why in sorted(ch.planar_bones.items()) if why.startswith("length drift")
        ]
        info["translated_bones"] = [names[j] for j in np.flatnonzero(stretchy)]
        info["drift_level"] = ch.drift_level
    w = np.where(known, w, 0.0)
    stretchy &= known.all(0)
    # a translated bone whose disk is seen in less than half the frames has too little evidence for a
    # translation: it stays the planar lift's rigid bone
    rare = stretchy & (seen.mean(0) < MIN_SEEN_SHARE)
    stretchy &= ~rare
    for j in np.flatnonzero(rare):
        info.setdefault("planar_bones", {})[names[j]] = (
            "its length varies in the rig's clips; its disk is seen in too few frames"
        )
    info["translated_bones"] = [names[j] for j in np.flatnonzero(stretchy)]
    return w, stretchy


def _joint_rotations(sk: _BaseBones, phi: np.ndarray, bones: np.ndarray, lifted: np.ndarray, stretchy: np.ndarray):
    """(T, J, 3, 3) world rotation change per drawn joint, parents first: the parent's, then the rotation
    carrying its turned base bones onto their new vectors (bones, T J 3); the planar lift's rotation
    exactly where none of its child bones is lifted (lifted, T J) below a joint that keeps it too."""
    T, J = phi.shape
    parents, length, b0 = sk.parents, sk.length, sk.b0
    children: list[list[int]] = [[] for _ in range(J)]
    for c in np.flatnonzero(parents >= 0):
        children[parents[c]].append(int(c))
    Rn = axis_angle_to_mat(np.broadcast_to(sk.n, (T, J, 3)), phi)  # T J 3 3: the planar lift's
    Q = np.zeros((T, J, 3, 3))
    kept = np.zeros((T, J), bool)  # the planar lift's rotation, exactly
    for j in topological(parents):
        p = parents[j]
        Qp = Q[:, p] if p >= 0 else np.broadcast_to(np.eye(3), (T, 3, 3))
        kp = kept[:, p] if p >= 0 else np.ones(T, bool)
        kids = [c for c in children[j] if length[c] > 1e-12 and not stretchy[c]]
        kept[:, j] = kp & ~lifted[:, children[j]].any(1) if children[j] else kp
        if not kids:
            Qj = Qp
        else:
            src = np.einsum("tij,kj->tki", Qp, b0[kids])
            dst = bones[:, kids]
            if len(kids) == 1:
                Qj = _min_rotation(src[:, 0], dst[:, 0]) @ Qp
            else:
                wk = np.broadcast_to(1.0 / length[kids], (T, len(kids)))
                Qj = _kabsch(src, dst, wk, 1e-3 * length[kids].sum() * np.ones(T)) @ Qp
        Q[:, j] = np.where(kept[:, j, None, None], Rn[:, j], Qj)
    return Q


def _node_worlds(rig: Rig, own, base_world, planar_world, x0, Q, X) -> np.ndarray:
    """(T, Nn, 4, 4) node world transforms: each node turned by Q (T, J, 3, 3) of its nearest drawn
    ancestor-or-self a (own, Nn: `_owner`) and carried by a's position X (T, J, 3); the planar lift's elsewhere."""
    world = planar_world.copy()  # nodes left as the planar lift has them keep its transforms
    for k in range(len(rig.node_names)):
        a = own[k]
        if a < 0:
            continue
        lin = base_world[k, :3, :3]
        world[:, k, :3, :3] = Q[:, a] @ lin
        world[:, k, :3, 3] = X[:, a] + np.einsum("tij,j->ti", Q[:, a], base_world[k, :3, 3] - x0[a])
    return world


def _node_locals(rig: Rig, base_local, planar: LiftResult, planar_world, world, nodes, own, x0, info) -> LiftResult:
    """The depth lift's result from its node world transforms (world, in place): nodes whose world
    differs from the planar lift's, and their children, get new locals W_parent^-1 W_node (with
    translations only where they leave the base pose's); the rest keep the planar lift's (and its
    world, which the children's locals are solved against)."""
    nn = len(rig.node_names)
    scale = float(np.ptp(x0, axis=0).max()) or 1.0
    local = planar.local.copy()
    rotated, translated = set(planar.rotated_nodes), set(planar.translated_nodes)
    dw = np.abs(world - planar_world)
    moved = (dw[:, :, :3, :3].max((0, 2, 3)) > 1e-9) | (dw[:, :, :3, 3].max((0, 2)) > 1e-7 * scale)
    moved &= own >= 0
    todo = [
        k for k in range(nn) if own[k] >= 0 and (moved[k] or (rig.node_parent[k] >= 0 and moved[rig.node_parent[k]]))
    ]
    world[:, ~moved] = planar_world[:, ~moved]
    with_p = [k for k in todo if rig.node_parent[k] >= 0]
    new = {k: world[:, k] for k in todo if rig.node_parent[k] < 0}
    if with_p:  # one batched solve: W_parent^-1 W_node for every node at once
        sol = np.linalg.solve(world[:, rig.node_parent[with_p]], world[:, with_p])
        new.update({k: sol[:, i] for i, k in enumerate(with_p)})
    for k in todo:
        m = new[k]
        local[:, k] = m
        local[:, k, 3] = (0.0, 0.0, 0.0, 1.0)
        if np.abs(m[:, :3, :3] - base_local[k, :3, :3]).max() > 1e-9:
            rotated.add(k)
        if np.abs(m[:, :3, 3] - base_local[k, :3, 3]).max() > 1e-7 * scale:
            translated.add(k)
        else:
            local[:, k, :3, 3] = base_local[k, :3, 3]
    M = local[:, nodes].transpose(1, 0, 2, 3).copy()
    info["translated_nodes"] = len(translated)
    return LiftResult(local, M, nodes, sorted(rotated), sorted(translated), info)

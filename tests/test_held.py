"""Never worse than standing still (issue 19): a limb whose disks vanish from a real reference video after
frame 0 keeps its base pose, is listed in report.json's kinematics.held_joints, and the rest of the motion
is recovered as before; a limb drawn under another stays under it."""

from __future__ import annotations

import numpy as np

from animaspark.evaluation import benchmark as bm
from animaspark.evaluation import door
from animaspark.evaluation.evaluate import mpjpe
from animaspark.motion.kinematics import KinematicsConfig
from animaspark.motion.lift import LiftConfig
from animaspark.stages import extract_motion
from animaspark.video.backends import VideoConfig

from .conftest import asset

FRAMES = 17


def subtree(parents: np.ndarray, j: int) -> list[int]:
    out = [j]
    for k in np.flatnonzero(parents == j):
        out += subtree(parents, int(k))
    return out


def open_limb(ref: bm.Reference, parents: np.ndarray, radius: float) -> np.ndarray:
    """The unbranched chain (2-5 joints, not a root) that moves most in the image and whose disks stay more
    than two radii from every other disk in every frame: erased, it cannot pass for covered."""
    px = ref.joints_px
    best, score = None, -1.0
    for j in range(len(parents)):
        limb = subtree(parents, j)
        if parents[j] < 0 or not 2 <= len(limb) <= 5 or any((parents == a).sum() > 1 for a in limb):
            continue
        rest = np.setdiff1d(np.arange(len(parents)), limb)
        d = np.linalg.norm(px[:, limb, None] - px[:, None, rest], axis=-1)
        motion = float(np.linalg.norm(px[:, limb].std(0), axis=-1).sum())
        if d.min() > 2 * radius and motion > score:
            best, score = np.array(limb), motion
    assert best is not None
    return best


def local_rotation_deg(local: np.ndarray, base: np.ndarray) -> np.ndarray:
    """(T, K) angle of each local rotation from its base one (scale normalised away)."""
    a = local[..., :3, :3] / np.linalg.norm(local[..., :3, :3], axis=-2, keepdims=True)
    b = base[..., :3, :3] / np.linalg.norm(base[..., :3, :3], axis=-2, keepdims=True)
    c = (np.einsum("tkab,kab->tk", a, b) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def test_an_erased_limb_stays_at_its_base_pose_and_the_rest_is_recovered_as_before(tmp_path):
    case = bm.Case(asset("fox_quaternius.glb"), "Walk", "side")
    ref = bm.reference_case(case, FRAMES, 16.0, tmp_path)
    cs = bm.case_setup(case, ref, 16.0)
    lay = door.layered_case(case, ref, 16.0, tmp_path, rig=cs.rig)
    radius = float(ref.meta["style"]["joint_radius_px"])
    limb = open_limb(ref, cs.parents, radius)
    erased = np.stack([lay.frame(t, hide=limb if t > 0 else None) for t in range(FRAMES)])
    rc = bm.run_config(
        case,
        VideoConfig(backend="reference", clip=case.clip),
        None,
        KinematicsConfig(solver="skeleton"),
        LiftConfig(mode="auto"),
    )
    clean = extract_motion(ref.frames, ref.meta, cs.rig, cs.base_local, cs.camera, rc)
    gone = extract_motion(erased, ref.meta, cs.rig, cs.base_local, cs.camera, rc)
    nodes = gone.lift.nodes[limb]
    moved = local_rotation_deg(clean.lift.local[:, nodes], cs.base_local[nodes]).max()
    held = local_rotation_deg(gone.lift.local[:, nodes], cs.base_local[nodes]).max()
    assert moved > 5.0 and held < 1.0, (moved, held)
    names = [j["name"] for j in ref.meta["joints"]]
    with_children = [names[j] for j in limb if (cs.parents == j).any()]
    assert set(with_children) <= set(gone.report["kinematics"]["held_joints"]), gone.report["kinematics"]
    assert not set(with_children) & set(clean.report["kinematics"]["held_joints"])
    keep = cs.scored.copy()
    keep[limb] = False
    gt = cs.gt_all[:, keep]
    frozen = mpjpe(np.broadcast_to(gt[0], gt.shape), gt, cs.diag)

    def recovery(ex) -> float:
        rec = cs.rig.joint_positions(cs.rig.world(ex.lift.local))[:, cs.joints]
        return 1.0 - mpjpe(rec[:, keep], gt, cs.diag) / frozen

    assert abs(recovery(gone) - recovery(clean)) < 0.02 and recovery(clean) > 0.5, (recovery(gone), recovery(clean))


def test_tracks_that_contradict_the_skeleton_are_left_out_and_never_worse_than_standing_still(tmp_path):
    """Most disks' tracks swapped among themselves after frame 0 (a colour-drifted video whose disks the
    tracker confused): the 2D solve cannot explain them, leaves those joints out (report.json
    kinematics.contradicted_joints) and holds them toward the base pose; following them instead (the check
    off) is worse than standing still."""
    case = bm.Case(asset("fox_quaternius.glb"), "Walk", "side")
    ref = bm.reference_case(case, FRAMES, 16.0, tmp_path)
    cs = bm.case_setup(case, ref, 16.0)
    gt = cs.gt_all[:, cs.scored]
    frozen = mpjpe(np.broadcast_to(gt[0], gt.shape), gt, cs.diag)

    def run(max_overlong: float, tracks=None, detection=None):
        rc = bm.run_config(
            case,
            VideoConfig(backend="reference", clip=case.clip),
            None,
            KinematicsConfig(solver="skeleton", max_overlong=max_overlong),
            LiftConfig(mode="auto"),
        )
        ex = extract_motion(
            ref.frames, ref.meta, cs.rig, cs.base_local, cs.camera, rc, tracks=tracks, detection=detection
        )
        rec = cs.rig.joint_positions(cs.rig.world(ex.lift.local))[:, cs.joints][:, cs.scored]
        return ex, 1.0 - mpjpe(rec, gt, cs.diag) / frozen

    clean, clean_rec = run(0.1)
    assert clean.report["kinematics"]["contradicted_joints"] == [] and clean_rec > 0.5
    tr = clean.tracks
    rng = np.random.default_rng(0)
    moved = np.flatnonzero(cs.parents >= 0)
    swap = rng.choice(moved, size=int(0.7 * len(moved)), replace=False)
    tracks = tr.tracks.copy()
    tracks[1:, swap] = tr.tracks[1:, np.roll(swap, 3)]
    vis = tr.visibility.copy()
    vis[1:, swap] = True
    bad = type(tr)(tracks, vis, np.where(vis, 1.0, tr.confidence), tr.tracker, dict(tr.info), tr.estimated & ~vis)
    held, held_rec = run(0.1, bad, clean.detection)
    _, followed_rec = run(0.0, bad, clean.detection)
    assert held.report["kinematics"]["contradicted_joints"], held.report["kinematics"]
    assert held_rec > -0.02 and followed_rec < held_rec - 0.1, (held_rec, followed_rec)

"""Depth from foreshortening (lift.mode=depth|auto, animaspark/motion/depth.py): analytic cases against pure
geometry (a bone swung towards the camera by a known angle, a bone through the image plane, an
in-plane turn left alone, a stretchy bone, a drifting bone), the round trip's gt rows on a real clip,
and an end-to-end run writing report.json's lift section."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from animaspark.assets.load import load_rig
from animaspark.assets.transforms import axis_angle_to_mat, rotation_part
from animaspark.errors import AnimaSparkError
from animaspark.evaluation import benchmark as bm
from animaspark.evaluation.lift_compare import lift_columns
from animaspark.motion import depth as dp
from animaspark.motion import lift as lift_mod
from animaspark.motion.kinematics import KinematicsConfig, solve_kinematics
from animaspark.motion.lift import LiftConfig, lift
from animaspark.render.camera import ModelAxes, make_camera
from animaspark.render.layers import drawn_joints

from .conftest import asset, run_cli

YUP = ModelAxes(np.array([0.0, 1, 0]), np.array([0.0, 0, 1]), "", "")


def _setup(name: str = "fox_quaternius.glb", view: str = "side"):
    rig = load_rig(asset(name))
    idx, par = drawn_joints(rig)
    p0 = rig.joint_positions(rig.world(rig.rest_local))[idx]
    cam, _ = make_camera(p0, view, YUP, 832, 480)
    return rig, idx, par, cam


def _swing(rig, base_local: np.ndarray, node: int, axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(T, Nn, 4, 4): base_local with `node`'s world rotation turned about the world `axis` by angles (T,)
    (its subtree turns with it)."""
    W = rotation_part(rig.world(base_local))
    p = rig.node_parent[node]
    Rp = W[p] if p >= 0 else np.eye(3)
    out = np.repeat(base_local[None], len(angles), 0).copy()
    G = axis_angle_to_mat(np.broadcast_to(axis, (len(angles), 3)), angles)
    out[:, node, :3, :3] = np.einsum("ij,tjk,kl,lm->tim", Rp.T, G, Rp, base_local[node, :3, :3])
    return out


def _swing_case(tilt0: float, tilt1: float, T: int = 9):
    """The fox's longest single-child rigid bone, tilted out of the image plane by tilt0 in the base pose
    and swung to tilt1 (radians, towards the camera for positive angles) over T frames."""
    rig, idx, par, cam = _setup()
    n = np.cross(cam.right, cam.up)  # towards the camera
    P = rig.joint_positions(rig.world(rig.rest_local))[idx]
    stretch = dp.rig_stretch(rig, idx, par)
    nk = np.bincount(par[par >= 0], minlength=len(idx))
    best = None
    for c in np.flatnonzero(par >= 0):
        j = par[c]
        if nk[j] != 1 or stretch[c] > 1e-4 or par[j] < 0:
            continue
        b = P[c] - P[j]
        inplane = b - (b @ n) * n
        score = np.linalg.norm(inplane) if abs(b @ n) < 0.05 * np.linalg.norm(b) else 0
        if best is None or score > best[0]:
            best = (score, int(j), int(c))
    _, j, c = best
    node = int(rig.joint_nodes[idx[j]])
    b = P[c] - P[j]
    u = np.cross(b, n)
    u /= np.linalg.norm(u)  # turning about u tilts the bone towards +n for positive angles
    base = _swing(rig, rig.rest_local, node, u, np.array([tilt0]))[0]
    clip = _swing(rig, rig.rest_local, node, u, np.linspace(tilt0, tilt1, T))
    gt = rig.joint_positions(rig.world(clip))[:, idx]
    px, _ = cam.project(gt)
    return rig, idx, par, cam, base, gt, px, j, c, n


@pytest.mark.parametrize("mode", ["depth", "auto"])
@pytest.mark.parametrize("tilt0,tilt1", [(0.35, 0.9), (-0.35, -0.9)])
def test_bone_swung_towards_camera_is_recovered_with_sign_and_magnitude(mode, tilt0, tilt1):
    rig, idx, par, cam, base, gt, px, j, c, n = _swing_case(tilt0, tilt1)
    vis = np.ones(px.shape[:2], bool)
    kin = solve_kinematics(px, vis, px[0], par, KinematicsConfig(sigma=0, min_bone_px=0.5))
    res = lift(rig, base, cam, idx, par, kin.phi, kin.root_px, LiftConfig(mode=mode), kin.bone, positions_px=px)
    rec = rig.joint_positions(rig.world(res.local))[:, idx]
    b_gt, b_rec = gt[:, c] - gt[:, j], rec[:, c] - rec[:, j]
    L = np.linalg.norm(b_gt[0])
    tilt_gt = np.arcsin(np.clip(b_gt @ n / L, -1, 1))
    tilt_rec = np.arcsin(np.clip(b_rec @ n / L, -1, 1))
    assert np.allclose(tilt_gt, np.linspace(tilt0, tilt1, len(gt)), atol=1e-6)
    # auto reads depth where the image length has clearly moved (LiftConfig.margin); planar before
    clear = np.abs(np.cos(tilt_gt) - np.cos(tilt0)) > (0.03 if mode == "auto" else -1)
    assert clear[2:].all()
    assert np.abs(tilt_rec - tilt_gt)[clear].max() < np.radians(0.5), np.degrees(tilt_rec - tilt_gt)
    assert np.all(np.abs(tilt_rec - tilt_gt) <= np.abs(tilt_gt - tilt0) + np.radians(0.5))
    scale = np.ptp(gt[0], axis=0).max()
    assert np.abs(rec - gt)[clear].max() < 1e-3 * scale
    # the planar lift cannot: it keeps the base tilt
    planar = lift(rig, base, cam, idx, par, kin.phi, kin.root_px, LiftConfig(mode="planar"), kin.bone)
    pb = rig.joint_positions(rig.world(planar.local))[:, idx]
    assert abs(np.arcsin((pb[-1, c] - pb[-1, j]) @ n / L) - tilt0) < 1e-6
    # rotations only: the bone's own channel is a rotation, M keeps its shape
    assert res.M.shape == (len(idx), len(gt), 4, 4)
    assert int(rig.joint_nodes[idx[j]]) in res.rotated_nodes


def test_bone_through_the_image_plane_keeps_turning():
    """Angular-velocity continuity: a bone sweeping through the plane comes out on the other side."""
    T = 21
    ang = np.linspace(0.6, -0.6, T)  # tilt out of the plane, crossing 0 at the middle frame
    b = np.stack([np.cos(ang), np.zeros(T), np.sin(ang)], -1)[:, None]  # T 1 3, n = +z
    n = np.array([0.0, 0, 1])
    uv = b - (b @ n)[..., None] * n
    z, guess = dp.signed_depth(uv, dp.depth_magnitude(uv, np.ones(1)), b[0], n)
    assert np.allclose(z[:, 0], np.sin(ang), atol=1e-9)
    assert not guess.any()
    # one that turns back before the plane (by more than a frame's motion) stays on its own side
    ang2 = 0.6 * (np.linspace(-1, 1, T) ** 2) + 0.08
    b2 = np.stack([np.cos(ang2), np.zeros(T), np.sin(ang2)], -1)[:, None]
    uv2 = b2 - (b2 @ n)[..., None] * n
    z2, _ = dp.signed_depth(uv2, dp.depth_magnitude(uv2, np.ones(1)), b2[0], n)
    assert np.allclose(z2[:, 0], np.sin(ang2), atol=1e-9)


def test_signed_depth_reads_no_uninitialised_memory(monkeypatch):
    """The DP's tables are read only where they were written: a table np.empty leaves holding a signalling
    NaN (whatever the memory held; a sweep's 'invalid value encountered in add' warning) changes nothing."""
    T = 9
    ang = np.linspace(0.5, -0.3, T)
    b = np.stack([np.cos(ang), np.zeros(T), np.sin(ang)], -1)[:, None]
    n = np.array([0.0, 0, 1])
    uv = b - (b @ n)[..., None] * n
    mag = dp.depth_magnitude(uv, np.ones(1))
    clean = dp.signed_depth(uv, mag, b[0], n)
    real_empty = np.empty

    def poisoned(shape, dtype=float):  # noqa: ANN001, ANN202
        out = real_empty(shape, dtype)
        if out.dtype == np.float64:  # a signalling NaN's bits: arithmetic on it raises 'invalid'
            out.view(np.uint64).fill(0x7FF0000000000001)
        return out

    monkeypatch.setattr(dp.np, "empty", poisoned)
    with np.errstate(invalid="raise", over="raise"):
        z, guess = dp.signed_depth(uv, mag, b[0], n)
    monkeypatch.undo()
    assert np.array_equal(z, clean[0]) and np.array_equal(guess, clean[1])


def test_leaving_the_plane_from_rest_is_a_guess_and_auto_stays_planar():
    """A bone in the image plane that starts to tilt: continuity cannot tell towards or away; auto
    keeps the planar bone there (and the depth mode guesses)."""
    rig, idx, par, cam, base, gt, px, j, c, n = _swing_case(0.0, 0.8)
    kin = solve_kinematics(px, np.ones(px.shape[:2], bool), px[0], par, KinematicsConfig(sigma=0, min_bone_px=0.5))
    res = lift(rig, base, cam, idx, par, kin.phi, kin.root_px, LiftConfig(mode="auto"), kin.bone, positions_px=px)
    planar = lift(rig, base, cam, idx, par, kin.phi, kin.root_px, LiftConfig(mode="planar"), kin.bone)
    rec = rig.joint_positions(rig.world(res.local))[:, idx]
    pl = rig.joint_positions(rig.world(planar.local))[:, idx]
    assert np.abs(rec[:, c] - pl[:, c]).max() < 1e-6 * np.ptp(gt[0], axis=0).max()
    assert res.info["sign_guess_share"] > 0


@pytest.mark.parametrize("tilt1", [1.2, -1.2])
def test_disk_drawn_in_front_gives_the_sign(tilt1):
    """A bone leaving the plane from rest cannot be signed by continuity; where its two disks come to
    overlap, the one the video draws in front (the renderer draws far-to-near) is the nearer end."""
    rig, idx, par, cam, base, gt, px, j, c, n = _swing_case(0.0, tilt1, T=13)
    kin = solve_kinematics(px, np.ones(px.shape[:2], bool), px[0], par, KinematicsConfig(sigma=0, min_bone_px=0.5))
    radius = 0.6 * np.linalg.norm(px[-1, c] - px[-1, j])  # the disks overlap over the last frames
    overlap = np.linalg.norm(px[:, c] - px[:, j], axis=-1) < 2 * radius
    _, z = cam.project(gt)  # depth along the view axis: larger is farther
    covered = np.zeros(px.shape[:2], bool)
    far = np.where(z[:, c] > z[:, j], c, j)
    covered[np.flatnonzero(overlap), far[overlap]] = True
    assert overlap[-1] and not overlap[0]
    for mode in ("depth", "auto"):
        cfg = LiftConfig(mode=mode, depth_order=True)
        res = lift(
            rig,
            base,
            cam,
            idx,
            par,
            kin.phi,
            kin.root_px,
            cfg,
            kin.bone,
            positions_px=px,
            covered=covered,
            radius_px=radius,
        )
        rec = rig.joint_positions(rig.world(res.local))[:, idx]
        L = np.linalg.norm(gt[0, c] - gt[0, j])
        tilt = np.arcsin(np.clip((rec[:, c] - rec[:, j]) @ n / L, -1, 1))
        assert abs(tilt[-1] - tilt1) < np.radians(1.0), (mode, np.degrees(tilt))
        assert res.info["depth_order_hints"] == overlap.sum()


@pytest.mark.parametrize("name", ["fox_quaternius.glb", "cesium_man.glb"])
@pytest.mark.parametrize("view", ["side", "front", "top"])
def test_in_plane_turn_is_untouched_by_auto(name, view):
    """A subtree turned about the view axis keeps every image length: auto gives the planar lift."""
    rig, idx, par, cam = _setup(name, view)
    n = np.cross(cam.right, cam.up)
    p0 = rig.joint_positions(rig.world(rig.rest_local))[idx]
    j = int(next(k for k in range(len(idx)) if par[k] >= 0 and (par == k).sum() == 1))
    sub = [j]
    for k in range(len(idx)):
        a = par[k]
        while a >= 0 and a != j:
            a = par[a]
        if a == j:
            sub.append(k)
    T = 7
    theta = np.linspace(0, 0.7, T)
    gt = np.repeat(p0[None], T, 0)
    for t in range(T):
        gt[t, sub] = p0[j] + (p0[sub] - p0[j]) @ axis_angle_to_mat(n, theta[t]).T
    px, _ = cam.project(gt)
    kin = solve_kinematics(px, np.ones(px.shape[:2], bool), px[0], par, KinematicsConfig(sigma=0, min_bone_px=0.5))
    args = (rig, rig.rest_local, cam, idx, par, kin.phi, kin.root_px)
    planar = lift(*args, LiftConfig(mode="planar"), kin.bone)
    auto = lift(*args, LiftConfig(mode="auto"), kin.bone, positions_px=px)
    assert auto.info["depth_share"] == 0.0
    assert np.allclose(auto.local, planar.local, atol=1e-9)
    rec = rig.joint_positions(rig.world(auto.local))[:, idx]
    assert np.abs(rec - gt).max() < 1e-6 * np.ptp(p0, axis=0).max()


def test_stretchy_bones_stay_planar_or_move_by_translation():
    """A bone whose image length grows past its 3D length is not rigid: no depth from it. Seen only in
    the video it stays planar; one the rig's own clips stretch (`stretchy`) moves by translation."""
    rig, idx, par, cam = _setup()
    p0 = rig.joint_positions(rig.world(rig.rest_local))[idx]
    nk = np.bincount(par[par >= 0], minlength=len(idx))
    leaves = [c for c in np.flatnonzero(par >= 0) if nk[c] == 0]
    c = max(leaves, key=lambda k: np.linalg.norm(p0[k] - p0[par[k]]))
    j = par[c]
    T = 9
    s = 1.0 + 0.3 * np.sin(np.linspace(0, np.pi, T))  # up to 30% longer
    gt = np.repeat(p0[None], T, 0)
    gt[:, c] = p0[j] + s[:, None] * (p0[c] - p0[j])
    px, _ = cam.project(gt)
    kin = solve_kinematics(px, np.ones(px.shape[:2], bool), px[0], par, KinematicsConfig(sigma=0, min_bone_px=0.5))
    names = [str(k) for k in range(len(idx))]
    args = (rig, rig.rest_local, cam, idx, par, kin.phi, kin.root_px)
    res = lift(*args, LiftConfig(mode="auto"), kin.bone, positions_px=px, names=names)
    planar = lift(*args, LiftConfig(mode="planar"), kin.bone)
    assert "length varies in the clip" in res.info["planar_bones"][names[c]]
    rec = rig.joint_positions(rig.world(res.local))[:, idx]
    pl = rig.joint_positions(rig.world(planar.local))[:, idx]
    scale = np.ptp(p0, axis=0).max()
    assert np.abs(rec[:, c] - pl[:, c]).max() < 1e-6 * scale
    # the same bone known to stretch in the rig: its joint follows the image by translation
    u = cam.view_dir
    uv = cam.pixel_delta_to_world(px - px[:, np.maximum(par, 0)])
    length = np.linalg.norm(p0 - p0[np.maximum(par, 0)], axis=-1)
    st = np.zeros(len(idx), bool)
    st[c] = True
    ch = dp.auto_choice(uv, length, par, cam.alpha, stretchy=st)
    assert ch.stretchy[c] and ch.weight[:, c].max() == 0
    oracle = dp.depth_oracle(gt, gt[0], par, -u, "auto", cam.alpha, stretchy=st)
    d = oracle[:, c] - gt[:, c]
    assert np.abs(d).max() < 1e-6 * scale, "in-plane part measured, depth of the base kept"


def test_length_drift_of_the_order_of_the_foreshortening_falls_back_to_planar():
    """The safety rule for generated video: a bone whose image length wanders above and below its 3D
    length as much as it would be read foreshortened stays planar, and the report says so."""
    rig, idx, par, cam = _setup()
    p0 = rig.joint_positions(rig.world(rig.rest_local))[idx]
    px0, _ = cam.project(p0)
    T = 41
    rng = np.random.default_rng(0)
    px = np.repeat(px0[None], T, 0)
    drift = np.zeros((T, len(idx)))
    for c in np.flatnonzero(par >= 0):
        drift[:, c] = 0.04 * np.sin(np.linspace(0, 4 * np.pi, T) + rng.uniform(0, 6))
        px[:, c] = px[:, par[c]] + (1 + drift[:, c, None]) * (px0[c] - px0[par[c]])
    # re-chain so each bone's image length is (1 + drift) x its base image length
    for c in dp.topological(par):
        if par[c] >= 0:
            px[:, c] = px[:, par[c]] + (1 + drift[:, c, None]) * (px0[c] - px0[par[c]])
    kin = solve_kinematics(px, np.ones(px.shape[:2], bool), px0, par, KinematicsConfig(sigma=0, min_bone_px=0.5))
    names = [str(k) for k in range(len(idx))]
    cfg = LiftConfig(mode="auto", rig_stretch=10.0, translate_stretch=10.0, stretch=0.2)  # nothing stretchy here
    res = lift(rig, rig.rest_local, cam, idx, par, kin.phi, kin.root_px, cfg, kin.bone, positions_px=px, names=names)
    long_bones = [c for c in np.flatnonzero(par >= 0) if np.linalg.norm(px0[c] - px0[par[c]]) > 20]
    assert long_bones
    fell = set(res.info["drift_fallback"])
    assert all(names[c] in fell for c in long_bones)
    assert res.info["depth_share"] == 0.0


def test_bad_lift_mode_and_missing_positions():
    rig, idx, par, cam = _setup()
    T = 3
    phi, root = np.zeros((T, len(idx))), np.zeros((T, len(idx), 2))
    with pytest.raises(AnimaSparkError, match="lift.mode"):
        lift(rig, rig.rest_local, cam, idx, par, phi, root, LiftConfig(mode="sideways"))
    with pytest.raises(AnimaSparkError, match="solved 2D joint positions"):
        lift(rig, rig.rest_local, cam, idx, par, phi, root, LiftConfig(mode="auto"))


def test_lift_time_81_frames():
    """The lift stays a negligible share of the post-video time (target 0.1 s for 81 frames, 64 joints;
    the bound here is loose: the machine is shared)."""
    rig, idx, par, cam = _setup()
    p0 = rig.joint_positions(rig.world(rig.rest_local))[idx]
    T = 81
    rng = np.random.default_rng(1)
    px0, _ = cam.project(p0)
    px = px0[None] + np.cumsum(rng.normal(0, 0.3, (T, len(idx), 2)), 0)
    px[0] = px0
    kin = solve_kinematics(px, np.ones(px.shape[:2], bool), px0, par, KinematicsConfig())
    args = (rig, rig.rest_local, cam, idx, par, kin.phi, kin.root_px, LiftConfig(mode="auto"), kin.bone)
    lift(*args, positions_px=px)  # the rig's stretch table is cached per rig
    t0 = time.perf_counter()
    lift(*args, positions_px=px)
    assert time.perf_counter() - t0 < 0.5


def test_round_trip_gt_rows_show_both_ceilings_and_auto_beats_planar():
    """A real clip rendered and lifted from the true projections (gt tracker): the robot waves seen
    from the front, its arm swinging towards the camera, out of the image plane."""
    path = asset("wide/leela_quaternius.glb")
    case = bm.Case(path, load_rig(path).find_clip("Hello").name, "front")
    rows = bm.run_case(case, ["none"], ["gt"], frames=25, hooks=[lift_columns(("auto", "depth"))])
    (r,) = rows
    assert r["oracle"] < 0.6 and r["oracle_depth"] > 0.95  # the planar ceiling is low; depth's is high
    assert r["oracle_auto"] > r["oracle"] + 0.2
    assert abs(r["recovery"] - r["oracle"]) < 0.03  # the planar lift reaches its ceiling here
    assert r["recovery_depth"] > 0.95
    assert r["recovery_auto"] > r["oracle"] + 0.15


def test_pipeline_auto_writes_its_report(tmp_path):
    out = tmp_path / "run"
    r = run_cli(
        [
            "model=rigged_simple",
            "video=reference",
            "video.clip=Anim_0_Armature",
            "video.num_frames=9",
            "lift.mode=auto",
            "export.preview=false",
            f"hydra.run.dir={out}",
        ]
    )
    assert r.returncode == 0, r.stderr[-2000:]
    rep = json.loads((out / "report.json").read_text())
    assert rep["lift"]["mode"] == "auto" and "depth_share" in rep["lift"] and "planar_bones" in rep["lift"]
    assert (out / "animation.glb").is_file() and (out / "animation.bvh").is_file()
    r = run_cli(
        [
            "model=rigged_simple",
            "video=reference",
            "video.clip=Anim_0_Armature",
            "video.num_frames=9",
            "lift.mode=sideways",
            "stage=lift",
            f"hydra.run.dir={tmp_path / 'bad'}",
        ]
    )
    assert r.returncode == 2 and "lift.mode" in r.stderr and "Traceback" not in r.stderr


def test_rig_stretch_leaves_out_the_clip_the_video_shows():
    """Nothing after the video may read the clip a reference video was rendered from: the table of bones
    the rig's clips stretch is built from the other clips only."""
    rig, idx, par, _ = _setup()
    per_clip = {}
    P = np.maximum(par, 0)
    for c in rig.clips:
        pos = rig.joint_positions(rig.world(rig.clip_local(c, np.linspace(c.start, c.end, 8))))[:, idx]
        ln = np.linalg.norm(pos - pos[:, P], axis=-1)
        s = np.ptp(ln, axis=0) / np.maximum(ln.mean(0), 1e-12)
        s[par < 0] = 0.0
        per_clip[c.name] = s
    for name in per_clip:
        others = [v for k, v in per_clip.items() if k != name]
        want = np.max(others, axis=0) if others else np.zeros(len(idx))
        np.testing.assert_allclose(dp.rig_stretch(rig, idx, par, exclude=name), want, atol=1e-12)
    np.testing.assert_allclose(dp.rig_stretch(rig, idx, par), np.max(list(per_clip.values()), axis=0), atol=1e-12)


def _hop(T: int = 17, rise: float = 0.25):
    """The cactus's Body (its Root's child, translated off it in the rig's own clips: a jump) lifted
    straight up by `rise` x the skeleton's size and back, its whole subtree with it; Root and the feet
    (IK targets under Root) stay. Returns the rig, the drawn skeleton, the camera, gt (T J 3), px."""
    rig, idx, par, cam = _setup("cactus_meshopt.glb")
    p0 = rig.joint_positions(rig.world(rig.rest_local))[idx]
    names = [rig.node_names[rig.joint_nodes[j]] for j in idx]
    body = names.index("Body")
    sub = np.zeros(len(idx), bool)
    sub[body] = True
    for j in dp.topological(par):
        if par[j] >= 0:
            sub[j] |= sub[par[j]]
    lift_by = rise * np.ptp(p0, axis=0).max() * np.sin(np.linspace(0, np.pi, T)) ** 2
    gt = np.repeat(p0[None], T, 0)
    gt[:, sub] += lift_by[:, None, None] * cam.up
    px, _ = cam.project(gt)
    return rig, idx, par, cam, gt, px, names


def test_translated_bone_moves_its_subtree_and_the_root_stays_on_its_disk():
    """With fixed 2D bone lengths the skeleton solve cannot translate Body off Root: it moves Root up
    and bends the bones near it. The depth lift places Root and the translated Body at their disks and
    solves Body's subtree again with Body free: every joint comes back, where the planar lift is off."""
    rig, idx, par, cam, gt, px, names = _hop()
    kin = solve_kinematics(px, np.ones(px.shape[:2], bool), px[0], par, KinematicsConfig(solver="skeleton"))
    args = (rig, rig.rest_local, cam, idx, par, kin.phi, kin.root_px)
    res = lift(*args, LiftConfig(mode="auto"), kin.bone, positions_px=px, names=names)
    planar = lift(*args, LiftConfig(mode="planar"), kin.bone)
    scale = np.ptp(gt[0], axis=0).max()
    err = np.linalg.norm(rig.joint_positions(rig.world(res.local))[:, idx] - gt, axis=-1) / scale
    err_planar = np.linalg.norm(rig.joint_positions(rig.world(planar.local))[:, idx] - gt, axis=-1) / scale
    assert "Body" in res.info["translated_bones"] and "Body" in res.info["solved_again"]
    # Shoulder.L is translated too (the rig stretches it a little): its disk is judged against the
    # first solve's position, which the hop moved by more than its own reach, so part of the left arm
    # keeps the planar lift's place (known: the reach does not add up along translated chains)
    arm = np.zeros(len(idx), bool)
    arm[names.index("Shoulder.L")] = True
    for j in dp.topological(par):
        if par[j] >= 0:
            arm[j] |= arm[par[j]]
    assert err[:, ~arm].mean() < 0.002 and err[:, ~arm & ~np.isin(names, ["Foot.L", "Foot.R"])].max() < 0.005
    assert err[:, arm].mean() < 0.6 * err_planar[:, arm].mean()
    assert err_planar[:, par < 0].max() > 0.05, "the planar solve moved the root off its disk"
    assert err_planar.mean() > 3 * err.mean()


def test_a_lost_root_disk_is_refilled_before_any_bone_reads_it():
    """The tracker loses the cactus's Root for two frames (its disk reported 300 px off, a swap):
    depth/auto leave those samples out (report.json's lift.disks_lost) instead of putting the root
    there and reading the bones from it."""
    rig, idx, par, cam, gt, px, names = _hop()
    root = int(np.flatnonzero(par < 0)[0])
    bad = px.copy()
    bad[8:10, root] += [300.0, 60.0]
    vis = np.ones(px.shape[:2], bool)
    kin = solve_kinematics(bad, vis, px[0], par, KinematicsConfig(solver="skeleton"))
    args = (rig, rig.rest_local, cam, idx, par, kin.phi, kin.root_px)
    res = lift(*args, LiftConfig(mode="auto"), kin.bone, positions_px=bad, valid=vis)
    clean = lift(*args, LiftConfig(mode="auto"), kin.bone, positions_px=px, valid=vis)
    assert res.info["disks_lost"] == clean.info["disks_lost"] + 2  # (the hop itself loses Shoulder.L a few times)
    scale = np.ptp(gt[0], axis=0).max()
    err = np.linalg.norm(rig.joint_positions(rig.world(res.local))[:, idx] - gt, axis=-1) / scale
    raw = np.hypot(300.0, 60.0) * cam.alpha / scale  # where the lost disk would have put the root
    assert err.mean() < 0.005 and err[8:10, root].max() < 0.1 * raw


def test_a_root_disk_seen_in_few_frames_does_not_place_the_root(monkeypatch):
    """The cactus standing still, its Root seen in 4 of 17 frames, three of them on a disk 25 px off (a swap
    within its reach): too little evidence to place it; auto keeps the planar solve's root, where an offset
    interpolated from those frames would carry the swap over the whole clip."""
    rig, idx, par, cam, gt, px, names = _hop(rise=0.0)
    root = int(np.flatnonzero(par < 0)[0])
    bad = px.copy()
    bad[5:8, root] += [25.0, 0.0]
    vis = np.ones(px.shape[:2], bool)
    vis[:, root] = False
    vis[[0, 5, 6, 7], root] = True
    kin = solve_kinematics(bad, vis, px[0], par, KinematicsConfig(solver="skeleton"))
    args = (rig, rig.rest_local, cam, idx, par, kin.phi, kin.root_px)
    pos = lift_mod.measured_positions(bad, vis)
    scale = np.ptp(gt[0], axis=0).max()

    def root_err() -> float:
        res = lift(*args, LiftConfig(mode="auto"), kin.bone, positions_px=pos, valid=vis)
        return float(
            np.linalg.norm(rig.joint_positions(rig.world(res.local))[:, idx[root]] - gt[:, root], axis=-1).max()
        )

    swap = 25.0 * cam.alpha
    kept = root_err()
    monkeypatch.setattr(lift_mod, "MIN_SEEN_SHARE", 0.0)  # the disk placing the root whenever it was seen
    carried = root_err()
    assert kept < 0.3 * swap < carried, (kept / scale, carried / scale, swap / scale)


def test_rig_anchors_tie_an_ik_foot_to_its_leg_and_leave_out_the_video_clip():
    """The joint that stays nearest a translated one over the rig's own clips anchors it (the cactus's
    IK feet: the ends of their legs), with the largest distance between the two in those clips; the
    clip a reference video shows is left out, as by rig_stretch."""
    rig, idx, par, _ = _setup("cactus_meshopt.glb")
    names = [rig.node_names[rig.joint_nodes[j]] for j in idx]
    anchor, far = dp.rig_anchors(rig, idx)
    for side in "LR":
        assert names[anchor[names.index(f"Foot.{side}")]] == f"LowerLeg.{side}"
    clip = rig.clips[0]
    a_wo, far_wo = dp.rig_anchors(rig, idx, exclude=clip.name)
    others = [c for c in rig.clips if c.name != clip.name]
    pos = [rig.joint_positions(rig.world(rig.clip_local(c, np.linspace(c.start, c.end, 8))))[:, idx] for c in others]
    j = names.index("Foot.L")
    k = a_wo[j]
    assert names[k] == "LowerLeg.L"
    assert far_wo[j] == pytest.approx(max(np.linalg.norm(p[:, j] - p[:, k], axis=-1).max() for p in pos))
    assert np.all(far_wo <= far + 1e-12)  # fewer clips: never farther


def test_the_second_solve_keeps_covered_joints_under_their_disk_as_the_first_does(tmp_path):
    """The cactus's jump seen from +x: its right arm is drawn under the body for most of the clip and the
    jump translates Body, whose subtree auto solves again in 2D; that solve keeps the covered joints under
    their frame-0 partner disk as kinematics does (else they drift off on the smoothness prior alone and
    auto lost 0.14 against planar here), so auto is no worse than planar by more than 0.03."""
    case = bm.Case(asset("cactus_meshopt.glb"), "Jump", "+x", natural=False)
    rows = bm.run_case(
        case,
        ["none"],
        ["color"],
        25,
        16.0,
        "skeleton",
        None,
        tmp_path,
        [lift_columns(("planar",))],
        LiftConfig(mode="auto"),
    )
    r = rows[0]
    assert r["recovery"] > r["recovery_planar"] - 0.03, (r["recovery"], r["recovery_planar"])

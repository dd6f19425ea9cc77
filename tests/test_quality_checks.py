"""The quality checks on synthetic clips whose answer is known: the skeleton-mesh sync (quality/sync.py) on a
textured body swinging under its joints, in step and with the skeleton layer a few frames ahead; the lost
joint and hallucinated disk checks (quality/checks.py) on drawn disks."""

from __future__ import annotations

import cv2
import numpy as np

from animaspark.motion.track import Tracks
from animaspark.quality import checks
from animaspark.quality.sync import skeleton_mesh_sync

T, H, W, R = 36, 120, 160, 4.0
OFFSETS = np.array([[-30.0, 0.0], [-10.0, -8.0], [10.0, 6.0], [30.0, -4.0]])
PARENTS = np.array([-1, 0, 1, 2])
COLORS = np.array([[0.9, 0.1, 0.1], [0.1, 0.8, 0.1], [0.1, 0.2, 0.9], [0.9, 0.8, 0.1]])


def body_centre(t: float) -> np.ndarray:
    """The body swings left-right and bobs (two periods), so the motion has a phase to lose."""
    return np.array([80 + 18 * np.sin(2 * np.pi * t / 12), 60 + 6 * np.sin(2 * np.pi * t / 7)])


def texture() -> np.ndarray:
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (H, 2 * W)).astype(np.float32), (0, 0), 2.0)
    return cv2.normalize(tex, None, 90, 200, cv2.NORM_MINMAX)


def clip(
    skeleton_ahead: int = 0, ghosts: int = 0, half_height: int = 22, bones: bool = False, mesh_gone: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(frames T H W 3, joints T J 2): a textured ellipse at body_centre(t) under disks at body_centre(t + ahead)
    (a thin body: half_height a little over a disk's radius, the joints on its axis; bones: grey lines between
    the disks; mesh_gone: no mesh after frame 0, the skeleton layer alone)."""
    tex, frames, joints = texture(), [], []
    offsets = OFFSETS if half_height >= 22 else OFFSETS * [1.0, 0.0]
    for t in range(T):
        c = body_centre(t)
        img = np.full((H, W, 3), 255, np.uint8)
        mask = np.zeros((H, W), np.uint8)
        cv2.ellipse(mask, (int(c[0]), int(c[1])), (48, half_height), 0, 0, 360, 255, -1)
        shift = np.float32([[1, 0, c[0] - 80], [0, 1, c[1] - 60]])
        moved = cv2.warpAffine(tex, shift, (W, H), borderMode=cv2.BORDER_REFLECT)
        if not (mesh_gone and t):
            img[mask > 0] = np.repeat(moved[..., None], 3, axis=2).astype(np.uint8)[mask > 0]
        px = body_centre(min(t + skeleton_ahead, T - 1)) + offsets if t else c + offsets
        for a, b in zip(px[:-1], px[1:]) if bones else ():
            cv2.line(img, tuple(int(v) for v in a.round()), tuple(int(v) for v in b.round()), (128, 128, 128), 3)
        for p, col in zip(px, COLORS):
            cv2.circle(img, (int(round(p[0])), int(round(p[1]))), int(R), tuple(int(v) for v in 255 * col), -1)
        if ghosts and 8 <= t < 28:  # disks of joint colours on the background, moving with the body
            for k in range(ghosts):
                g = c + np.array([-45.0 + 30 * k, 40.0])
                cv2.circle(img, (int(g[0]), int(g[1])), int(R), tuple(int(v) for v in 255 * COLORS[k % 4]), -1)
        frames.append(img)
        joints.append(px)
    return np.stack(frames), np.stack(joints)


def test_sync_peaks_at_zero_in_step_and_at_the_shift_out_of_step():
    frames, joints = clip()
    ok = skeleton_mesh_sync(frames, joints, PARENTS, R)
    assert ok.best_lag == 0 and ok.lead == 0.0 and ok.at_zero > 0.5, (ok.best_lag, ok.corr)
    frames, joints = clip(skeleton_ahead=3)
    bad = skeleton_mesh_sync(frames, joints, PARENTS, R)
    assert abs(bad.best_lag) == 3 and bad.lead > 0.3, (bad.best_lag, bad.corr)


def test_sync_reads_the_mesh_under_a_thin_body_not_the_skeleton_drawn_over_it():
    # a body little wider than its bones: the flow around a joint would follow the disks and bones drawn
    # over the mesh (lag 0 whatever the shift) unless the skeleton layer is taken out of the frames first
    frames, joints = clip(half_height=5, bones=True)
    ok = skeleton_mesh_sync(frames, joints, PARENTS, R)
    assert ok.best_lag == 0 and ok.lead == 0.0 and ok.at_zero > 0.5, (ok.best_lag, ok.corr)
    frames, joints = clip(skeleton_ahead=3, half_height=5, bones=True)
    bad = skeleton_mesh_sync(frames, joints, PARENTS, R)
    assert abs(bad.best_lag) == 3 and bad.at_zero < 0.2 and bad.lead > 0.3, (bad.best_lag, bad.corr)


def test_in_silhouette_judges_joints_with_mesh_around_them_not_thin_limbs_hidden_by_their_bones():
    frames, joints = clip(half_height=5, bones=True)  # the mesh around the joints is mostly under the bones
    q = checks.assess(frames, meta_of(joints), Found(joints), tracks_of(joints), positions=joints)
    assert q.values["in_silhouette"] == 1.0 and q.passed["in_silhouette"], q.values
    frames, joints = clip(mesh_gone=True)  # the skeleton layer alone after frame 0
    q = checks.assess(frames, meta_of(joints), Found(joints), tracks_of(joints), positions=joints)
    assert q.values["in_silhouette"] <= 1 / 8 and "left the mesh" in q.reasons["in_silhouette"], q.values


def test_sync_of_a_still_clip_has_nothing_to_prefer():
    frames, joints = clip()
    frames, joints = np.repeat(frames[:1], T, axis=0), np.repeat(joints[:1], T, axis=0)
    still = skeleton_mesh_sync(frames, joints, PARENTS, R)
    assert still.lead == 0.0 and still.moving_px == 0.0


def tracks_of(joints: np.ndarray, seen: np.ndarray | None = None) -> Tracks:
    seen = np.ones(joints.shape[:2], bool) if seen is None else seen
    return Tracks(joints.copy(), seen, seen.astype(float), "color")


def meta_of(joints: np.ndarray) -> dict:
    return {
        "joints": [
            {"color": list(COLORS[j]), "pixel": list(joints[0, j]), "parent": int(PARENTS[j]), "hidden_by_joint": False}
            for j in range(len(PARENTS))
        ],
        "style": {"joint_radius_px": R, "background": [1.0, 1.0, 1.0]},
        "view": {"requested": "-x"},
    }


class Found:
    """A frame-0 detection that found every joint (what assess reads of it)."""

    def __init__(self, joints: np.ndarray):
        self.found = np.ones(len(joints[0]), bool)
        self.positions = joints[0]
        self.extra_disks = 0


def test_assess_passes_the_clean_clip_and_names_what_fails():
    frames, joints = clip()
    q = checks.assess(frames, meta_of(joints), Found(joints), tracks_of(joints), positions=joints)
    assert q.ok, q.reasons
    frames, joints = clip(skeleton_ahead=3)
    q = checks.assess(frames, meta_of(joints), Found(joints), tracks_of(joints), positions=joints)
    assert not q.passed["in_step"] and "out of step" in q.reasons["in_step"], q.values


def test_persistent_ghost_disks_are_counted_a_joint_lost_behind_another_is_not():
    frames, joints = clip(ghosts=3)
    q = checks.assess(frames, meta_of(joints), Found(joints), tracks_of(joints), positions=joints)
    assert q.values["extra_disks"] == 3 and not q.passed["extra_disks"], q.values
    frames, joints = clip()
    seen = np.ones(joints.shape[:2], bool)
    seen[10:30, 3] = False  # joint 3 unseen for 20 of 36 frames
    covered = joints.copy()
    covered[10:30, 3] = joints[10:30, 2] + 3.0  # ... its solved position on joint 2's disk: covered, not lost
    q = checks.assess(frames, meta_of(joints), Found(joints), tracks_of(joints, seen), positions=covered)
    assert q.values["lost_run"] == 0.0, q.values
    q = checks.assess(frames, meta_of(joints), Found(joints), tracks_of(joints, seen), positions=joints)
    assert q.values["lost_run"] == 0.0 and q.passed["lost_joint"], q.values  # its disk is drawn: the tracker's loss
    erased = frames.copy()
    for t in range(10, 30):  # the disk erased: the mesh's grey texture where it was
        x, y = joints[t, 3].round().astype(int)
        erased[t, y - 5 : y + 6, x - 5 : x + 6] = frames[t, y - 12 : y - 1, x - 5 : x + 6].mean((0, 1))
    q = checks.assess(erased, meta_of(joints), Found(joints), tracks_of(joints, seen), positions=joints)
    assert q.values["lost_run"] == 20 / T and not q.passed["lost_joint"], q.values

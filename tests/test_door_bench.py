"""The door benchmark (animaspark/evaluation/door.py, scripts/door_bench.py): the copy generators on a synthetic
layered clip (exact, no rendering), the layered rebuild of a real reference, and one small run of the bench."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from animaspark.evaluation import benchmark as bm
from animaspark.evaluation import door
from animaspark.evaluation import door_report as dr
from animaspark.render.layers import RenderStyle

from .conftest import ASSETS, asset, run_cli

T, H, W = 12, 90, 120


def synthetic_source() -> door.CopySource:
    """A clip as layers: a grey 'mesh' box sliding right over white, four joints moving apart in a chain."""
    mesh = np.full((T, H, W, 3), 255, np.uint8)
    for t in range(T):
        mesh[t, 20:70, 10 + 2 * t : 90 + 2 * t] = (180, 170, 160)
    base = np.array([[30.0, 45.0], [50.0, 40.0], [70.0, 48.0], [85.0, 30.0]])
    px = base[None] + np.arange(T)[:, None, None] * np.array([[[0.5, 0.0], [1.0, 0.3], [1.5, -0.3], [2.0, 0.5]]])
    colors = np.array([[0.9, 0.1, 0.1], [0.1, 0.8, 0.1], [0.1, 0.2, 0.9], [0.9, 0.8, 0.1]])
    style = RenderStyle(joint_radius=0.05)  # 4.5 px at H = 90
    lay = door.Layered(mesh, px, np.zeros((T, 4)), np.ones((T, 4)), np.array([-1, 0, 1, 2]), colors, style)
    frames = np.stack([lay.frame(t) for t in range(T)])
    meta = {"style": {"joint_radius_px": lay.radius, "background": [1.0, 1.0, 1.0]}}
    return door.CopySource("synthetic", bm.Reference(frames, px, np.ones((T, 4)), meta, 16.0), lay, 16.0)


def disk_shown(frame: np.ndarray, centre: np.ndarray, color: np.ndarray) -> bool:
    x, y = np.round(centre).astype(int)
    return bool(np.abs(frame[y, x].astype(float) - 255 * color).max() <= 2)


def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def test_shift_shows_mesh_t_under_skeleton_t_plus_d():
    src = synthetic_source()
    lay = src.layers
    out, idx, _ = door.shift(src, "3", rng())
    assert np.array_equal(idx, np.arange(T)) and np.array_equal(out[0], src.ref.frames[0])
    for t in range(3, T - 3):
        assert np.array_equal(out[t], lay.frame(t, t + 3))
        assert all(disk_shown(out[t], lay.joints_px[t + 3, j], lay.colors[j]) for j in range(4))
        assert np.array_equal(out[t, 80:], lay.mesh[t, 80:])  # below the skeleton: frame t's mesh


def test_erased_disk_absent_in_its_frames_only():
    src = synthetic_source()
    lay = src.layers
    out, _, params = door.erase(src, "1x50", rng())
    win = door.window(T, 0.5)
    shown = np.array([[disk_shown(out[t], lay.joints_px[t, j], lay.colors[j]) for j in range(4)] for t in range(T)])
    gone = ~shown
    assert gone.any(axis=0).sum() == 1, params  # one joint erased
    j = int(np.flatnonzero(gone.any(axis=0))[0])
    assert np.array_equal(np.flatnonzero(gone[:, j]), win) and shown[:, [k for k in range(4) if k != j]].all()
    t = int(win[0])
    x, y = np.round(lay.joints_px[t, j]).astype(int)
    assert np.array_equal(out[t, y, x], lay.mesh[t, y, x]) or np.abs(out[t, y, x] - 128.0).max() < 5  # mesh or bone


def test_hallucinated_disk_has_a_joint_colour_where_no_joint_is():
    src = synthetic_source()
    lay = src.layers
    out, _, _ = door.ghost(src, "1x50", rng())
    win = door.window(T, 0.5)
    for t in range(T):
        diff = np.abs(out[t].astype(int) - lay.frame(t).astype(int)).max(axis=-1) > 0
        if t not in win:
            assert not diff.any()
            continue
        ys, xs = np.nonzero(diff)
        c = np.array([xs.mean(), ys.mean()])
        assert np.linalg.norm(lay.joints_px[t] - c, axis=-1).min() >= 3 * lay.radius - 1
        got = out[t, int(round(c[1])), int(round(c[0]))].astype(float) / 255
        assert np.abs(lay.colors - got).max(axis=1).min() <= 2 / 255


def test_mirror_still_and_late_start():
    src = synthetic_source()
    fr = src.ref.frames
    out, idx, _ = door.mirror(src, "", rng())
    assert np.array_equal(out, fr[:, :, ::-1]) and np.array_equal(idx, np.arange(T))
    out, _, _ = door.still(src, "", rng())
    assert np.array_equal(out, np.repeat(fr[:1], T, axis=0))
    out, idx, _ = door.late_start(src, "25", rng())
    assert np.array_equal(out, fr[3:]) and np.array_equal(idx, np.arange(T - 3))


def test_radius_drift_scales_disk_area():
    src = synthetic_source()
    lay = src.layers
    j, t = 0, 0

    def area(frame):
        return int((np.abs(frame.astype(float) - 255 * lay.colors[j]).max(axis=-1) <= 60).sum())

    for s in (0.85, 1.15):
        ratio = area(lay.frame(t, scale=s)) / area(lay.frame(t))
        assert abs(ratio / s**2 - 1) < 0.12, (s, ratio)
    out, _, _ = door.radius(src, "15", rng())
    assert np.array_equal(out[0], lay.frame(0))  # frame 0: the conditioning image's disks


def test_layered_rebuild_matches_the_reference(tmp_path):
    path = asset("rigged_simple.glb")
    cases, _ = bm.discover_cases([path.parent], "rigged_simple", "", 1)
    ref = bm.reference_case(cases[0], 5, 16.0, tmp_path)
    lay = door.layered_case(cases[0], ref, 16.0, tmp_path)
    worst, share = door.rebuild_error(lay, ref.frames)
    assert worst <= 1 and share < 1e-2, (worst, share)
    assert np.allclose(lay.joints_px, ref.joints_px)
    again = door.layered_case(cases[0], ref, 16.0, tmp_path)  # from the cache
    assert np.array_equal(again.mesh, lay.mesh) and len(list(tmp_path.glob("*_layers.npz"))) == 1


def test_bench_one_clip_csv_columns(tmp_path):
    asset("rigged_simple.glb")
    out = tmp_path / "out"
    args = ["--dirs", str(ASSETS), "--assets", "rigged_simple", "--per-rig", "1", "--frames", "9"]
    args += ["--kinds", "shift:2,still", "--out", str(out), "--cache", str(tmp_path / "c")]
    args += ["--ref-cache", str(tmp_path / "r")]
    r = run_cli(args, script="scripts/door_bench.py", timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert [x["kind"] for x in rows] == ["none", "shift:2", "still"]
    cols = set(rows[0])
    for c in ("case", "set", "kind", "family", "params", "recovery", "damage", "reg_refused", "reg_scale", "total"):
        assert c in cols, c
    assert {"passed", "pass_frame0_found", "score_motion", "value_motion_px"} <= cols
    assert [x["family"] for x in rows] == ["faithful", "failure", "failure"] and float(rows[0]["damage"]) == 0.0
    assert rows[2]["pass_motion"] == "False"  # a still video has no motion
    md = (out / "results.md").read_text()
    assert "## Faithful copies" in md and "## Ranking" in md and (out / "roc_door.png").exists()


def test_report_damage_roc_and_ranking():
    def row(case, kind, family, rec, total, ok):
        out = {"case": case, "set": "assets", "kind": kind, "family": family, "mode": "m", "recovery": rec}
        return out | {"status": "ok", "total": total, "passed": ok, "pass_motion": ok, "score_motion": total}

    rows = [row("a", "none", "faithful", 0.9, 0.9, True), row("a", "x", "failure", 0.2, 0.5, False)]
    rows += [row("a", "y", "failure", 0.8, 0.7, True), row("a", "z", "faithful", 0.85, 0.8, True)]
    dr.add_damage(rows)
    assert [round(r["damage"], 3) for r in rows] == [0.0, 0.7, 0.1, 0.05]
    fr, catch, auc = dr.roc_curve(np.array([0.9, 0.8]), np.array([0.5]))
    assert auc == 1.0 and fr[0] == 0 and catch[-1] == 1
    assert "| x | m | 1 | 1.00 |" in dr.failure_table(rows)  # the damaging failure is caught
    _, summary = dr.ranking(rows)
    assert summary["clips"] == 1 and summary["mean"] == 1.0  # total ranks the four copies as recovery does


def test_holdout_refuses_a_rig_whose_faithful_copies_lie_beyond_the_others():
    base = {"frame0_found": 1.0, "early_found": 1.0, "visible": 1.0, "lost_run": 0.0, "extra_disks": 0.0}
    base |= {"in_silhouette": 1.0, "motion_px": 5.0, "foreshortening": 0.1, "sync_lag": 0.0, "bone_spread": 0.05}

    def row(asset, kind, family, lead, rec):
        values = {f"value_{k}": v for k, v in (base | {"sync_lead": lead, "frame0_psnr": 35.0}).items()}
        out = {"case": f"{asset}:clip:side", "asset": asset, "kind": kind, "family": family, "mode": "desync"}
        return out | {"recovery": rec, "status": "ok", "reg_refused": False} | values

    rows = [
        row(a, f"f{i}", "faithful", lead, 0.9) for a, lead in [("a", 0.03), ("b", 0.03), ("c", 0.09)] for i in range(3)
    ]
    rows = [row(r["asset"], "none", "faithful", r["value_sync_lead"], 0.9) for r in rows[::3]] + rows
    rows += [row("a", "shift:4", "failure", 0.2, 0.1)]
    dr.add_damage(rows)
    text, summary = dr.holdout(rows)
    assert summary["faithful"] == (1.0, 8 / 12)  # today's 0.1 passes c; the others' edge (0.03) + margin does not
    assert summary["damaging, all"] == (1.0, 1.0) and "max_sync_lead" in text
    assert dr.shipped_margins(rows, door.QualityConfig())["max_sync_lead"] == pytest.approx(0.1 - 0.09)

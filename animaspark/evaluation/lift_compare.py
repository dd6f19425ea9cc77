"""The lifts side by side on the wide round trip (scripts/roundtrip.py --lift-compare): a run_case hook
that lifts each row's extraction again with other lift modes, the auto lift's ceiling beside the
planar one, and the table of both.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..assets.rig import subset_parents
from ..motion import depth as dp
from ..motion.kinematics import trusted_tracks
from ..motion.lift import LiftConfig, lift, measured_positions
from .evaluate import mpjpe, score_joints


def lift_columns(modes: tuple[str, ...] = ("auto",), cfg: LiftConfig | None = None):
    """A round-trip hook (benchmark.run_case(hooks=[...])): re-lifts the row's extraction with each of
    `modes` and adds recovery_<mode> (3D, the row's scored joints) and oracle_auto, the ceiling of
    the auto lift (depth.depth_oracle with its rule and the rig's stretchy bones, from the true
    projections; the row's oracle_depth is the pure depth lift's)."""
    base_cfg = cfg or LiftConfig()

    def hook(ctx, ex, row: dict) -> dict:
        rig, cam = ctx.rig, ctx.camera
        base_local = rig.base_local(ctx.ref.meta["model"]["base_pose"])
        keep = score_joints(rig, ctx.joints)
        sub = subset_parents(ctx.parents, keep)
        gt = ctx.gt[:, keep]
        frozen = mpjpe(np.broadcast_to(gt[0], gt.shape), gt, ctx.diag)

        def rec(x: np.ndarray) -> float:
            return 1.0 - mpjpe(x, gt, ctx.diag) / frozen if frozen > 0 else float("nan")

        n = np.cross(cam.right, cam.up)
        rs = dp.rig_stretch(rig, ctx.joints[keep], sub, exclude=ctx.case.clip)
        st, loose = rs > base_cfg.translate_stretch, rs > base_cfg.rig_stretch
        out = {
            "oracle_auto": rec(dp.depth_oracle(gt, gt[0], sub, n, "auto", cam.alpha, base_cfg.rule(), st, loose)),
            "oracle_planar_translated": rec(dp.depth_oracle(gt, gt[0], sub, n, "planar", stretchy=st)),
            "set": "wide" if ctx.case.asset.parent.name == "wide" else "assets",
        }
        tr, kin = ex.tracks, ex.kin
        visible, estimated = trusted_tracks(tr.visibility, tr.estimated, kin)
        pos = measured_positions(tr.tracks, visible, estimated)
        for m in modes:
            t0 = time.perf_counter()
            res = lift(
                rig,
                base_local,
                cam,
                ctx.joints,
                ctx.parents,
                kin.phi,
                kin.root_px,
                replace(base_cfg, mode=m),
                kin.bone,
                positions_px=pos,
                valid=visible,
                covered=estimated,
                radius_px=float(ctx.ref.meta["style"]["joint_radius_px"]),
                exclude_clip=ctx.case.clip,
                confidence=tr.confidence,
            )
            out[f"lift_{m}_s"] = time.perf_counter() - t0
            out[f"recovery_{m}"] = rec(rig.joint_positions(rig.world(res.local))[:, ctx.joints][:, keep])
            if m == "auto":
                out["auto_depth_share"] = res.info.get("depth_share", 0.0)
                out["auto_drift_fallback"] = len(res.info.get("drift_fallback", []))
        return out

    return hook


def lift_table(rows: list[dict], modes: list[str]) -> str:
    """Per rung x tracker, over all clips and then the shipped assets and the wide set apart (column
    `set`, from lift_columns), the lifts side by side (rows from run_case with lift_columns(modes)):
    mean recovery of the rows' own lift and of each compared mode, the ceilings (planar oracle; the
    planar oracle with the rig's translated bones translated, on the same footing as the auto
    oracle; depth oracle; auto oracle), each mode's mean gain over the planar oracle and over the
    planar lift run on the same tracks, and the clips where a mode is worse than planar by more than
    0.03 (when planar is among the compared or the rows' lift)."""

    def mean(sel: list[dict], k: str) -> float:
        v = np.array([r.get(k, np.nan) for r in sel], dtype=np.float64)
        v = v[np.isfinite(v)]
        return float(v.mean()) if len(v) else float("nan")

    cols = [f"recovery_{m}" for m in modes]
    others = [m for m in modes if m != "planar"]
    head = [
        "rung",
        "tracker",
        "set",
        "clips",
        "rows' lift",
        "recovery",
        *[f"{m}" for m in modes],
        "planar oracle",
        "planar oracle + translations",
        "depth oracle",
        "auto oracle",
        *[f"{m} - planar oracle" for m in modes],
        *[f"{m} - planar" for m in others],
        *[f"clips {m} < planar - 0.03" for m in others],
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    keys = list(dict.fromkeys((r["rung"], r["tracker"]) for r in rows))
    for rung, tr in keys:
        group = [r for r in rows if r["rung"] == rung and r["tracker"] == tr]
        sets = [("all", group)] + [(n, [r for r in group if r.get("set") == n]) for n in ("assets", "wide")]
        for name, sel in sets:
            if not sel or (name != "all" and len(sel) == len(group)):
                continue
            lift_of = sel[0].get("lift", "planar")
            ref = "recovery_planar" if "planar" in modes else ("recovery" if lift_of == "planar" else None)
            po = mean(sel, "oracle")
            cells = [rung, tr, name, str(len(sel)), lift_of, f"{mean(sel, 'recovery'):.3f}"]
            cells += [f"{mean(sel, c):.3f}" for c in cols]
            cells += [
                f"{po:.3f}",
                f"{mean(sel, 'oracle_planar_translated'):.3f}",
                f"{mean(sel, 'oracle_depth'):.3f}",
                f"{mean(sel, 'oracle_auto'):.3f}",
            ]
            cells += [f"{mean(sel, c) - po:+.3f}" for c in cols]
            cells += [f"{mean(sel, f'recovery_{m}') - mean(sel, ref):+.3f}" if ref else "" for m in others]
            for m in others:
                if ref is None:
                    cells.append("")
                    continue
                worse = [r["case"] for r in sel if r.get(f"recovery_{m}", np.nan) < r[ref] - 0.03]
                cells.append(f"{len(worse)}" + (f" ({', '.join(worse[:4])})" if worse else ""))
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)

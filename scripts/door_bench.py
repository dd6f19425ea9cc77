"""The door benchmark: how often the registration and quality checks between a generated video and motion
extraction (paper §3.2) refuse faithful videos or let failures through. Every clip of the round trip
(benchmark.discover_cases over ../shared/assets and ../shared/assets/wide) is copied faithfully (the
degradation ladder, generated-like flicker / zoom / pan / disk radius drift / mesh shimmer) and into the
paper's four failure modes (joints erased or smeared, hallucinated disks, skeleton and mesh out of step,
motion other than the prompt's); each copy goes through quality.register.register_frames and stages.judge,
and is labelled by its damage: the clean copy's recovery minus its own (animaspark/evaluation/door.py).

    python scripts/door_bench.py --out outputs/door                        # every clip, every kind
    python scripts/door_bench.py --assets fox,cactus --per-rig 1 --out outputs/door_dev
    python scripts/door_bench.py --kinds ladder,shift,still --clips walk   # kinds or groups (door.select_kinds)
    python scripts/door_bench.py --through-file --kinds ladder              # also the ladder through video=file
    python scripts/door_bench.py --list                                     # the clips and kinds, nothing run

Writes results.csv (one row per clip x copy x route), results.md (pass rates, catch rates, ROC, ranking,
worst misses and false refusals), roc_*.png and the contact sheets misses.png / false_refusals.png. Rows are
cached in --cache/rows, keyed by the package's code (door.code_hash), the clip, the copy and the settings,
and their extractions in --cache/extractions, keyed by the code they depend on (door.extract_hash: not the
quality checks): a rerun only recomputes what changed, and a change of the checks only judges again. The layers (mesh layer alone) are cached beside them, the reference
videos in .cache/roundtrip as the round trip does.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import multiprocessing as mp
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from animaspark.evaluation import benchmark as bm  # noqa: E402
from animaspark.evaluation import door  # noqa: E402
from animaspark.evaluation import door_report as dr  # noqa: E402
from animaspark.io import write_png  # noqa: E402
from animaspark.paths import REPO_ROOT  # noqa: E402


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    bm.add_case_arguments(ap)
    ap.add_argument("--kinds", default="all", help="kinds or groups, comma-separated (door.select_kinds)")
    ap.add_argument("--through-file", action="store_true", help="also run the ladder rungs through video=file")
    # defaults: what infer.py runs (configs/kinematics/default.yaml, configs/lift/default.yaml), as roundtrip.py
    ap.add_argument("--solver", default="skeleton", help="kinematics.solver")
    ap.add_argument("--lift", default="auto", choices=["planar", "depth", "auto"], help="lift.mode")
    ap.add_argument("--frames", type=int, default=49)
    ap.add_argument("--fps", type=float, default=16.0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--cache", type=Path, default=REPO_ROOT / ".cache" / "door", help="rows and layers ('': none)")
    ap.add_argument("--ref-cache", type=Path, default=bm.default_cache(), help="reference videos ('': none)")
    ap.add_argument("--sheets", type=int, default=3, help="copies per contact sheet (misses, false refusals)")
    ap.add_argument("--out", type=Path, default=None, help="write results.md, results.csv and the PNGs here")
    ap.add_argument("--cached-only", action="store_true", help="report the cached rows, compute nothing")
    ap.add_argument("--list", action="store_true", help="list the clips and kinds and exit")
    return ap


def donor_for(case: bm.Case, pool: list[bm.Case]) -> bm.Case | None:
    """The other_model copy's source: the first clip of the next rig (by file name, cyclic) in `pool`."""
    firsts = {}
    for c in pool:
        firsts.setdefault(c.asset.stem, c)
    names = sorted(firsts)
    if len(names) < 2 or case.asset.stem not in firsts:
        others = [n for n in names if n != case.asset.stem]
        return firsts[others[0]] if others else None
    return firsts[names[(names.index(case.asset.stem) + 1) % len(names)]]


def _key(*parts) -> str:
    return hashlib.sha1(json.dumps(parts, default=str).encode()).hexdigest()[:20]


def _load(path: Path | None) -> dict | None:
    if path is None or not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except Exception:
        return None  # a broken cache file is recomputed


def _save(path: Path | None, obj: dict) -> None:
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(obj))
        tmp.replace(path)


def _one(job: tuple) -> tuple[str, list[dict], dict, list[str], str]:
    """One clip's rows (cached ones read back, the rest computed): (case, rows, case info, notes, error)."""
    case, donor, kinds, frames, fps, cache, ref_cache, through_file, solver, lift, codes, cached_only = job
    code, extract_code = codes
    t0 = time.perf_counter()
    base = [code, *bm.case_ident(case), frames, fps]
    base += [solver, lift, donor.name if donor else ""]
    todo = [(k, "memory") for k in kinds]
    if through_file:
        todo += [(k, "file") for k in kinds if door.kind_mode(k)[1] == "ladder"]
    rows_dir = cache / "rows" if cache else None
    path = {t: rows_dir / f"{_key(*base, *t)}.json" if rows_dir else None for t in todo}
    ex_dir = cache / "extractions" if cache else None
    ex_base = [extract_code, *base[1:]]
    ex_path = {t: ex_dir / f"{_key(*ex_base, *t)}.pkl" if ex_dir else None for t in todo}
    info_path = rows_dir / f"{_key(*base, 'case')}.json" if rows_dir else None
    rows = {t: _load(path[t]) for t in todo}
    info = _load(info_path)
    notes: list[str] = []
    computed = 0
    try:
        if not cached_only and (info is None or any(r is None for r in rows.values())):
            info = _compute(case, donor, todo, rows, (path, ex_path), frames, fps, cache, ref_cache, solver, lift)
            computed = info["computed"]
            _save(info_path, info)
    except Exception as e:  # one broken clip must not lose the others' rows
        return case.name, _kept(rows), {}, notes, f"{type(e).__name__}: {str(e)[:200]}"
    notes += [f"{case.name}: {t[0]} not made ({r['skipped']})" for t, r in rows.items() if r and "skipped" in r]
    if info is None:  # --cached-only and never computed
        return case.name, _kept(rows), {}, notes, "not in the cache"
    info = {**info, "wall_s": time.perf_counter() - t0, "computed": computed}
    return case.name, _kept(rows), info, notes, ""


def _kept(rows: dict) -> list[dict]:
    return [r for r in rows.values() if r is not None and "skipped" not in r]


def _compute(case, donor, todo, rows, paths, frames, fps, cache, ref_cache, solver, lift) -> dict:
    """Fill the missing rows of `rows` (in place, each saved as it is done; paths: the rows' and the
    extractions' cache files); the case's info (rebuild error)."""
    path, ex_path = paths
    dc = door.door_case(case, frames, fps, cache, donor, solver, lift, ref_cache)
    n = 0
    with tempfile.TemporaryDirectory() as tmp:
        for t in [t for t in todo if rows[t] is None]:
            kind, route = t
            t0 = time.perf_counter()
            copy = door.make_copy(kind, dc.source)
            if copy is None:
                rows[t] = {"skipped": "no source for it (another clip, another model)"}
            else:
                build = time.perf_counter() - t0
                rows[t] = {**door.door_row(dc, copy, route, Path(tmp), ex_path[t]), "build_s": build}
                n += 1
            _save(path[t], rows[t])
    return {
        "case": case.name,
        "set": dc.set,
        "rebuild_max": dc.rebuild[0],
        "rebuild_share": dc.rebuild[1],
        "computed": n,
    }


def _run(jobs: list[tuple], n_jobs: int, t0: float) -> list[tuple]:
    results = []

    def done(res: tuple) -> None:
        results.append(res)
        print(
            f"done {res[0]} ({len(results)}/{len(jobs)}, {res[2].get('computed', 0)} computed, "
            f"{time.perf_counter() - t0:.0f} s){' ' + res[4] if res[4] else ''}",
            file=sys.stderr,
            flush=True,
        )

    if n_jobs > 1:
        with ProcessPoolExecutor(n_jobs, mp_context=mp.get_context("spawn")) as ex:
            for fut in as_completed([ex.submit(_one, j) for j in jobs]):
                done(fut.result())
    else:
        for j in jobs:
            done(_one(j))
    return results


def _report(args, cases: list[bm.Case], kinds: list[str], rows: list[dict], infos: list[dict], notes) -> list[str]:
    """results.md's lines (the closing time left out)."""
    faithful, bad = dr.labelled(rows)
    roc = dr.roc_data(rows)
    rank_text, _ = dr.ranking(rows)
    misses, refusals = dr.worst(rows)
    text = [
        f"# Door benchmark: {len(cases)} clips over {len({c.asset for c in cases})} rigs, {len(kinds)} kinds, "
        f"{args.frames} frames at {args.fps:g} fps, solver {args.solver}, lift {args.lift}",
        "",
        f"Generated-like copies and failures are encoded with H.264 crf {door.COMPRESS_CRF} after the change. "
        f"damage = recovery of the clip's clean copy ('none') - the copy's; failures count when damage > "
        f"{dr.DAMAGE_BAR}. door = registration does not refuse and every check passes.",
        "",
    ]
    for s in dr.SETS:
        text += [f"## Faithful copies: pass rate per rung ({s})", "", dr.faithful_table(rows, s), ""]
    text += ["## Failures: catch rate per kind (damage > bar), and the copies at or below it", ""]
    text += [dr.failure_table(rows), ""]
    text += ["## ROC per check (roc_*.png)", "", dr.roc_table(roc, len(faithful), len(bad)), ""]
    text += ["## Ranking: QualityReport.total against recovery", "", rank_text, ""]
    text += ["## Curation: the door as the teacher clips' filter", "", dr.curation_table(rows), ""]
    text += ["## Held out: the operating point chosen without the rig it judges", "", dr.holdout(rows)[0], ""]
    text += ["## Worst misses (damaging failures the door let through; misses.png)", "", dr.worst_table(misses), ""]
    text += ["## False refusals (faithful copies refused; false_refusals.png)", "", dr.worst_table(refusals), ""]
    if any(r.get("route") == "file" for r in rows):
        text += ["## The ladder through video=file against the tracker-only rows", "", dr.file_table(rows), ""]
    text += _kinds_lines(rows) + _case_lines(infos, rows)
    if notes:
        text += ["## Not run", ""] + [f"- {n}" for n in notes] + [""]
    return text


def _kinds_lines(rows: list[dict]) -> list[str]:
    """What each kind does (its first row's params) and its mean and median damage."""
    lines = [
        "## Kinds",
        "",
        "| kind | family | mode | copies | what it does (first clip) | mean damage | median damage |",
    ]
    lines.append("|---|---|---|---|---|---|---|")
    for k in dict.fromkeys(r["kind"] for r in rows):
        sel = [r for r in dr.memory_rows(rows) if r["kind"] == k]
        if sel:
            d = [r["damage"] for r in sel]
            lines.append(
                f"| {k} | {sel[0]['family']} | {sel[0]['mode']} | {len(sel)} | {sel[0]['params']} | "
                f"{np.nanmean(d):.3f} | {np.nanmedian(d):.3f} |"
            )
    return lines + [""]


def _case_lines(infos: list[dict], rows: list[dict]) -> list[str]:
    """Per clip: the layered rebuild's error, the rows computed by this run, its wall time and the time its
    rows took when computed (copy building + the door)."""
    lines = [
        "## Clips (layered rebuild: mesh layer + draw_skeleton against the reference frames)",
        "",
        "| case | set | rebuild max abs | rebuild share differing | rows | computed now | wall s now | rows' s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i in infos:
        sel = [r for r in rows if r["case"] == i["case"]]
        secs = sum(r.get("door_s", 0.0) + r.get("build_s", 0.0) for r in sel)
        lines.append(
            f"| {i['case']} | {i['set']} | {i['rebuild_max']} | {i['rebuild_share']:.2e} | {len(sel)} | "
            f"{i['computed']} | {i['wall_s']:.0f} | {secs:.0f} |"
        )
    total = sum(r.get("door_s", 0.0) + r.get("build_s", 0.0) for r in rows)
    return lines + [
        "",
        f"Rows' time over {len(infos)} clips: {total:.0f} s ({total / max(len(infos), 1):.0f} s a clip).",
        "",
    ]


def contact_sheet(sel: list[dict], cases: dict[str, bm.Case], pool: list[bm.Case], args, path: Path) -> None:
    """Frames (a third, two thirds, the end) of each selected copy beside the clean reference's same frames."""
    strips = []
    for r in sel:
        case = cases[r["case"]]
        donor = donor_for(case, pool)
        dc = door.door_case(case, args.frames, args.fps, _opt(args.cache), donor, ref_cache=_opt(args.ref_cache))
        copy = door.make_copy(r["kind"], dc.source)
        if copy is None:
            continue
        T = len(copy.frames)
        ts = (T // 3, 2 * T // 3, T - 1)
        x0, y0, x1, y1 = _bbox([copy.frames[t] for t in ts] + [dc.ref.frames[int(copy.src[t])] for t in ts])
        tiles = []
        for t in ts:
            a = _tile(copy.frames[t][y0:y1, x0:x1])
            b = _tile(dc.ref.frames[int(copy.src[t])][y0:y1, x0:x1])
            cv2.putText(a, f"{r['kind']} t={t}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
            cv2.putText(b, "clean", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (90, 90, 90), 1, cv2.LINE_AA)
            tiles += [a, b, np.full((a.shape[0], 6, 3), 40, np.uint8)]
        label = f"{r['case']}  {r['kind']}  recovery {r['recovery']:.2f}  damage {r['damage']:.2f}"
        strips.append((label, np.concatenate(tiles, axis=1)))
    if strips:
        w = max(900, *(s.shape[1] for _, s in strips))
        out = []
        for label, s in strips:
            bar = np.full((24, w, 3), 255, np.uint8)
            cv2.putText(bar, label, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
            out += [bar, np.pad(s, ((0, 0), (0, w - s.shape[1]), (0, 0)), constant_values=255)]
        write_png(path, np.concatenate(out, axis=0))


def _bbox(frames: list[np.ndarray], margin: int = 16) -> tuple[int, int, int, int]:
    """x0, y0, x1, y1 of what is not background (the top-left pixel's colour) in any of the frames."""
    m = np.any([np.abs(f.astype(int) - f[0, 0].astype(int)).max(axis=-1) > 12 for f in frames], axis=0)
    ys, xs = np.nonzero(m)
    H, W = m.shape
    if not len(xs):
        return 0, 0, W, H
    return max(0, xs.min() - margin), max(0, ys.min() - margin), min(W, xs.max() + margin), min(H, ys.max() + margin)


def _tile(img: np.ndarray, height: int = 240) -> np.ndarray:
    s = height / img.shape[0]
    return cv2.resize(img, (max(1, round(img.shape[1] * s)), height), interpolation=cv2.INTER_AREA)


def _opt(p: Path) -> Path | None:
    return p if str(p) else None


def _write(out: Path, text: str, rows: list[dict]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text + "\n")
    if rows:
        fields = list(dict.fromkeys(k for r in rows for k in r))
        with open(out / "results.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            w.writerows(rows)
        dr.plot_roc(dr.roc_data(rows), out)


def main() -> None:
    args = _parser().parse_args()
    dirs = [Path(d) for d in args.dirs.split(",") if d]
    cases, notes = bm.discover_cases(dirs, args.assets, args.clips, args.per_rig)
    pool, _ = bm.discover_cases(dirs, per_rig=1)  # every rig: the other_model copies' sources
    kinds = door.select_kinds(args.kinds)
    if args.list:
        for c in cases:
            print(f"{c.name}\tdonor {getattr(donor_for(c, pool), 'name', '-')}")
        print(f"{len(cases)} clips over {len({c.asset for c in cases})} rigs; kinds: {', '.join(kinds)}")
        return
    code = (door.code_hash(), door.extract_hash())
    jobs = [
        (c, donor_for(c, pool), kinds, args.frames, args.fps, _opt(args.cache), _opt(args.ref_cache))
        + (args.through_file, args.solver, args.lift, code, args.cached_only)
        for c in cases
    ]
    t0 = time.perf_counter()
    results = _run(jobs, args.jobs, t0)
    order = {c.name: i for i, c in enumerate(cases)}
    rows, infos = [], []
    for name, r, info, n, err in sorted(results, key=lambda x: order[x[0]]):
        rows += r
        infos += [info] if info else []
        notes += n + ([f"{name}: {err}"] if err else [])
    door.rejudge(rows)  # today's thresholds on every row's values, cached or not
    dr.add_damage(rows)
    text = _report(args, cases, kinds, rows, infos, notes)
    text.append(f"total {time.perf_counter() - t0:.0f} s")
    print("\n".join(text))
    if args.out is not None:
        _write(args.out, "\n".join(text), rows)
        by_name = {c.name: c for c in cases}
        misses, refusals = dr.worst(rows, args.sheets)
        contact_sheet(misses, by_name, pool, args, args.out / "misses.png")
        contact_sheet(refusals, by_name, pool, args, args.out / "false_refusals.png")


if __name__ == "__main__":
    main()

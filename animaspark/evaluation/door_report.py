"""The door benchmark's tables and figures (scripts/door_bench.py writes them; rows come from door.door_row):
pass rates of faithful copies, catch rates of damaging failures, ROC curves per check, the ranking's Spearman
correlation with recovery, and the worst misses and false refusals.

Rows are plain dicts. Checks are read generically off the columns: pass_<check> (QualityReport.passed),
score_<check> (QualityReport.scores, higher is better), value_<key> (QualityReport.values), so a new check
appears without a change here. damage = recovery of the clip's clean faithful copy ('none', memory route)
minus the row's recovery; failures count as damaging when damage > DAMAGE_BAR.

Shape legend (N rows of one group): scores N, refused N bool; an ROC curve is K thresholds x (false
refusal rate, catch rate).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from ..quality.verdict import QualityConfig
from .door import rejudge

DAMAGE_BAR = 0.3  # the bar: a failure that costs more recovery than this must be refused or flagged
SETS = ("all", "assets", "wide")
# The thresholds the held-out check chooses again on each fold: QualityConfig field -> (the value it bounds,
# the side faithful copies lie on). The others (counts, pixels, the plane) are not fitted to the bench.
FITTED = {
    "min_frame0_found": ("early_found", "min"),
    "min_visible": ("visible", "min"),
    "max_lost_fraction": ("lost_run", "max"),
    "min_in_silhouette": ("in_silhouette", "min"),
    "max_sync_lead": ("sync_lead", "max"),
    "min_frame0_psnr": ("frame0_psnr", "min"),
}
HOLDOUT_Q = 0.01  # a fold's threshold starts at this quantile of its training faithful values (their edge)


def damaging(r: dict) -> bool:
    """A failure copy that costs more recovery than DAMAGE_BAR (one the door must refuse or flag)."""
    return r["family"] == "failure" and r.get("damage", 0) > DAMAGE_BAR


def add_damage(rows: list[dict]) -> None:
    """damage (in place) = the clip's 'none' recovery (memory route) minus the row's; NaN without either."""
    clean = {r["case"]: r["recovery"] for r in rows if r["kind"] == "none" and r.get("route", "memory") == "memory"}
    for r in rows:
        r["damage"] = float(clean.get(r["case"], np.nan) - r["recovery"])


def check_names(rows: list[dict]) -> list[str]:
    """The checks (pass_* columns), in the order they first appear."""
    return list(dict.fromkeys(k[5:] for r in rows for k in r if k.startswith("pass_")))


def refused_by(r: dict, check: str) -> bool:
    """Whether `check` ('door', 'registration' or a quality check) refuses the row; a row the pipeline could
    not extract is refused by the door and by no single check."""
    if check == "door":
        return not r.get("passed", False)
    if check == "registration":
        return bool(r.get("reg_refused", False))
    return r.get(f"pass_{check}") is False or r.get(f"pass_{check}") == "False"


def _rate(rows: list[dict], check: str, refused: bool) -> float:
    if not rows:
        return float("nan")
    return float(np.mean([refused_by(r, check) == refused for r in rows]))


def _fmt(x: float, d: int = 2) -> str:
    return "" if x is None or not np.isfinite(x) else f"{x:.{d}f}"


def _in_set(rows: list[dict], s: str) -> list[dict]:
    return rows if s == "all" else [r for r in rows if r.get("set") == s]


def memory_rows(rows: list[dict]) -> list[dict]:
    return [r for r in rows if r.get("route", "memory") == "memory"]


def faithful_table(rows: list[dict], which: str = "all") -> str:
    """Pass rate of the faithful copies per rung: the whole door, registration, each check (over `which`:
    all, assets or wide), with the mean recovery and damage."""
    rows = _in_set([r for r in memory_rows(rows) if r["family"] == "faithful"], which)
    checks = check_names(rows)
    head = ["rung", "n", "door", "registration", *checks, "mean recovery", "mean damage"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    kinds = list(dict.fromkeys(r["kind"] for r in rows))
    for k in [*kinds, "all faithful"]:
        sel = rows if k == "all faithful" else [r for r in rows if r["kind"] == k]
        cells = [_fmt(_rate(sel, c, False)) for c in ["door", "registration", *checks]]
        rec = np.nanmean([r["recovery"] for r in sel]) if sel else np.nan
        dmg = np.nanmean([r["damage"] for r in sel]) if sel else np.nan
        lines.append(f"| {k} | {len(sel)} | " + " | ".join(cells) + f" | {_fmt(rec, 3)} | {_fmt(dmg, 3)} |")
    return "\n".join(lines)


def failure_table(rows: list[dict]) -> str:
    """Catch rate per failure kind over the damaging copies (damage > DAMAGE_BAR): the whole door,
    registration, each check; and the copies of damage <= DAMAGE_BAR apart (how many, how many the door
    caught; n/a: no recovery to label them by)."""
    rows = [r for r in memory_rows(rows) if r["family"] == "failure"]
    checks = check_names(rows)
    head = ["kind", "mode", "n damaging", "door", "registration", *checks, "n <= bar", "caught <= bar", "n/a"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    kinds = list(dict.fromkeys(r["kind"] for r in rows))
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    groups = [(k, [r for r in rows if r["kind"] == k]) for k in kinds]
    groups += [(f"all {m}", [r for r in rows if r["mode"] == m]) for m in modes] + [("all failures", rows)]
    for name, sel in groups:
        bad = [r for r in sel if r["damage"] > DAMAGE_BAR]
        mild = [r for r in sel if r["damage"] <= DAMAGE_BAR]
        na = len(sel) - len(bad) - len(mild)
        cells = [_fmt(_rate(bad, c, True)) for c in ["door", "registration", *checks]]
        mode = sel[0]["mode"] if sel and not name.startswith("all") else ""
        caught = sum(refused_by(r, "door") for r in mild)
        lines.append(f"| {name} | {mode} | {len(bad)} | " + " | ".join(cells) + f" | {len(mild)} | {caught} | {na} |")
    return "\n".join(lines)


def labelled(rows: list[dict]) -> tuple[list[dict], list[dict]]:
    """(faithful rows, damaging failure rows) of the memory route with a recovery."""
    rows = [r for r in memory_rows(rows) if r.get("status") == "ok"]
    faithful = [r for r in rows if r["family"] == "faithful"]
    bad = [r for r in rows if damaging(r)]
    return faithful, bad


def roc_curve(good: np.ndarray, bad: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Refuse below a threshold on a score (higher: better) swept over every value: (false refusal rates K,
    catch rates K, area under the curve)."""
    thr = np.unique(np.concatenate([good, bad, [np.inf]]))
    thr = np.concatenate([[-np.inf], thr])
    fr = np.array([(good < t).mean() if len(good) else np.nan for t in thr])
    ca = np.array([(bad < t).mean() if len(bad) else np.nan for t in thr])
    auc = float(np.trapezoid(ca, fr)) if len(good) and len(bad) else float("nan")
    return fr, ca, auc


def _score(r: dict, check: str) -> float:
    """The score an ROC sweeps: the check's score_*, or for the door QualityReport.total with a registration
    refusal below every total."""
    if check == "door":
        return -np.inf if r.get("reg_refused") else float(r.get("total", np.nan))
    return float(r.get(f"score_{check}", np.nan))


def roc_data(rows: list[dict]) -> dict[str, dict]:
    """Per check with a score (and 'door'): the curve, its AUC and the operating point of today's thresholds."""
    faithful, bad = labelled(rows)
    out = {}
    for c in ["door", *[c for c in check_names(rows) if any(f"score_{c}" in r for r in rows)]]:
        g = np.array([_score(r, c) for r in faithful])
        b = np.array([_score(r, c) for r in bad])
        fr, ca, auc = roc_curve(g[np.isfinite(g) | (g == -np.inf)], b[np.isfinite(b) | (b == -np.inf)])
        point = (_rate(faithful, c, True), _rate(bad, c, True))
        out[c] = {"fr": fr, "catch": ca, "auc": auc, "point": point}
    out["registration"] = {"point": (_rate(faithful, "registration", True), _rate(bad, "registration", True))}
    return out


def roc_table(roc: dict[str, dict], n_faithful: int, n_bad: int) -> str:
    lines = [
        f"Over {n_faithful} faithful copies and {n_bad} damaging failures (memory route). Today's point: the "
        "check's own threshold; AUC: refusing below a threshold on its score (door: QualityReport.total, "
        "registration refusals lowest), swept.",
        "",
        "| check | AUC | false refusals today | catch today |",
        "|---|---|---|---|",
    ]
    for c, d in roc.items():
        lines.append(f"| {c} | {_fmt(d.get('auc', np.nan))} | {_fmt(d['point'][0])} | {_fmt(d['point'][1])} |")
    return "\n".join(lines)


def plot_roc(roc: dict[str, dict], out_dir: Path) -> list[Path]:
    """roc_<check>.png per check, roc_door.png and roc_all.png (every curve on one plot)."""
    import matplotlib  # lazily: only the figures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    curves = {c: d for c, d in roc.items() if "fr" in d}
    for name, sel in [*[(c, {c: d}) for c, d in curves.items()], ("all", roc)]:
        fig, ax = plt.subplots(figsize=(5, 5), dpi=100)
        for c, d in sel.items():
            if "fr" in d:
                (ln,) = ax.step(d["fr"], d["catch"], where="post", label=f"{c} (AUC {_fmt(d['auc'])})")
                color = ln.get_color()
            else:
                color = "k"
            ax.plot(*d["point"], "o", color=color, label=f"{c} today" if "fr" not in d else None)
        ax.plot([0, 1], [0, 1], ":", color="grey", lw=0.8)
        ax.set(xlim=(-0.02, 1.02), ylim=(-0.02, 1.02), xlabel="false refusals (faithful copies)")
        ax.set(ylabel=f"catch rate (failures, damage > {DAMAGE_BAR})", title=f"ROC: {name}")
        ax.legend(fontsize=7, loc="lower right")
        fig.tight_layout()
        p = out_dir / f"roc_{name}.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    return paths


def gate_order(r: dict) -> float:
    """The order best-of-K picks candidates in (stages.choose_video): the passing ones first, then by total."""
    return float(bool(r.get("passed"))) + float(r["total"])


def spearman_summary(rows: list[dict], key) -> dict:
    """Spearman(key(row), recovery) per clip over its copies (>= 3): their mean and median, and pooled."""
    per = {}
    for case in dict.fromkeys(r["case"] for r in rows):
        sel = [r for r in rows if r["case"] == case and np.isfinite(r["recovery"])]
        if len(sel) >= 3:
            per[case] = float(spearmanr([key(r) for r in sel], [r["recovery"] for r in sel]).statistic)
    rhos = np.array(list(per.values()), dtype=float)
    pooled = spearmanr([key(r) for r in rows], [r["recovery"] for r in rows]).statistic if len(rows) > 2 else np.nan
    return {
        "clips": len(per),
        "mean": float(np.nanmean(rhos)) if len(rhos) else np.nan,
        "median": float(np.nanmedian(rhos)) if len(rhos) else np.nan,
        "pooled": float(pooled),
        "per": per,
    }


def ranking(rows: list[dict]) -> tuple[str, dict]:
    """Spearman correlation of QualityReport.total with recovery over each clip's copies (faithful and failed,
    memory route): per clip, their mean and median, and pooled over every row; the same for the order the
    gate picks in (gate_order) and both without the other clips of the rig (which no check reads). Returns
    (table, summary of total over every copy, with the others under 'gate', 'total_seen', 'gate_seen')."""
    rows = [r for r in memory_rows(rows) if r.get("status") == "ok" and np.isfinite(r.get("total", np.nan))]
    seen = [r for r in rows if not r["kind"].startswith("other_clip")]
    summary = spearman_summary(rows, lambda r: r["total"])
    summary["gate"] = spearman_summary(rows, gate_order)
    summary["total_seen"] = spearman_summary(seen, lambda r: r["total"])
    summary["gate_seen"] = spearman_summary(seen, gate_order)
    lines = ["| order | copies | clips | mean | median | pooled |", "|---|---|---|---|---|---|"]
    for name, s, n in [
        ("total", summary, len(rows)),
        ("gate (passing first, then total)", summary["gate"], len(rows)),
        ("total, other clips left out", summary["total_seen"], len(seen)),
        ("gate, other clips left out", summary["gate_seen"], len(seen)),
    ]:
        lines.append(f"| {name} | {n} | {s['clips']} | {_fmt(s['mean'])} | {_fmt(s['median'])} | {_fmt(s['pooled'])} |")
    lines += [
        "",
        "| case | copies | Spearman | highest total: kind | its recovery | best recovery |",
        "|---|---|---|---|---|---|",
    ]
    for case, rho in summary["per"].items():
        sel = [r for r in rows if r["case"] == case and np.isfinite(r["recovery"])]
        best = max(sel, key=lambda r: r["total"])
        lines.append(
            f"| {case} | {len(sel)} | {_fmt(rho)} | {best['kind']} | {_fmt(best['recovery'], 3)} | "
            f"{_fmt(max(r['recovery'] for r in sel), 3)} |"
        )
    return "\n".join(lines), summary


def curation_table(rows: list[dict], failure_rate: float = 0.6, batch: int = 1000) -> str:
    """Curation keeps the clips the door passes: over a teacher batch whose clips fail at `failure_rate`
    (paper §3.2: Seedance about 60%), drawn from the bench's faithful copies and its failures (every
    failure copy, however little it costs the motion, and the damaging ones alone), the share of kept clips
    that are failures and the share of good clips lost, with the counts of a batch of `batch` clips."""
    rows = memory_rows(rows)
    good = [r for r in rows if r["family"] == "faithful"]
    lines = [
        f"A batch of {batch} teacher clips, {failure_rate:.0%} of them failures, drawn as the bench's copies are "
        "(faithful: every rung; failures: every kind): kept = passed by the door.",
        "",
        "| failures counted | faithful | failures | good lost | failures kept | kept | of them failures |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, bad in [
        ("every failure copy", [r for r in rows if r["family"] == "failure"]),
        (
            f"damaging (> {DAMAGE_BAR})",
            [r for r in rows if damaging(r)],
        ),
        (
            "damaging, other clips of the rig left out",
            [r for r in rows if damaging(r) and not r["kind"].startswith("other_clip")],
        ),
    ]:
        if not good or not bad:
            continue
        lost = float(np.mean([not r.get("passed") for r in good]))
        missed = float(np.mean([bool(r.get("passed")) for r in bad]))
        n_good, n_bad = batch * (1 - failure_rate), batch * failure_rate
        kept_good, kept_bad = n_good * (1 - lost), n_bad * missed
        share = kept_bad / max(kept_good + kept_bad, 1e-9)
        lines.append(
            f"| {name} | {len(good)} | {len(bad)} | {_fmt(lost)} ({n_good * lost:.0f}) | {_fmt(missed)} "
            f"({kept_bad:.0f}) | {kept_good + kept_bad:.0f} | {_fmt(share)} |"
        )
    return "\n".join(lines)


def worst(rows: list[dict], n: int = 15) -> tuple[list[dict], list[dict]]:
    """(misses: damaging failures the door let through, most damage first; false refusals: faithful copies
    the door refused, best recovery first)."""
    rows = memory_rows(rows)
    misses = [r for r in rows if damaging(r) and r.get("passed")]
    refusals = [r for r in rows if r["family"] == "faithful" and not r.get("passed")]
    misses.sort(key=lambda r: -r["damage"])
    refusals.sort(key=lambda r: -np.nan_to_num(r["recovery"], nan=-9.0))
    return misses[:n], refusals[:n]


def worst_table(sel: list[dict]) -> str:
    """case, kind, recovery, damage, what refused it (registration's message, failed checks) and every value."""
    values = list(dict.fromkeys(k for r in sel for k in r if k.startswith("value_")))
    head = ["case", "kind", "recovery", "damage", "total", "refused by", *[v[6:] for v in values]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in sel:
        why = [c for c in check_names([r]) if refused_by(r, c)]
        if r.get("reg_refused"):
            why.insert(0, "registration")
        if r.get("status", "ok") != "ok":
            why.append(r["status"][:60])
        cells = [_fmt(float(r.get(v, np.nan)), 3) for v in values]
        lines.append(
            f"| {r['case']} | {r['kind']} | {_fmt(r['recovery'], 3)} | {_fmt(r['damage'], 3)} | "
            f"{_fmt(r.get('total', np.nan), 3)} | {', '.join(why) or '-'} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


def file_table(rows: list[dict]) -> str:
    """The ladder through video=file against the tracker-only (memory) rows: mean recovery of each, their
    difference, the door's pass rate of each (over the clips with both)."""
    file_rows = [r for r in rows if r.get("route") == "file"]
    mem = {(r["case"], r["kind"]): r for r in memory_rows(rows)}
    lines = [
        "| rung | clips | recovery memory | recovery file | file - memory | door memory | door file |",
        "|---|---|---|---|---|---|---|",
    ]
    for k in dict.fromkeys(r["kind"] for r in file_rows):
        pairs = [(mem[(r["case"], k)], r) for r in file_rows if r["kind"] == k and (r["case"], k) in mem]
        if not pairs:
            continue
        a = np.array([m["recovery"] for m, _ in pairs])
        b = np.array([f["recovery"] for _, f in pairs])
        lines.append(
            f"| {k} | {len(pairs)} | {_fmt(np.nanmean(a), 3)} | {_fmt(np.nanmean(b), 3)} | "
            f"{np.nanmean(b) - np.nanmean(a):+.3f} | {_fmt(_rate([m for m, _ in pairs], 'door', False))} | "
            f"{_fmt(_rate([f for _, f in pairs], 'door', False))} |"
        )
    return "\n".join(lines)


def faithful_edge(rows: list[dict], key: str, side: str, q: float = HOLDOUT_Q) -> float:
    """The q-quantile of the faithful rows' value_<key> on the side a threshold refuses (low for 'min')."""
    v = np.array([float(r.get(f"value_{key}", np.nan)) for r in rows if r["family"] == "faithful"], dtype=float)
    v = v[np.isfinite(v)]
    return float(np.quantile(v, q if side == "min" else 1.0 - q)) if len(v) else float("nan")


def shipped_margins(rows: list[dict], cfg: QualityConfig, q: float = HOLDOUT_Q) -> dict[str, float]:
    """How far each FITTED threshold of `cfg` lies beyond the faithful edge of `rows`, outward (>= 0): the
    margin the operating point was chosen with, which each fold keeps."""
    out = {}
    for name, (key, side) in FITTED.items():
        edge, t = faithful_edge(rows, key, side, q), getattr(cfg, name)
        out[name] = max(0.0, edge - t if side == "min" else t - edge) if np.isfinite(edge) else 0.0
    return out


def fitted_config(train: list[dict], cfg: QualityConfig, margins: dict[str, float], q: float = HOLDOUT_Q):
    """`cfg` with each FITTED threshold chosen again from `train`: its faithful edge, pushed out by the margin."""
    out = replace(cfg)
    for name, (key, side) in FITTED.items():
        edge = faithful_edge(train, key, side, q)
        if np.isfinite(edge):
            setattr(out, name, edge - margins[name] if side == "min" else edge + margins[name])
    return out


def holdout(rows: list[dict], cfg: QualityConfig | None = None, q: float = HOLDOUT_Q) -> tuple[str, dict]:
    """Leave one rig out: for each rig, the FITTED thresholds are chosen again from the other rigs' faithful
    copies by the rule of the operating point (their edge, pushed out by cfg's margin over it on every rig)
    and judge the left-out rig's copies. Returns (table of the left-out copies' door pass and catch rates
    against cfg's on the same copies, per-threshold range over the folds)."""
    cfg = cfg or QualityConfig()
    rows = [dict(r) for r in memory_rows(rows)]
    rejudge(rows, cfg)
    margins = shipped_margins(rows, cfg, q)
    held, chosen = [], {name: [] for name in FITTED}
    for rig in dict.fromkeys(r["asset"] for r in rows):
        test = [dict(r) for r in rows if r["asset"] == rig]
        fold = fitted_config([r for r in rows if r["asset"] != rig], cfg, margins, q)
        rejudge(test, fold)
        held += test
        for name in FITTED:
            chosen[name].append(getattr(fold, name))
    by = {(r["case"], r["kind"]): r for r in held}
    pairs = [(r, by[(r["case"], r["kind"])]) for r in rows]
    lines = [
        f"Leave one rig out over {len(chosen['max_sync_lead'])} rigs: each rig judged by thresholds chosen from "
        f"the others ({q:.0%} edge of their faithful values, pushed out by today's margin).",
        "",
        "| copies | n | door today | door held out |",
        "|---|---|---|---|",
    ]
    groups = [("faithful", lambda r: r["family"] == "faithful", False)]
    groups += [(f"damaging {m}", _damaging(m), True) for m in dict.fromkeys(r["mode"] for r in rows)]
    groups += [("damaging, all", _damaging(None), True)]
    summary = {}
    for name, keep, refused in groups:
        sel = [(a, b) for a, b in pairs if keep(a)]
        if sel:
            summary[name] = (_rate([a for a, _ in sel], "door", refused), _rate([b for _, b in sel], "door", refused))
            cells = [f"{x:.3f} ({round(x * len(sel))})" for x in summary[name]]
            lines.append(f"| {name} ({'caught' if refused else 'passed'}) | {len(sel)} | " + " | ".join(cells) + " |")
    rungs = dict.fromkeys(a["kind"] for a, _ in pairs if a["family"] == "faithful")
    worst = min(rungs, key=lambda k: _rate([b for a, b in pairs if a["kind"] == k], "door", False), default=None)
    if worst is not None:
        sel = [(a, b) for a, b in pairs if a["kind"] == worst]
        summary["worst rung"] = (_rate([a for a, _ in sel], "door", False), _rate([b for _, b in sel], "door", False))
        lines.append(
            f"| faithful, worst rung held out: {worst} | {len(sel)} | {summary['worst rung'][0]:.3f} | "
            f"{summary['worst rung'][1]:.3f} |"
        )
    lines += ["", "| threshold | today | margin | held-out min | held-out max |", "|---|---|---|---|---|"]
    for name, vals in chosen.items():
        t = getattr(cfg, name)
        lines.append(f"| {name} | {t:g} | {margins[name]:.3f} | {min(vals):.3f} | {max(vals):.3f} |")
    return "\n".join(lines), summary


def _damaging(mode: str | None):
    def keep(r: dict) -> bool:
        return damaging(r) and mode in (None, r["mode"])

    return keep

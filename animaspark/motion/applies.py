"""Which motion settings a run's config reads: a key of the tracker, kinematics or lift group that only one
tracker, solver or lift mode uses has no effect under the others (kinematics.sigma smooths the direct
solvers' angles; the skeleton solver has its own temporal priors). Runs warn when the command line sets one
that the config does not read, report.json lists them (`inert_settings`), and the sweep pages flag a
swept key that changed nothing (evaluation/ablation.py).

    inert_settings({"kinematics": {"solver": "skeleton", ...}, ...})
    -> {"kinematics.sigma": "no effect with kinematics.solver=skeleton (it applies to direct, procrustes, longest)"}
"""

from __future__ import annotations

from typing import Any

_DIRECT = ("direct", "procrustes", "longest")
_COLOR = ("search_radius", "min_area", "partial_area", "min_rim", "max_jump", "max_color_distance")
_COLOR += ("recolor_every", "recolor_min", "skeleton_prior")
_SKELETON = (
    "robust",
    "robust_px",
    "smooth",
    "velocity",
    "local",
    "rigid",
    "hidden_weight",
    "iterations",
    "max_overlong",
)
_AUTO = ("rig_stretch", "min_px", "margin", "k_noise", "stretch", "drift_share", "max_noise_px")

# key -> (the setting that selects its user, the values under which it is read)
APPLIES: dict[str, tuple[str, tuple[str, ...]]] = {
    "kinematics.sigma": ("kinematics.solver", _DIRECT),
    **{f"kinematics.{k}": ("kinematics.solver", ("skeleton",)) for k in _SKELETON},
    **{f"tracker.{k}": ("tracker.name", ("color",)) for k in _COLOR},
    **{f"tracker.{k}": ("tracker.name", ("lk",)) for k in ("lk_window", "lk_levels", "lk_fb_max")},
    **{f"tracker.{k}": ("tracker.name", ("cotracker3",)) for k in ("checkpoint", "download", "hub_repo", "hub_model")},
    **{f"lift.{k}": ("lift.mode", ("depth", "auto")) for k in ("translate_stretch", "noise_px", "depth_order")},
    **{f"lift.{k}": ("lift.mode", ("auto",)) for k in _AUTO},
}


def _get(cfg: dict[str, Any], dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def inert_settings(cfg: dict[str, Any]) -> dict[str, str]:
    """key -> why it has no effect under this config (the composed config as a plain dict)."""
    out = {}
    for key, (selector, values) in APPLIES.items():
        chosen = _get(cfg, selector)
        if chosen is not None and _get(cfg, key) is not None and str(chosen) not in values:
            out[key] = f"no effect with {selector}={chosen} (it applies to {selector}={', '.join(values)})"
    return out


def overridden_inert(cfg: dict[str, Any], overrides: list[str]) -> dict[str, str]:
    """The inert settings the command line itself sets (what a run warns about)."""
    inert = inert_settings(cfg)
    given = {o.split("=", 1)[0].lstrip("+~") for o in overrides if "=" in o}
    return {k: why for k, why in inert.items() if k in given}

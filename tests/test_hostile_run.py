"""Hostile run-level corpus (issue 12): seeded generated cases against the run's edges, each asserting
the one-line error (exit 2, no traceback) or the warned repair, and that nothing is left behind.

Config values (types, ranges, bools read as strings), Hydra's own errors, prompts, video files that
are directories / FIFOs / devices / not videos / too long / framed differently, corrupted caches,
stale temp files, a run dir that is a file, read-only or on a full disk, and interrupts.

Most cases run in ONE worker process (this file run as a script) under a 4 GiB address-space cap,
each through the same path as the CLI (infer.preflight, Hydra's compose, cli.run_entry, pipeline.run);
the few that need a process of their own (signals, file-size limits, mounts) use the real CLI.
The model-file half of the corpus is tests/test_hostile_model.py.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import random
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
import traceback
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest
from omegaconf import OmegaConf

import animaspark.config as config
from animaspark.assets.load import load_rig
from animaspark.assets.rignet import write_rignet
from animaspark.cli import run_entry
from animaspark.io import read_video, write_video
from animaspark.pipeline import run

REPO = Path(__file__).resolve().parents[1]
SEED = 12
AS_CAP = 4 << 30  # bytes of address space a case may use
CASE_LIMIT_S = 60.0
SHARED = Path(os.environ.get("ANIMASPARK_SHARED", REPO.parent / "shared")) / "assets"
FOX = SHARED / "fox_quaternius.glb"
SIMPLE = SHARED / "rigged_simple.glb"
# a small fox render: quick, and its 51 joints' disks are big enough to detect and register
SMALL = ["render.width=320", "render.height=192", "render.joint_radius=0.03", "progress=false", "export.preview=false"]
FROM_TEMPLATE = "camera.from_render={template}/render.json"  # the camera of the run that made the video
REF = [f"model.path={FOX}", "camera.view=-x", "video=reference", "video.clip=Walk", "video.num_frames=9", *SMALL]


@dataclass
class Case:
    id: str
    overrides: list[str]
    expect: str = "error"  # error (exit 2, one line) | ok (exit 0) | warn (exit 0 and a warning)
    needle: str = ""  # the error (or warning) line contains it
    setup: str = ""  # a worker function preparing the case's folder (inputs, an earlier run)
    keep: tuple[str, ...] = ()  # what an error may leave in the run dir
    cache: dict = field(default_factory=dict)  # expected report.json cache statuses
    limit_s: float = CASE_LIMIT_S


# ----------------------------------------------------------------------------------------- cases
# (override key, bad value, what the line names); the background config is drawn at random per case
BAD_VALUES = [
    ("seed", "abc", "seed: expected an integer"), ("seed", "1.5", "seed: expected an integer"),
    ("seed", "-1", "seed: expected an integer >= 0"), ("seed", "true", "seed: expected an integer"),
    ("seed", "[1,2]", "seed: expected an integer"), ("seed", "1e30", "seed"),
    ("num_candidates", "0", "num_candidates: expected an integer >= 1"), ("num_candidates", "-3", "num_candidates"),
    ("num_candidates", "2.5", "num_candidates: expected an integer"), ("num_candidates", "many", "num_candidates"),
    ("num_candidates", "1000", "num_candidates"),
    ("quality_gate", "no", "quality_gate: expected true or false, got 'no'"),
    ("quality_gate", "off", "quality_gate: expected true or false"), ("quality_gate", "yes", "quality_gate"),
    ("quality_gate", "1", "quality_gate: expected true or false"), ("quality_gate", "0", "quality_gate"),
    ("cache", "off", "cache: expected true or false, got 'off'"), ("cache", "no", "cache"), ("cache", "2", "cache"),
    ("progress", "off", "progress: expected true or false"),
    ("stage", "dance", "stage: expected one of"), ("stage", "3", "stage: expected one of"),
    ("render.width", "40000", "render.width: expected an integer >= 16 and <= 4096"),
    ("render.height", "40000", "render.height: expected an integer >= 16 and <= 4096"),
    ("render.width", "0", "render.width"), ("render.width", "-832", "render.width"),
    ("render.width", "wide", "render.width: expected an integer"), ("render.height", "480.5", "render.height"),
    ("render.height", "8", "render.height"), ("render.width", "1e9", "render.width"),
    ("render.joint_radius", "-0.01", "render.joint_radius: expected a number > 0.0"),
    ("render.joint_radius", "0", "render.joint_radius"), ("render.joint_radius", "3", "render.joint_radius"),
    ("render.joint_radius", "nan", "render.joint_radius: expected a finite number"),
    ("render.joint_radius", "inf", "render.joint_radius"), ("render.joint_radius", "big", "render.joint_radius"),
    ("render.bone_width", "-1", "render.bone_width"), ("render.mesh_alpha", "1.5", "render.mesh_alpha"),
    ("render.mesh_alpha", "-0.1", "render.mesh_alpha"),
    ("render.background", "[1,1]", "render.background: expected a list of 3 values"),
    ("render.background", "[2,0,0]", "render.background[0]"), ("render.background", "white", "render.background"),
    ("render.bone_color", "[0.5,nan,0.5]", "render.bone_color[1]"),
    ("render.mesh_color", "pink", "render.mesh_color: expected one of material, grey"),
    ("render.joints", "some", "render.joints"), ("render.colors.n_candidates", "0", "render.colors.n_candidates"),
    ("render.colors.min_chroma", "2", "render.colors.min_chroma"), ("render.colors", "7", "render.colors"),
    ("render.max_joints", "0", "render.max_joints"),
    ("camera.margin", "0.7", "camera.margin"), ("camera.margin", "-1", "camera.margin"),
    ("camera.yfov_deg", "0", "camera.yfov_deg"), ("camera.yfov_deg", "200", "camera.yfov_deg"),
    ("camera.projection", "fisheye", "camera.projection"), ("camera.motion_room", "-0.2", "camera.motion_room"),
    ("export.sheet_frames", "0", "export.sheet_frames"), ("export.bvh", "maybe", "export.bvh"),
    ("export.keep_clips", "no", "export.keep_clips"),
    ("tracker.lk_window", "1", "tracker.lk_window"), ("tracker.search_radius", "0", "tracker.search_radius"),
    ("tracker.max_color_distance", "-0.3", "tracker.max_color_distance"),
    ("kinematics.sigma", "-1", "kinematics.sigma: expected a number >= 0"),
    ("kinematics.iterations", "2.5", "kinematics.iterations"), ("kinematics.hidden_weight", "nan", "kinematics"),
    ("lift.stretch", "-0.5", "lift.stretch"), ("quality.min_visible", "2", "quality.min_visible"),
    ("quality.max_extra_disks", "-1", "quality.max_extra_disks"),
]  # fmt: skip
# the same for the video group, which depends on the backend
BAD_VIDEO = {
    "reference": [("video.fps", "0", "video.fps: expected a number > 0.0"), ("video.fps", "-16", "video.fps"),
                  ("video.fps", "inf", "video.fps"), ("video.fps", "nan", "video.fps"), ("video.fps", "fast", "video.fps"),
                  ("video.num_frames", "100000", "video.num_frames: expected at most"),
                  ("video.num_frames", "-1", "video.num_frames"), ("video.num_frames", "1.5", "video.num_frames"),
                  ("video.num_frames", "1", "video.num_frames: expected at least 2"), ("video.crf", "99", "video.crf"),
                  ("video.loop", "sometimes", "video.loop"), ("video.extra", "5", "video.extra")],
    "synthetic": [("video.fps", "0", "video.fps"), ("video.num_frames", "100000", "video.num_frames: expected at most"),
                  ("video.num_frames", "1", "video.num_frames"), ("video.num_frames", "9.5", "video.num_frames"),
                  ("video.fps", "-1e-9", "video.fps"), ("video.crf", "-1", "video.crf")],
    "file": [("video.num_frames", "5000000", "video.num_frames"), ("video.register", "off", "video.register"),
             ("video.frame0_psnr_warn", "-5", "video.frame0_psnr_warn")],
}  # fmt: skip
BACKGROUNDS = [
    [f"model.path={SIMPLE}", "stage=render"],
    [f"model.path={FOX}", "stage=render", "camera.view=-x"],
    ["model=dog", "stage=export", "prompt=a dog walking"],
    [f"model.path={FOX}", "video=reference", "video.clip=Walk", "stage=track"],
]
VIDEO_BG = {
    "reference": [f"model.path={FOX}", "video=reference", "video.clip=Walk", "stage=export"],
    "synthetic": ["model=dog", "prompt=a dog walking", "stage=track"],
    "file": [f"model.path={FOX}", "video=file", "video.path=/nonexistent.mp4", "stage=track"],
}
# ranged numeric fields for generated out-of-range values: (key, lowest allowed, highest allowed, integer)
RANGED = [("render.width", 16, 4096, True), ("render.height", 16, 4096, True), ("render.mesh_alpha", 0, 1, False),
          ("render.joint_radius", 0, 0.25, False), ("render.bone_width", 0, 0.25, False),
          ("camera.margin", 0, 0.5, False), ("camera.yfov_deg", 0, 180, False), ("seed", 0, 2**32 - 1, True),
          ("num_candidates", 1, 64, True), ("render.colors.min_value", 0, 1, False),
          ("export.sheet_frames", 1, 64, True)]  # fmt: skip

HYDRA_CASES = [
    (["model=wolf"], "Could not find 'model/wolf'"), (["render=huge"], "Could not find 'render/huge'"),
    (["foo=1"], "Could not override 'foo'"), (["render.nope=3"], "Could not override 'render.nope'"),
    (["prompt=a dog, running"], "a comma makes this a sweep"), (["prompt=un chien très rapide"], "quote the value"),
    (["prompt=it's a dog"], "quote the value"), (["prompt=犬が走る"], "prompt_file"),
    (["model.path=a=b=c]"], "command line"), (["+render.foo=1"], "render.foo: unknown key"),
    (["~model"], "command line"), (["video=nope"], "Could not find 'video/nope'"),
    (["hydra.run.dir=/proc/nowhere/run"], "hydra.run.dir"), (["model.name=${oops}"], "oops"),
]  # fmt: skip

VIDEO_PATHS = [  # (case id, setup, needle)
    ("dev_zero", "", "expected a regular file, got a device"),
    ("directory", "video_dir", "expected a regular file, got a directory"),
    ("fifo", "video_fifo", "expected a regular file, got a FIFO"),
    ("missing", "", "video.path: file does not exist"),
    ("under_a_file", "video_under_file", "does not exist"),
    ("empty_file", "video_empty", "expected a decodable video"),
    ("text_file", "video_text", "expected a decodable video"),
    ("random_bytes", "video_random", "expected a decodable video"),
    ("truncated", "video_truncated", "video"),
    ("one_frame", "video_one_frame", "expected a video of at least 2 frames"),
    ("blank", "video_blank", "frame 0: cannot register it to conditioning.png"),
    ("noise", "video_noise", "frame 0: cannot register it"),
    ("too_far", "video_half_size", "frame 0: cannot register it"),
    ("too_long", "video_long", "video.num_frames"),
]
CACHE_CORRUPTIONS = [  # (setup, the stage that must be recomputed, warning needle)
    ("corrupt_track_npz", "track", "track.npz"), ("truncate_track_npz", "track", "track.npz"),
    ("garbage_render_json", "render", "render.json"), ("render_json_missing_keys", "render", "render.json"),
    ("render_json_list", "render", "render.json"), ("corrupt_video_npz", "video", "video.npz"),
    ("garbage_key_file", "track", "track.key"), ("empty_key_file", "video", "video.key"),
    ("corrupt_motion_report", "motion", "motion_report.json"), ("swap_conditioning_png", "render", "conditioning.png"),
]  # fmt: skip
PROMPT_FILES = [  # (setup, expect, needle)
    ("prompt_unicode", "ok", ""),
    ("prompt_missing", "error", "prompt_file: file does not exist"),
    ("prompt_dir", "error", "prompt_file: expected a regular file, got a directory"),
    ("prompt_fifo", "error", "prompt_file: expected a regular file, got a FIFO"),
    ("prompt_latin1", "error", "prompt_file: expected UTF-8 text"),
    ("prompt_empty", "error", "prompt_file: expected a text prompt"),
    ("prompt_huge", "error", "prompt_file: expected a text file of at most"),
    ("prompt_and_file", "error", "expected either prompt or prompt_file"),
]


def generate_cases(seed: int = SEED) -> list[Case]:
    rng = random.Random(seed)
    return [*_config_cases(rng), *_file_video_cases(), *_cache_cases(), *_input_cases()]


def _config_cases(rng: random.Random) -> list[Case]:
    """Bad config values from the tables, then generated ones: ranged fields just or far outside their
    range, Hydra's own errors and unknown keys (rng drawn in this order)."""
    cases: list[Case] = []
    for i, (key, val, needle) in enumerate(BAD_VALUES):
        bg = rng.choice(BACKGROUNDS)
        cases.append(Case(f"config-{i:02d}-{key}={val}", [*bg, f"{key}={val}"], needle=needle))
    for backend, table in BAD_VIDEO.items():
        for i, (key, val, needle) in enumerate(table):
            cases.append(
                Case(f"video-{backend}-{i:02d}-{key}={val}", [*VIDEO_BG[backend], f"{key}={val}"], needle=needle)
            )
    for i in range(40):  # generated: a ranged field just outside its range, or far outside
        key, lo, hi, integer = rng.choice(RANGED)
        side = rng.choice(["lo", "hi"])
        off = rng.choice([1, 2, 10, 1000, 1e6]) if integer else rng.choice([1e-3, 0.5, 10.0, 1e9])
        val = (lo - off if side == "lo" else hi + off) if key != "render.joint_radius" or side == "hi" else -off
        val = int(val) if integer else float(val)
        cases.append(Case(f"range-{i:02d}-{key}={val}", [*rng.choice(BACKGROUNDS), f"{key}={val}"], needle=key))
    for i, (ov, needle) in enumerate(HYDRA_CASES):
        cases.append(Case(f"hydra-{i:02d}", [*BACKGROUNDS[0], *ov], needle=needle))
    for i in range(6):  # generated unknown keys and groups
        word = "".join(rng.choice("abcdefghijklmnopqrstuvwxyz") for _ in range(rng.randint(3, 9)))
        grp = rng.choice(["render", "camera", "video", "tracker", "kinematics", "export"])
        needle = f"{grp}.{word}: unknown key"
        cases.append(Case(f"hydra-unknown-{i}-{grp}.{word}", [*BACKGROUNDS[0], f"+{grp}.{word}=1"], needle=needle))
    return cases


def _file_overrides(path: str = "{case}/in.mp4", *extra: str, stage: str = "track") -> list[str]:
    """A video=file run on the template's render (the fox's Walk), small."""
    ov = [*REF[:2], "video=file", f"video.path={path}", *extra, "model.base_pose=Walk", FROM_TEMPLATE, *SMALL]
    return ov + ([f"stage={stage}"] if stage else [])


def _file_video_cases() -> list[Case]:
    """Hostile video files, then faithful ones: too long (capped), rescaled and shifted, a frozen video
    through the quality gate (on and off)."""
    cases = [
        Case(
            f"file-{cid}",
            _file_overrides("/dev/zero" if cid == "dev_zero" else "{case}/in.mp4"),
            needle=needle,
            setup=setup or "render_template",
        )
        for cid, setup, needle in VIDEO_PATHS
    ]
    long = _file_overrides("{case}/in.mp4", "video.num_frames=12")
    cases.append(Case("file-too-long-capped", long, expect="ok", setup="video_long"))
    cases.append(Case("file-rescaled-shifted", _file_overrides(), expect="ok", setup="video_moved"))
    gate = _file_overrides(stage="")
    keep = ("report.json", "candidates")
    cases.append(Case("file-quality-gate", gate, needle="fails the quality checks", setup="video_frozen", keep=keep))
    gate_off = [*gate[: -len(SMALL)], "quality_gate=false", *SMALL]
    cases.append(Case("file-quality-gate-off", gate_off, expect="ok", setup="video_frozen"))
    return cases


def _cache_cases() -> list[Case]:
    """A stage's cached outputs corrupted (that stage is recomputed with a warning), intact, stale temps."""
    cases = [
        Case(
            f"cache-{setup}",
            [*REF, "stage=track"],
            expect="warn",
            needle=needle,
            setup=setup,
            cache={stage: "computed"},
        )
        for setup, stage, needle in CACHE_CORRUPTIONS
    ]
    reused = {"render": "reused", "video": "reused", "track": "reused"}
    cases.append(Case("cache-intact-reused", [*REF, "stage=track"], expect="ok", setup="copy_template", cache=reused))
    cases.append(Case("stale-temps-swept", [*REF, "stage=track"], expect="ok", setup="stale_temps"))
    return cases


def _input_cases() -> list[Case]:
    """Prompt files, a RigNet folder as the model, run dirs that cannot be, errors after the render."""
    cases = []
    for setup, expect, needle in PROMPT_FILES:
        both = ["prompt=a dog"] if setup == "prompt_and_file" else []
        ov = [*BACKGROUNDS[0], "prompt_file={case}/prompt.txt", *both]
        cases.append(Case(f"prompt-{setup}", ov, expect=expect, needle=needle, setup=setup))
    rignet = ["model.path={case}/fox_rignet", "stage=render", *SMALL]
    cases.append(Case("rignet-folder", rignet, expect="ok", setup="rignet_folder"))
    is_file, under_file = "hydra.run.dir: expected a folder, got a file", "hydra.run.dir: expected a folder, but"
    cases.append(Case("rundir-is-a-file", [*BACKGROUNDS[0]], needle=is_file, setup="rundir_file"))
    cases.append(Case("rundir-under-a-file", [*BACKGROUNDS[0]], needle=under_file, setup="rundir_under_file"))
    cases.append(Case("error-after-render-leaves-nothing", [*REF, "num_candidates=0"], needle="num_candidates"))
    bad_tracker = [*REF, "stage=track", "tracker.name=magic"]
    cases.append(Case("error-in-old-run-dir-keeps-old-files", bad_tracker, needle="tracker", setup="copy_template"))
    return cases


CASES = generate_cases()


# --------------------------------------------------------------------------------- the worker
def _worker_setup(name: str, case_dir: Path, run_dir: Path, template: Path) -> None:
    """Prepare a case's inputs (in case_dir) or its run dir before the run."""
    if name in ("", "render_template"):
        return
    if name == "copy_template" or name.startswith(
        ("corrupt_", "truncate_", "garbage_", "render_json", "empty_key", "swap_", "stale_")
    ):
        _setup_run_dir(name, run_dir, template)
    elif name.startswith("video_"):
        _setup_video(name, case_dir / "in.mp4", case_dir, template)
    elif name.startswith("prompt_"):
        _setup_prompt(name, case_dir / "prompt.txt")
    elif name == "rignet_folder":
        write_rignet(load_rig(FOX), case_dir / "fox_rignet")
    elif name == "rundir_file":
        run_dir.write_text("not a folder")
    elif name == "rundir_under_file":
        (case_dir / "blocker").write_text("x")
    else:
        raise ValueError(f"unknown setup {name}")


def _setup_run_dir(name: str, run_dir: Path, template: Path) -> None:
    """The template's run dir, with one of its stage outputs corrupted (or stale temp files)."""
    shutil.copytree(template, run_dir)
    c = run_dir / ".cache"
    if name == "corrupt_track_npz":
        b = bytearray((c / "track.npz").read_bytes())
        b[len(b) // 2 : len(b) // 2 + 64] = os.urandom(64)
        (c / "track.npz").write_bytes(bytes(b))
    elif name == "truncate_track_npz":
        (c / "track.npz").write_bytes((c / "track.npz").read_bytes()[:200])
    elif name == "garbage_render_json":
        (run_dir / "render.json").write_text('{"frame": {"width": 3')
    elif name == "render_json_missing_keys":
        meta = json.loads((run_dir / "render.json").read_text())
        del meta["joints"]
        (run_dir / "render.json").write_text(json.dumps(meta))
    elif name == "render_json_list":
        (run_dir / "render.json").write_text("[1, 2, 3]")
    elif name == "corrupt_video_npz":
        (c / "video.npz").write_bytes(b"PK\x03\x04" + os.urandom(500))
    elif name == "garbage_key_file":
        (c / "track.key").write_bytes(os.urandom(40))
    elif name == "empty_key_file":
        (c / "video.key").write_text("")
    elif name == "corrupt_motion_report":
        (c / "motion_report.json").write_text("{nope")
    elif name == "swap_conditioning_png":
        img = cv2.imread(str(run_dir / "conditioning.png"))
        cv2.imwrite(str(run_dir / "conditioning.png"), 255 - img)
    elif name == "stale_temps":
        (c / ".video.k2j3h4.tmp.npz").write_bytes(b"half")
        (run_dir / ".report.x8y7.tmp.json").write_text("{")


def _setup_video(name: str, mp4: Path, case_dir: Path, template: Path) -> None:
    """case_dir/in.mp4: not a video, or the template's video made short, blank, moved, frozen, long."""

    def tpl_frames() -> np.ndarray:
        return read_video(template / "video.mp4")[0]

    if name == "video_dir":
        mp4.mkdir()
    elif name == "video_fifo":
        os.mkfifo(mp4)
    elif name == "video_under_file":
        (case_dir / "afile").write_text("x")
        mp4.symlink_to(case_dir / "afile" / "in.mp4")
    elif name == "video_empty":
        mp4.write_bytes(b"")
    elif name == "video_text":
        mp4.write_text("this is not a video\n" * 50)
    elif name == "video_random":
        mp4.write_bytes(np.random.default_rng(1).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    elif name == "video_truncated":
        mp4.write_bytes((template / "video.mp4").read_bytes()[:1500])
    elif name == "video_one_frame":
        write_video(mp4, tpl_frames()[:1], 16)
    elif name == "video_blank":
        write_video(mp4, np.full_like(tpl_frames(), 255), 16)
    elif name == "video_noise":
        f = tpl_frames()
        write_video(mp4, np.random.default_rng(2).integers(0, 256, f.shape, dtype=np.uint8), 16)
    elif name == "video_half_size":
        f = tpl_frames()
        write_video(mp4, np.stack([_similarity(g, 0.5, (0, 0)) for g in f]), 16)
    elif name == "video_long":
        f = tpl_frames()
        write_video(mp4, np.concatenate([f] * 5), 16)  # 45 frames: over the worker's patched 40-frame cap
    elif name == "video_moved":
        f = tpl_frames()
        W = f.shape[2]
        write_video(mp4, np.stack([_similarity(g, 0.95, (0.03 * W, 0)) for g in f]), 16)
    elif name == "video_frozen":  # frame 0 held: nothing moves, the motion check fails
        write_video(mp4, np.repeat(tpl_frames()[:1], 9, axis=0), 16)
    else:
        raise ValueError(f"unknown setup {name}")


def _setup_prompt(name: str, p: Path) -> None:
    """A prompt file: unicode with a BOM, a folder, a FIFO, Latin-1, empty, huge, beside a prompt."""
    if name == "prompt_unicode":
        p.write_text("\ufeffun chien qui court, vite: très vite — 犬が走る\n", encoding="utf-8")
    elif name == "prompt_dir":
        p.mkdir()
    elif name == "prompt_fifo":
        os.mkfifo(p)
    elif name == "prompt_latin1":
        p.write_bytes("un chien très rapide".encode("latin-1"))
    elif name == "prompt_empty":
        p.write_text("  \n")
    elif name == "prompt_huge":
        p.write_text("a dog walking " * 10000)
    elif name == "prompt_and_file":
        p.write_text("a dog walking")


def _similarity(frame: np.ndarray, scale: float, shift: tuple[float, float]) -> np.ndarray:
    H, W = frame.shape[:2]
    c = np.array([(W - 1) / 2, (H - 1) / 2])
    A = np.hstack([scale * np.eye(2), (c - scale * c + np.asarray(shift))[:, None]])
    return cv2.warpAffine(frame, A, (W, H), borderValue=(255, 255, 255))


def _run_one(argv: list[str], run_dir: Path) -> tuple[int, str, dict]:
    """What `python infer.py <argv>` does, in this process: preflight, compose, run_entry."""
    sys.path.insert(0, str(REPO))
    import infer  # the entry point, importable once the repo is on the path (the worker runs as a script)

    err = io.StringIO()
    code = 0
    with contextlib.redirect_stderr(err), warnings.catch_warnings():
        warnings.simplefilter("always")
        try:
            cfg = infer.preflight(argv)  # Hydra's compose, as `python infer.py` runs it
            overrides = [a for a in argv if not a.startswith("hydra.")]
            cfg = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
            run_entry(cfg, run, run_dir, overrides)
        except SystemExit as e:
            code = int(e.code or 0)
        except BaseException:  # what the CLI would print as a traceback
            traceback.print_exc(file=err)
            code = 1
    report = {}
    if (run_dir / "report.json").is_file():
        with contextlib.suppress(ValueError):
            report = json.loads((run_dir / "report.json").read_text())
    return code, err.getvalue(), report


def worker(cases_file: Path, out_file: Path, base: Path) -> None:
    resource.setrlimit(resource.RLIMIT_AS, (AS_CAP, AS_CAP))
    warnings.formatwarning = lambda m, c, f, ln, line=None: f"warning: {m}\n"  # as cli formats AnimaSparkWarning
    cases = [Case(**c) for c in json.loads(cases_file.read_text())]
    # the template: an earlier run (render, video, track) that cache and file-video cases start from
    template = base / "template"
    code, err, _ = _run_one([*REF, "stage=track", f"hydra.run.dir={template}"], template)
    assert code == 0, err
    results = {}
    for c in cases:
        case_dir = base / re.sub(r"[^A-Za-z0-9_.-]", "_", c.id)  # a path Hydra's override grammar takes
        case_dir.mkdir(parents=True)
        run_dir = case_dir / "run"
        if c.setup == "rundir_under_file":
            run_dir = case_dir / "blocker" / "run"
        argv = [a.replace("{case}", str(case_dir)).replace("{template}", str(template)) for a in c.overrides]
        given = [a.split("=", 1)[1] for a in argv if a.startswith("hydra.run.dir=")]
        run_dir = Path(given[0]) if given else run_dir
        argv += [] if given else [f"hydra.run.dir={run_dir}"]
        t0 = time.perf_counter()
        _worker_setup(c.setup, case_dir, run_dir, template)
        before = sorted(str(p.relative_to(run_dir)) for p in run_dir.rglob("*")) if run_dir.is_dir() else []
        cap = config.MAX_VIDEO_BYTES
        if c.setup == "video_long" or c.id == "file-too-long-capped":
            config.MAX_VIDEO_BYTES = 40 * 320 * 192 * 3  # 40 frames at the small render size
        try:
            code, err, report = _run_one(argv, run_dir)
        finally:
            config.MAX_VIDEO_BYTES = cap
        left = sorted(str(p.relative_to(run_dir)) for p in run_dir.rglob("*")) if run_dir.is_dir() else None
        results[c.id] = {
            "code": code,
            "stderr": err,
            "seconds": time.perf_counter() - t0,
            "before": before,
            "left": left,
            "cache": report.get("cache", {}),
            "report": _brief(report),
        }
        out_file.write_text(json.dumps(results))  # as it goes: a crash still reports the cases before it


def _brief(report: dict) -> dict:
    return {
        "prompt": report.get("prompt"),
        "registration": report.get("video", {}).get("registration"),
        "truncated_to": report.get("video", {}).get("truncated_to"),
        "frames": report.get("video", {}).get("frames"),
        "candidates": len(report.get("candidates", [])),
    }


# ----------------------------------------------------------------------------------- the tests
need_assets = pytest.mark.skipif(not FOX.is_file() or not SIMPLE.is_file(), reason="shared assets not available")


@pytest.fixture(scope="module")
def results(tmp_path_factory, case_worker):
    base = tmp_path_factory.mktemp("hostile")
    cases_file, out_file = base / "cases.json", base / "results.json"
    cases_file.write_text(json.dumps([asdict(c) for c in CASES]))
    return case_worker(__file__, [str(cases_file), str(base / "cases")], out_file, len(CASES), 40 * 60)


def _error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("error:")]


def test_corpus_size():
    """Together with tests/test_hostile_model.py the corpus has at least 200 cases."""
    assert len(CASES) >= 150 and len({c.id for c in CASES}) == len(CASES)


@need_assets
@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_hostile_case(results, case):
    r = results[case.id]
    err = r["stderr"]
    assert "Traceback" not in err, err[-3000:]
    assert r["seconds"] < case.limit_s, r["seconds"]
    if case.expect == "error":
        lines = _error_lines(err)
        assert r["code"] == 2, (r["code"], err[-2000:])
        assert len(lines) == 1 and case.needle in lines[0], err[-2000:]
        # nothing this run made is left (files an earlier run left that it did not touch stay)
        left = [p for p in (r["left"] or []) if p.split("/", 1)[0] not in case.keep]
        assert sorted(left) == sorted(p for p in r["before"] if p.split("/", 1)[0] not in case.keep), left
        if case.keep:
            assert "report.json" in (r["left"] or []), r["left"]
    else:
        assert r["code"] == 0, err[-3000:]
        assert not _error_lines(err), err[-2000:]
        if case.expect == "warn":
            warns = [ln for ln in err.splitlines() if ln.startswith("warning:")]
            assert any(case.needle in w for w in warns), err[-2000:]
        for stage, status in case.cache.items():
            assert r["cache"].get(stage) == status, r["cache"]
        assert not [p for p in r["left"] if ".tmp" in Path(p).name], r["left"]  # no temp file survives


@need_assets
def test_repairs_did_what_they_say(results):
    """The ok cases really did the thing: the prompt file's text, the registration, the frame cap."""
    assert results["prompt-prompt_unicode"]["report"]["prompt"] == "un chien qui court, vite: très vite — 犬が走る"
    reg = results["file-rescaled-shifted"]["report"]["registration"]
    # the inverse of "scale 0.95 about the centre, then shift 3% of the width": x = (x' - c - 9.6) / 0.95 + c
    c = (320 - 1) / 2
    assert reg["applied"] and abs(reg["scale"] - 1 / 0.95) < 0.01
    assert abs(reg["shift_px"][0] - (c * (1 - 1 / 0.95) - 0.03 * 320 / 0.95)) < 1.0, reg
    assert results["file-too-long-capped"]["report"]["truncated_to"] == 12
    assert results["file-too-long-capped"]["report"]["frames"] == 12
    assert "conditioning.png" in results["rignet-folder"]["left"]
    assert results["file-quality-gate"]["report"]["candidates"] == 1  # the kept report.json has the scores


# ------------------------------------------------------------------- cases that need a process
def _cli(args: list[str], preexec=None, timeout: float = 120) -> subprocess.CompletedProcess:  # noqa: ANN001
    def limits():
        resource.setrlimit(resource.RLIMIT_AS, (AS_CAP, AS_CAP))
        if preexec is not None:
            preexec()

    env = dict(os.environ, PYTHONWARNINGS="ignore::DeprecationWarning")
    return subprocess.run(
        [sys.executable, str(REPO / "infer.py"), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=REPO,
        preexec_fn=limits,
    )


def _one_line_error(r: subprocess.CompletedProcess, needle: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    lines = _error_lines(r.stderr)
    assert len(lines) == 1 and needle in lines[0], r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "Logging error" not in r.stderr, r.stderr[-2000:]


@need_assets
def test_file_size_limit_is_one_line_and_leaves_nothing(tmp_path):
    """A write the OS refuses (EFBIG under `ulimit -f`, the same path as a full disk) mid-run."""

    def small_files():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4000, 4000))

    out = tmp_path / "run"
    r = _cli([*REF, "stage=render", f"hydra.run.dir={out}"], preexec=small_files)
    _one_line_error(r, "EFBIG")
    assert not out.exists() or not any(out.iterdir()), list(out.iterdir())


def _mount_tmpfs(where: Path, options: str) -> bool:
    """A small tmpfs (a full disk, a read-only file system); False where this user may not mount."""
    where.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True)
    return r.returncode == 0


@need_assets
@pytest.mark.parametrize(
    "kind,options,needle", [("full_disk", "size=48k", "ENOSPC"), ("read_only", "ro,size=1m", "hydra.run.dir")]
)
def test_full_disk_and_read_only_run_dir(tmp_path, kind, options, needle):
    mnt = tmp_path / kind
    if not _mount_tmpfs(mnt, options):
        pytest.skip("cannot mount a tmpfs here (needs root and CAP_SYS_ADMIN)")
    try:
        out = mnt / "run"
        r = _cli([*REF, "stage=render", "render.width=640", "render.height=384", f"hydra.run.dir={out}"])
        _one_line_error(r, needle)
        assert not out.exists() or not any(out.iterdir()), list(out.iterdir())
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


@need_assets
@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_interrupt_removes_what_the_run_made(tmp_path, sig, code):
    """Ctrl-C or SIGTERM after the render stage: no conditioning.png, render.json, .cache/ or half video."""
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONWARNINGS="ignore::DeprecationWarning")
    args = [*REF[:-2], "video.num_frames=400", "render.width=640", "render.height=384"]
    p = subprocess.Popen(
        [sys.executable, str(REPO / "infer.py"), *args, f"hydra.run.dir={out}"],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # as from a terminal: a suite started in the background (`cmd &` in a script) inherits SIGINT ignored,
        # and Python then never raises KeyboardInterrupt
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    t0 = time.time()
    while not (out / "render.json").exists() and p.poll() is None and time.time() - t0 < 60:
        time.sleep(0.05)
    assert p.poll() is None, p.communicate()[1][-2000:]
    time.sleep(0.5)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, (p.returncode, err[-2000:])
    assert "Traceback" not in err, err[-2000:]
    assert not out.exists() or not any(out.iterdir()), sorted(str(q) for q in out.rglob("*"))


def _without_root_file_access() -> list[str]:
    """A command prefix under which permissions apply (root reads every file otherwise)."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("root without setpriv: file permissions cannot be made to apply")
    return ["setpriv", "--bounding-set=-dac_override,-dac_read_search", "--inh-caps=-dac_override,-dac_read_search"]


@need_assets
@pytest.mark.parametrize("what", ["model", "video", "prompt_file", "run_dir", "cache_dir"])
def test_unreadable_and_unwritable_paths(tmp_path, what):
    """chmod 000 inputs and a read-only run dir or .cache/: the one line, exit 2, nothing left."""
    prefix = _without_root_file_access()
    out, locked = tmp_path / "run", tmp_path / "locked"
    args = [f"model.path={SIMPLE}", "stage=render", *SMALL]
    needle = {
        "model": "locked",
        "video": "cannot read it (permission denied)",
        "prompt_file": "permission denied",
        "run_dir": "hydra.run.dir: cannot make or write this folder",
        "cache_dir": "EACCES",
    }[what]
    if what == "model":
        shutil.copy(SIMPLE, locked)
        args[0] = f"model.path={locked}"
    elif what == "video":
        locked.write_bytes(b"\0" * 100)
        args = [*REF[:2], "video=file", f"video.path={locked}", *SMALL, "stage=video"]
    elif what == "prompt_file":
        locked.write_text("a dog walking")
        args.append(f"prompt_file={locked}")
    elif what == "run_dir":
        out = locked / "run"
        locked.mkdir()
    else:
        (out / ".cache").mkdir(parents=True)
        locked = out / ".cache"
    locked.chmod(0o555 if locked.is_dir() else 0)
    before = sorted(out.rglob("*")) if out.exists() else []
    try:
        env = dict(os.environ, PYTHONWARNINGS="ignore::DeprecationWarning", PYTHONDONTWRITEBYTECODE="1")
        r = subprocess.run(
            [*prefix, sys.executable, str(REPO / "infer.py"), *args, f"hydra.run.dir={out}"],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        locked.chmod(0o755 if locked.is_dir() else 0o644)
    _one_line_error(r, needle)
    assert (sorted(out.rglob("*")) if out.exists() else []) == before


@need_assets
def test_sigkill_temp_files_are_swept_by_the_next_run(tmp_path):
    out = tmp_path / "run"
    (out / ".cache").mkdir(parents=True)
    stale = [out / ".cache" / ".video.abc123.tmp.npz", out / ".conditioning.q1w2.tmp.png"]
    for s_ in stale:
        s_.write_bytes(b"half-written")
    r = _cli([f"model.path={SIMPLE}", "stage=render", *SMALL, f"hydra.run.dir={out}"])
    assert r.returncode == 0, r.stderr[-2000:]
    assert not any(s_.exists() for s_ in stale) and (out / "conditioning.png").is_file()


if __name__ == "__main__":  # the worker: python tests/test_hostile_run.py cases.json base_dir results.json
    sys.path.insert(0, str(REPO))
    worker(Path(sys.argv[1]), Path(sys.argv[3]), Path(sys.argv[2]))  # conftest.run_case_worker: results last

"""Localizer settings side by side, query by query: every query of the release protocol localized
with each setting in turn in one process, the order alternating from query to query, so the
machine's drift (up to 30% within minutes here) hits all settings alike.

    python -m bench.localize_settings [--scenes DIR ...] [--embedders E ...]
                                      [--setting NAME=FIELD:VALUE,...] [--name localize_settings]
                                      [--out DIR] [--quiet]

Scenes: the three release scenes by default (`simgen build --rooms 4 --seed 0/1/2`, built under
out/ when missing). Protocol: the release suite's (a map frame every 6th, queries every 12th from
frame 3, same sequence and across lighting). Settings: RegistrationConfig fields, each --setting
one named set (repeatable); without any, `former` (icp_min_overlap 0.05, ransac_max_iterations
100000: the defaults before they changed) and `default` (today's). The first setting is the
reference.

Writes OUT/NAME.md and NAME.json (--out, default out/bench_results; --out bench/results for the
tracked figures): per embedder, protocol and setting the median and
p95 seconds a query (embedding and localization; the frame's perception is the same for every
setting and left out), successes, poses identical to the reference's, queries faster than it,
and the median seconds of FPFH (with normals), RANSAC (with feature matching) and ICP.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import fields
from pathlib import Path

import numpy as np

from bench import common
from simgen.errors import UserError

RELEASE_SEEDS = (0, 1, 2)
FORMER = "former=icp_min_overlap:0.05,ransac_max_iterations:100000"
PROTOCOL = {"map_every": 6, "query_every": 12, "query_offset": 3}  # eval/suites/full.toml's
SWITCH = {"true": True, "1": True, "false": False, "0": False}


def parse_setting(text: str) -> tuple[str, dict]:
    """'NAME=FIELD:VALUE,...' (or 'NAME' alone: the defaults) -> (NAME, RegistrationConfig
    overrides), each value of its field's type (true/false or 1/0 for a switch) and finite."""
    from simgen.options import check_options
    from simgen_eval.registration import RegistrationConfig

    name, _, rest = text.partition("=")
    if not name or not name.isidentifier():
        raise UserError(f"--setting: {text!r} does not start with a name (NAME=FIELD:VALUE,...)")
    types = {f.name: type(getattr(RegistrationConfig(), f.name)) for f in fields(RegistrationConfig)}
    overrides = {}
    for item in filter(None, rest.split(",")):
        key, sep, value = item.partition(":")
        if not sep or key not in types or types[key] not in (int, float, bool):
            raise UserError(f"--setting {name}: {item!r} is not FIELD:VALUE of a numeric or "
                            "true/false RegistrationConfig field")
        if types[key] is bool:
            if value.lower() not in SWITCH:
                raise UserError(f"--setting {name}: {key} = {value!r} is not true or false")
            overrides[key] = SWITCH[value.lower()]
            continue
        try:
            number = types[key](value)
        except ValueError:
            raise UserError(f"--setting {name}: {key} = {value!r} is not a {types[key].__name__}"
                            ) from None
        if not np.isfinite(number):
            raise UserError(f"--setting {name}: {key} = {value!r} is not finite")
        overrides[key] = number
    check_options(RegistrationConfig(**overrides), where=f"--setting {name}")  # before any work
    return name, overrides


def _pose_digest(pose: np.ndarray | None) -> str | None:
    """A short digest of the pose rounded as results.json rounds it: equal digests, equal poses
    (the results file stays small)."""
    import hashlib

    if pose is None:
        return None
    return hashlib.sha1(np.round(pose, 6).astype(np.float64).tobytes()).hexdigest()[:16]


def compare_settings(scene: Path, embedders: list[str], settings: dict[str, dict]) -> list[dict]:
    """One record per query and setting: seconds (embedding + localization), success, the pose's
    digest and the FPFH / RANSAC / ICP seconds. Settings alternate their order from query to query."""
    from simgen.io.dataset import open_scene
    from simgen.threads import one_library_thread
    from simgen_eval.embedders import make_embedder
    from simgen_eval.localize_cmd import LocalizeOptions, _frames, frame_objects
    from simgen_eval.localizer import LocalizerConfig, localize, prepare_memory
    from simgen_eval.memory import MemoryConfig, build_memory
    from simgen_eval.pose_metrics import is_success, query_errors
    from simgen_eval.registration import RegistrationConfig

    thresholds = LocalizeOptions().thresholds()
    ds = open_scene(scene)
    map_seq, other = ds.sequence("seq_00"), ds.sequence("seq_01")
    memory_cfg = MemoryConfig(every=PROTOCOL["map_every"], offset=0, min_pixels=200)
    configs = {name: LocalizerConfig(memory=memory_cfg, registration=RegistrationConfig(**over))
               for name, over in settings.items()}
    map_obs = {f: frame_objects(map_seq, f, world=True, seed=0, min_pixels=200)
               for f in _frames(len(map_seq), PROTOCOL["map_every"], 0)}
    records = []
    with one_library_thread():
        for spec in embedders:
            emb = make_embedder(spec, seed=0)
            memory = build_memory(map_seq, emb, memory_cfg, observations=map_obs)
            for cfg in configs.values():
                prepare_memory(memory, cfg.registration)
            for proto, seq in (("same", map_seq), ("cross", other)):
                frames = _frames(len(seq), PROTOCOL["query_every"], PROTOCOL["query_offset"])
                for k, f in enumerate(frames):
                    objects = frame_objects(seq, f, world=False, seed=0, min_pixels=200)
                    names = list(configs) if k % 2 == 0 else list(configs)[::-1]
                    for name in names:
                        t0 = time.perf_counter()
                        res = localize(objects, emb.embed(objects), memory, configs[name], seed=0)
                        seconds = time.perf_counter() - t0
                        te, re = query_errors(res.pose, seq.poses[f])
                        records.append({
                            "scene": str(scene), "embedder": spec, "protocol": proto, "frame": f,
                            "setting": name, "seconds": seconds,
                            "success": bool(te is not None and is_success(te, re, thresholds)),
                            "pose": _pose_digest(res.pose),
                            "fpfh_s": res.timings["fpfh"], "ransac_s": res.timings["ransac"],
                            "icp_s": res.timings["icp"]})
    return records


def summarize_settings(records: list[dict], names: list[str]) -> list[dict]:
    """Per embedder, protocol and setting: the figures of the table, against names[0]."""
    rows = []
    groups = sorted({(r["embedder"], r["protocol"]) for r in records},
                    key=lambda g: (g[0], g[1] != "same"))
    for embedder, proto in groups:
        by = {n: [r for r in records if (r["embedder"], r["protocol"], r["setting"]) ==
                  (embedder, proto, n)] for n in names}
        ref = by[names[0]]
        for n in names:
            q = by[n]
            sec = np.array([r["seconds"] for r in q])
            rows.append({
                "embedder": embedder, "protocol": proto, "setting": n, "queries": len(q),
                "median_s": float(np.median(sec)), "p95_s": float(np.percentile(sec, 95)),
                "successes": sum(r["success"] for r in q),
                "same_pose": sum(a["pose"] == b["pose"] for a, b in zip(q, ref, strict=True)),
                "faster": sum(a["seconds"] < b["seconds"] for a, b in zip(q, ref, strict=True)),
                "fpfh_median_s": float(np.median([r["fpfh_s"] for r in q])),
                "ransac_median_s": float(np.median([r["ransac_s"] for r in q])),
                "icp_median_s": float(np.median([r["icp_s"] for r in q]))})
    return rows


def markdown(rows: list[dict], settings: dict[str, dict], meta: dict) -> str:
    ref = next(iter(settings))
    lines = [f"Run: `{meta['command']}` ({meta['when']}; load average {meta['load_start']} "
             f"before, {meta['load_end']} after; {meta['cpus']} CPUs).", "",
             "Settings: " + "; ".join(f"`{n}` {over or 'the defaults'}"
                                      for n, over in settings.items()) + ".", "",
             f"| embedder | protocol | setting | queries | median s | p95 s | successes | "
             f"poses as `{ref}` | faster than `{ref}` | FPFH median s | RANSAC median s | "
             "ICP median s |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['embedder']} | {r['protocol']} | {r['setting']} | {r['queries']} | "
                     f"{r['median_s']:.3f} | {r['p95_s']:.3f} | {r['successes']} | "
                     f"{r['same_pose']} | {r['faster']} | {r['fpfh_median_s']:.3f} | "
                     f"{r['ransac_median_s']:.3f} | "
                     f"{r['icp_median_s']:.3f} |")
    lines += ["", "Seconds a query: embedding and localization in one process, each query with "
              "every setting in turn (the order alternating), the frame's perception left out."]
    return "\n".join(lines) + "\n"


def _scenes(args: argparse.Namespace) -> list[Path]:
    if args.scenes:
        for s in args.scenes:
            if not (s / "scene.json").is_file():
                raise UserError(f"--scenes: {s} is not a built scene (no scene.json)")
        return list(args.scenes)
    out = []
    for seed in RELEASE_SEEDS:
        scene = common.ROOT / "out" / f"bench_release_s{seed}"
        if not (scene / "scene.json").is_file():
            common.run_build(scene, "--rooms", "4", "--seed", str(seed))
        out.append(scene)
    return out


def measure(args: argparse.Namespace) -> int:
    common.check_stem("--name", args.name)
    settings = dict(parse_setting(s) for s in (args.setting or [FORMER, "default"]))
    if len(settings) < 2:
        raise UserError("--setting: give at least two differently named settings")
    scenes = _scenes(args)
    meta = {"command": common.command_line("localize_settings", args.argv), "when": common.utc_now(),
            "load_start": round(common.load_1min(), 2), "cpus": os.cpu_count()}
    records = []
    for scene in scenes:
        records += compare_settings(scene, list(args.embedders), settings)
        if not args.quiet:
            print(f"{scene}: done", flush=True)
    meta["load_end"] = round(common.load_1min(), 2)
    rows = summarize_settings(records, list(settings))
    doc = {"meta": meta, "settings": settings, "rows": rows, "records": records}
    text = markdown(rows, settings, meta)
    common.write_result_files(args.out, args.name, doc, text, indent=1)
    print(text, end="")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", type=Path, default=None, metavar="DIR",
                    help="built scenes (default: the release scenes, seeds 0 1 2)")
    ap.add_argument("--embedders", nargs="+", default=["random", "oracle", "colorhist"],
                    metavar="E", help="embedder specs (default random oracle colorhist)")
    ap.add_argument("--setting", action="append", metavar="NAME=FIELD:VALUE,...",
                    help=f"a named set of RegistrationConfig values (repeatable; default "
                         f"'{FORMER}' and 'default')")
    ap.add_argument("--name", default="localize_settings", help="results file stem")
    ap.add_argument("--quiet", action="store_true", help="no line per scene")
    common.results_flag(ap)
    args = ap.parse_args(argv)
    args.argv = argv
    return common.run_main("bench/localize_settings.py", lambda: measure(args))


if __name__ == "__main__":
    sys.exit(main())

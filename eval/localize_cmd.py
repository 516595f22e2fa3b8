"""`simgen localize`: the object-map global-localization benchmark on a built scene.

Protocols (paper section 4, DATOR-synth):
    same   map from every 30th frame of --map-seq, queries every 30th frame offset by 15 of the
           same sequence (the paper's protocol);
    cross  map from --map-seq, queries from another sequence (default: the first other one),
           same query sampling: other trajectory, other lighting.

Writes OUT/results.json (resolved config, one summary per embedder x protocol, one record per
query), OUT/table.md (the paper's Table 2 layout plus latency) and OUT/cdf.png (error CDFs).
Latency per query = perception + embedding + localization, wall clock on this machine
(results.json also has the CPU time of embedding + localization, all threads).
"""

from __future__ import annotations

import argparse
import json
import zlib
from dataclasses import asdict
from pathlib import Path

from simgen.errors import UserError

PROTOCOLS = ("same", "cross", "both")


def add_localize_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="a built scene folder (simgen build --out)")
    p.add_argument("--embedder", nargs="+", default=["oracle", "random", "colorhist"],
                   metavar="E", help="oracle | random | colorhist | random-vit | dator:CKPT "
                   "(default: oracle random colorhist)")
    p.add_argument("--map-seq", default="seq_00", help="mapping sequence (default seq_00)")
    p.add_argument("--query-seq", default=None,
                   help="query sequence (default: the map sequence for 'same', the first other "
                        "sequence for 'cross')")
    p.add_argument("--protocol", choices=PROTOCOLS, default="same",
                   help="same: the paper's protocol; cross: map and queries from different "
                        "sequences; both (default same)")
    p.add_argument("--map-every", type=int, default=30, help="map frame stride (default 30)")
    p.add_argument("--map-offset", type=int, default=0, help="first map frame (default 0)")
    p.add_argument("--query-every", type=int, default=30, help="query frame stride (default 30)")
    p.add_argument("--query-offset", type=int, default=15, help="first query frame (default 15)")
    p.add_argument("--max-queries", type=int, default=0,
                   help="at most this many queries per protocol, evenly spread (0 = all)")
    p.add_argument("--noise", default="none",
                   help="perception noise, e.g. 'drop=0.1,erode=2,dilate=0,merge=0.2' "
                        "(default none)")
    p.add_argument("--min-pixels", type=int, default=200,
                   help="ignore masks smaller than this (default 200)")
    p.add_argument("--k-best", type=int, default=None, help="assignments registered per query")
    p.add_argument("--top-m", type=int, default=None,
                   help="memory candidates kept per detection")
    p.add_argument("--te-threshold", type=float, default=0.6,
                   help="success: translation error below this, metres (default 0.6)")
    p.add_argument("--re-threshold", type=float, default=0.3,
                   help="success: rotation error below this, radians (default 0.3)")
    p.add_argument("--out", type=Path, default=Path("out/localize"),
                   help="output folder (default out/localize)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--overwrite", action="store_true", help="replace existing results in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _check_sequence(ds, name: str):
    """The sequence, after checking it has poses and instance masks."""
    if name not in ds.sequence_names:
        raise UserError(f"unknown sequence {name!r} in {ds.folder} "
                        f"(has: {', '.join(ds.sequence_names)})")
    folder = ds.folder / name
    if not (folder / "groundtruth.txt").is_file():
        raise UserError(f"sequence {name} has no poses (no groundtruth.txt): localization needs "
                        f"a posed dataset")
    if not (folder / "instance").is_dir():
        raise UserError(f"sequence {name} has no instance masks (no instance/ folder)")
    seq = ds.sequence(name)
    seq.instance(0)  # a readable 16-bit mask, else a UserError naming the file
    return seq


def _frames(n: int, every: int, offset: int, cap: int = 0) -> list[int]:
    frames = list(range(offset, n, every))
    if cap and len(frames) > cap:
        import numpy as np

        frames = [frames[i] for i in np.linspace(0, len(frames) - 1, cap).round().astype(int)]
    return frames


def _validate(args) -> None:
    for name in ("map_every", "query_every"):
        if getattr(args, name) < 1:
            raise UserError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("map_offset", "query_offset", "max_queries", "min_pixels"):
        if getattr(args, name) < 0:
            raise UserError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")


def run_localize(args: argparse.Namespace) -> int:
    import time

    import numpy as np

    from eval.embedders import make_embedder
    from eval.localizer import LocalizerConfig, localize
    from eval.memory import MemoryConfig, build_memory
    from eval.perception import PerceptionNoise, sequence_frame_objects
    from eval.pose_metrics import (
        SuccessThresholds,
        is_success,
        plot_error_cdf,
        pose_errors,
        summarize,
    )
    from simgen.dataset import open_scene

    _validate(args)
    thresholds = SuccessThresholds(te_m=args.te_threshold, re_rad=args.re_threshold)
    noise = PerceptionNoise.parse(args.noise)
    ds = open_scene(args.dataset)
    embedders = [make_embedder(spec, seed=args.seed) for spec in args.embedder]  # fail early
    protocols = ["same", "cross"] if args.protocol == "both" else [args.protocol]
    plan = []
    for proto in protocols:
        query_seq = args.query_seq
        if query_seq is None:
            if proto == "same":
                query_seq = args.map_seq
            else:
                others = [s for s in ds.sequence_names if s != args.map_seq]
                if not others:
                    raise UserError(f"protocol cross needs a second sequence besides "
                                    f"{args.map_seq} in {ds.folder}")
                query_seq = others[0]
        plan.append((proto, args.map_seq, query_seq))
    seqs = {name: _check_sequence(ds, name) for _, m, q in plan for name in (m, q)}

    out = Path(args.out)
    if (out / "results.json").exists() and not args.overwrite:
        raise UserError(f"{out} already holds results (use --overwrite to replace them)")

    kwargs = {k: v for k, v in (("k_best", args.k_best), ("top_m", args.top_m)) if v is not None}
    cfg = LocalizerConfig(min_pixels=args.min_pixels,
                          memory=MemoryConfig(every=args.map_every, offset=args.map_offset,
                                              min_pixels=args.min_pixels), **kwargs)

    obs_cache: dict[tuple, tuple[list, float]] = {}

    def observations(seq_name: str, frame: int, world: bool):
        key = (seq_name, frame, world)
        if key not in obs_cache:
            # One generator per (seed, sequence, frame, frame kind): every embedder sees the
            # same degraded masks, whatever the order of the work.
            rng = np.random.default_rng([args.seed, zlib.crc32(seq_name.encode()), frame,
                                         int(world)])
            t0 = time.perf_counter()
            obs = sequence_frame_objects(seqs[seq_name], frame, world=world,
                                         min_pixels=args.min_pixels, noise=noise, rng=rng)
            obs_cache[key] = (obs, time.perf_counter() - t0)
        return obs_cache[key]

    jobs = []
    for proto, map_seq, query_seq in plan:
        q_frames = _frames(len(seqs[query_seq]), args.query_every, args.query_offset,
                           args.max_queries)
        if not q_frames:
            raise UserError(f"no query frames in {query_seq} ({len(seqs[query_seq])} frames, "
                            f"offset {args.query_offset})")
        jobs.append((proto, map_seq, query_seq, q_frames))

    from tqdm import tqdm

    total = len(embedders) * sum(len(j[3]) for j in jobs)
    bar = tqdm(total=total, desc="localize", unit="query", disable=args.quiet)
    records, summaries, series = [], [], {}
    for spec, emb in zip(args.embedder, embedders, strict=True):
        for proto, map_seq, query_seq, q_frames in jobs:
            mseq = seqs[map_seq]
            map_obs = {f: observations(map_seq, f, True)[0]
                       for f in _frames(len(mseq), args.map_every, args.map_offset)}
            t0 = time.perf_counter()
            memory = build_memory(mseq, emb, cfg.memory, observations=map_obs)
            map_time = time.perf_counter() - t0
            # Ground-truth ids the map holds (diagnostics only: the localizer never sees them).
            mapped_ids = {i for o in memory.objects for i in o.instance_ids}
            rows = []
            for f in q_frames:
                obs, t_perc = observations(query_seq, f, False)
                c1 = time.process_time()
                t1 = time.perf_counter()
                q_emb = emb.embed(obs)
                t2 = time.perf_counter()
                res = localize(obs, q_emb, memory, cfg, seed=args.seed)
                cpu = time.process_time() - c1
                gt = seqs[query_seq].poses[f]
                te = re = None
                if res.pose is not None:
                    te, re = pose_errors(res.pose, gt)
                assignment = []
                if res.candidate is not None:
                    det_objs = [o for o in obs if o.pixel_count >= cfg.min_pixels]
                    for d, m in zip(res.candidate.detections, res.candidate.memory, strict=True):
                        assignment.append({"detection_id": det_objs[d].instance_id,
                                           "memory_object": m,
                                           "memory_id": memory.objects[m].majority_id})
                rows.append({
                    "embedder": spec, "protocol": proto, "map_seq": map_seq,
                    "query_seq": query_seq, "frame": f, "status": res.status,
                    "te": te, "re": re,
                    "success": bool(te is not None and is_success(te, re, thresholds)),
                    "time_s": t_perc + (t2 - t1) + res.time_s,
                    "time_embed_s": t2 - t1, "time_localize_s": res.time_s,
                    "cpu_s": cpu,  # all threads; with the wall time, shows CPU contention
                    "num_detections": res.num_detections, "num_registered": res.num_registered,
                    "num_refined": res.num_refined,
                    "num_mapped": sum(o.instance_id in mapped_ids for o in obs
                                      if o.pixel_count >= cfg.min_pixels),
                    "fitness": res.fitness, "inlier_rmse": res.inlier_rmse,
                    "assignment": assignment,
                    "assignment_correct": (bool(assignment) and all(
                        a["detection_id"] == a["memory_id"] for a in assignment)),
                    "pose_est": None if res.pose is None else np.round(res.pose, 6).tolist(),
                })
                bar.update(1)
            summary = summarize(rows, thresholds)
            mappable = [r for r in rows if r["num_mapped"] >= cfg.min_objects]
            summary["count_mappable"] = len(mappable)
            summary["cpu_median_s"] = float(np.median([r["cpu_s"] for r in rows]))
            summary["success_rate_mappable"] = (
                100.0 * sum(r["success"] for r in mappable) / len(mappable) if mappable else 0.0)
            summary.update({"embedder": spec, "protocol": proto, "map_seq": map_seq,
                            "query_seq": query_seq, "memory_objects": len(memory),
                            "memory_observations": memory.num_observations,
                            "map_time_s": map_time})
            summaries.append(summary)
            series[f"{spec} / {proto}"] = rows
            records.extend(rows)
    bar.close()

    out.mkdir(parents=True, exist_ok=True)
    config = {"dataset": str(args.dataset), "embedders": list(args.embedder),
              "protocols": [list(p) for p in plan], "map_every": args.map_every,
              "map_offset": args.map_offset, "query_every": args.query_every,
              "query_offset": args.query_offset, "max_queries": args.max_queries,
              "noise": asdict(noise), "seed": args.seed, "thresholds": asdict(thresholds),
              "localizer": asdict(cfg)}
    _write_text(out / "results.json", json.dumps(
        {"config": config, "summaries": summaries, "queries": records}, indent=1) + "\n")
    table = markdown_table(summaries)
    _write_text(out / "table.md", table)
    plot_error_cdf(series, out / "cdf.png", thresholds)
    print(table, end="")
    print(f"wrote {out / 'results.json'}, {out / 'table.md'}, {out / 'cdf.png'}")
    return 0


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _fmt(v, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def markdown_table(summaries: list[dict]) -> str:
    """One row per embedder x protocol: success rate, mean/median TE and RE, latency."""
    lines = ["| Embedder | Protocol | Queries | Success (%) | Success, >= 3 objects (%) "
             "| Success, >= 3 mapped (%) | Avg TE / RE (m, rad) | Median TE / RE (m, rad) "
             "| Median latency (s) | p95 latency (s) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for s in summaries:
        lines.append(
            f"| {s['embedder']} | {s['protocol']} ({s['map_seq']} -> {s['query_seq']}) "
            f"| {s['count']} | {s['success_rate']:.1f} "
            f"| {s['success_rate_localizable']:.1f} ({s['count_localizable']}) "
            f"| {s['success_rate_mappable']:.1f} ({s['count_mappable']}) "
            f"| {_fmt(s['te_mean'], 2)} / {_fmt(s['re_mean'])} "
            f"| {_fmt(s['te_median'], 2)} / {_fmt(s['re_median'])} "
            f"| {_fmt(s['time_median_s'], 2)} | {_fmt(s['time_p95_s'], 2)} |")
    th = summaries[0]["thresholds"] if summaries else {"te_m": 0.6, "re_rad": 0.3}
    lines.append("")
    lines.append(f"Success: TE < {th['te_m']} m and RE < {th['re_rad']} rad (full geodesic "
                 f"angle). Success counts every query (one without a pose fails); the next columns "
                 f"only those that saw >= 3 objects, and >= 3 objects that the map holds "
                 f"(by ground truth; their number in brackets).")
    return "\n".join(lines) + "\n"



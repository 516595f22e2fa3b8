"""`simgen localize`: the object-map global-localization benchmark on a built scene.

Protocols (paper section 4, DATOR-synth):
    same   map from every 30th frame of --map-seq, queries every 30th frame offset by 15 of the
           same sequence (the paper's protocol);
    cross  map from --map-seq, queries from another sequence (default: the first other one),
           same query sampling: other trajectory, other lighting.

The options are one typed dataclass, `LocalizeOptions`, shared by the command line (its fields
as flags), the bench suites (as the keys of [localize]) and Python callers
(`localize_dataset(dataset, LocalizeOptions(...), out)`).

Writes OUT/results.json (resolved config, one summary per embedder x protocol, one record per
query), OUT/table.md (the paper's Table 2 layout plus latency) and OUT/cdf.png (error CDFs).
Latency per query = perception + embedding + localization, wall clock on this machine
(results.json also has the CPU time of embedding + localization, all threads, and each query's
time_split_s: perception, embedding, candidates, fpfh, ransac, icp). Memory objects' registration
features are computed with the map (its map_time_s), once. OUT is --out, by default
runs/localize/<dataset folder name> under the current folder, and never inside a simgen build
(simgen_eval.runs).
"""

from __future__ import annotations

import argparse
import math
import os
import time
import zlib
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from simgen.errors import UserError
from simgen.io.atomic import write_json_atomic, write_text_atomic
from simgen.options import OptionError, allowed_range, check_options, load_options, option
from simgen_eval.defaults import MIN_PIXELS, SEED, SUCCESS_RE_RAD, SUCCESS_TE_M

PROTOCOLS = ("same", "cross")
PROTOCOL_CHOICES = (*PROTOCOLS, "both")  # --protocol; both = same and cross
MAX_COUNT = 1_000_000  # strides, offsets and query caps
SEED_RANGE = (0, 2**32 - 1)


@dataclass(frozen=True)
class LocalizeOptions:
    """What `simgen localize` computes. Validated by simgen.options (`load_options`,
    `check_options`): on the command line the fields are the flags named below, in the bench
    suites the keys of [localize]."""

    embedders: tuple[str, ...] = option(("oracle", "random", "colorhist"), length=(1, 16),
                                        flag="--embedder", help="embedder specs, e.g. dator:CKPT")
    protocols: tuple[str, ...] = option(("same",), choices=PROTOCOLS, kind="protocol",
                                        length=(1, 2), flag="--protocol")
    map_seq: str = option("seq_00", flag="--map-seq", help="mapping sequence")
    query_seq: str | None = option(None, flag="--query-seq",
                                   help="None: map_seq for same, the first other one for cross")
    map_every: int = option(30, range=(1, MAX_COUNT), flag="--map-every")
    map_offset: int = option(0, range=(0, MAX_COUNT), flag="--map-offset")
    query_every: int = option(30, range=(1, MAX_COUNT), flag="--query-every")
    query_offset: int = option(15, range=(0, MAX_COUNT), flag="--query-offset")
    max_queries: int = option(0, range=(0, MAX_COUNT), flag="--max-queries",
                              help="per protocol, evenly spread; 0 = all")
    noise: str = option("none", flag="--noise", help="simgen_eval.perception.PerceptionNoise.parse")
    min_pixels: int = option(MIN_PIXELS, range=(0, 100_000_000), flag="--min-pixels")
    k_best: int | None = option(None, range=(1, 1000), flag="--k-best",
                                help="None: the localizer's default")
    top_m: int | None = option(None, range=(1, 1000), flag="--top-m")
    # OpenMP threads of registration's normal and FPFH loops; the features, and so the figures,
    # are the same on any count (simgen_eval.registration.feature_loops): only the speed changes
    feature_threads: int | None = option(None, range=(1, 64), flag="--feature-threads",
                                         help="None: the localizer's default", speed_only=True)
    class_gate: bool = option(False, flag="--class-gate",
                              help="pair a detection only with map objects of its class (the "
                                   "ground-truth class, standing in for a tagger's caption)")
    te_threshold: float = option(SUCCESS_TE_M, range=(1e-6, 1000.0), flag="--te-threshold",
                                 help="success: TE below this, metres")
    re_threshold: float = option(SUCCESS_RE_RAD, range=(1e-6, math.pi), flag="--re-threshold",
                                 help="success: RE below this, radians")
    seed: int = option(SEED, range=SEED_RANGE, flag="--seed")

    def check(self) -> None:
        from simgen_eval.embedders import check_embedder
        from simgen_eval.perception import PerceptionNoise

        if len(set(self.embedders)) != len(self.embedders):
            raise OptionError("embedders", f"{list(self.embedders)} has duplicates")
        for spec in self.embedders:
            try:
                check_embedder(spec)
            except UserError as exc:
                raise OptionError("embedders", str(exc)) from None
        if len(set(self.protocols)) != len(self.protocols):
            raise OptionError("protocols", f"{list(self.protocols)} has duplicates")
        try:
            PerceptionNoise.parse(self.noise)
        except UserError as exc:
            raise OptionError("noise", str(exc)) from None

    def thresholds(self):
        from simgen_eval.pose_metrics import SuccessThresholds

        return SuccessThresholds(te_m=self.te_threshold, re_rad=self.re_threshold)


DEFAULTS = LocalizeOptions()


def _bounds(name: str) -> str:
    """A field's documented range for --help: '1 to 1000000'."""
    lo, hi = allowed_range(LocalizeOptions, name)
    return f"{lo:g} to {hi:g}" if isinstance(lo, float) else f"{lo} to {hi}"


def _add_ranged(p: argparse.ArgumentParser, name: str, what: str, tail: str | None = None) -> None:
    """Field `name` of LocalizeOptions as its flag, typed as its range is; the help says `what`,
    the range, then `tail` (by default ' (default VALUE)')."""
    default = getattr(DEFAULTS, name)
    kind = float if isinstance(allowed_range(LocalizeOptions, name)[0], float) else int
    flag = {f.name: f.metadata["flag"] for f in fields(LocalizeOptions)}[name]
    if tail is None:
        tail = f" (default {default})"
    p.add_argument(flag, type=kind, default=default, help=f"{what}, {_bounds(name)}{tail}")


def add_localize_arguments(p: argparse.ArgumentParser) -> None:
    from simgen_eval.embedders import embedder_help
    from simgen_eval.localizer import LocalizerConfig

    d, loc = DEFAULTS, LocalizerConfig()
    p.add_argument("dataset", type=Path, help="a built scene folder (simgen build --out)")
    p.add_argument("--embedder", nargs="+", default=list(d.embedders), metavar="E",
                   help=f"one or more of {embedder_help()} (default: {' '.join(d.embedders)})")
    p.add_argument("--map-seq", default=d.map_seq, help=f"mapping sequence (default {d.map_seq})")
    p.add_argument("--query-seq", default=d.query_seq,
                   help="query sequence (default: the map sequence for 'same', the first other "
                        "sequence for 'cross')")
    p.add_argument("--protocol", choices=PROTOCOL_CHOICES, default="same",
                   help="same: the paper's protocol; cross: map and queries from different "
                        "sequences; both (default same)")
    _add_ranged(p, "map_every", "map frame stride")
    _add_ranged(p, "map_offset", "first map frame")
    _add_ranged(p, "query_every", "query frame stride")
    _add_ranged(p, "query_offset", "first query frame")
    _add_ranged(p, "max_queries", "at most this many queries per protocol, evenly spread",
                f" (0 = all; default {d.max_queries})")
    p.add_argument("--noise", default=d.noise,
                   help="perception noise, e.g. 'drop=0.1,erode=2,dilate=0,merge=0.2' "
                        "(default none)")
    _add_ranged(p, "min_pixels", "ignore masks smaller than this")
    _add_ranged(p, "k_best", "assignments registered per query",
                f" (default: the localizer's, {loc.k_best})")
    _add_ranged(p, "top_m", "memory candidates kept per detection",
                f" (default: the localizer's, {loc.top_m})")
    _add_ranged(p, "feature_threads", "threads of the normal and FPFH loops",
                ", at most the CPUs (default: the localizer's, "
                f"{loc.registration.feature_threads}; 1 where something else keeps the "
                "other cores busy); the poses are the same on any count")
    p.add_argument("--class-gate", action="store_true",
                   help="pair a detection only with map objects of its class: the ground-truth "
                        "class, standing in for the caption a tagger gives each object (default "
                        "off, as in the paper's code)")
    _add_ranged(p, "te_threshold", "success: translation error below this, metres")
    _add_ranged(p, "re_threshold", "success: rotation error below this, radians")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder, not inside a simgen build folder (default "
                        "runs/localize/DATASET under the current folder, DATASET the dataset "
                        "folder's name)")
    _add_ranged(p, "seed", "random seed")
    add_device_argument(p)
    p.add_argument("--overwrite", action="store_true", help="replace existing results in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_device_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default=None,
                   help="torch device of the torch embedders (random-vit, dator:CKPT, plug-ins "
                        "that take device=): cpu, cuda, cuda:N (default cpu)")


def options_from_args(args: argparse.Namespace) -> LocalizeOptions:
    """LocalizeOptions from parsed flags; a bad value is a one-line error naming its flag."""
    values = {f.name: getattr(args, f.name) for f in fields(LocalizeOptions)
              if f.name not in ("embedders", "protocols")}
    values["embedders"] = list(args.embedder)
    values["protocols"] = list(PROTOCOLS if args.protocol == "both" else (args.protocol,))
    options = load_options(LocalizeOptions, values, flags=True)
    check_feature_threads(options.feature_threads)
    return options


def check_feature_threads(threads: int | None) -> None:
    """--feature-threads is at most the CPUs this process may use, as its help says (the
    registration would use no more anyway: a larger count is a mistake, not a request)."""
    from simgen.threads import available_cpus

    cpus = available_cpus()
    if threads is not None and threads > cpus:
        raise UserError(f"--feature-threads: {threads} is more than the {cpus} CPUs this "
                        "process may use")


def check_out(out: Path, overwrite: bool) -> None:
    """--out must be a folder (or not exist yet, under folders) outside every simgen build,
    without results unless overwrite; checked before any work."""
    from simgen_eval.runs import check_outside_builds

    out = Path(out)
    check_outside_builds(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} is a file, not a folder")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise UserError(f"--out: {parent} is a file, not a folder")
            break
    if (out / "results.json").exists() and not overwrite:
        raise UserError(f"output exists: {out} already holds results (use --overwrite to "
                        f"replace them)")


def _check_sequence(ds, name: str):
    """The sequence, after checking it has poses and instance masks."""
    from simgen_eval.perception import read_frame_stream

    if name not in ds.sequence_names:
        raise UserError(f"unknown sequence {name!r} in {ds.folder} "
                        f"(has: {', '.join(ds.sequence_names)})")
    folder = ds.folder / name
    if not os.path.lexists(folder / "groundtruth.txt"):  # a FIFO or a folder: the reader says so
        raise UserError(f"sequence {name} has no poses (no groundtruth.txt): localization needs "
                        f"a posed dataset")
    if not (folder / "instance").is_dir():
        raise UserError(f"sequence {name} has no instance masks (no instance/ folder)")
    seq = ds.sequence(name)
    read_frame_stream(seq, "instance", 0)  # a readable 16-bit mask, else a UserError naming it
    return seq


def _check_poses(folder: Path, seq, frames: list[int]) -> None:
    """Every pose the run uses is finite (a NaN pose would give NaN points and errors)."""
    import numpy as np

    for f in frames:
        if not np.isfinite(seq.poses[f]).all():
            raise UserError(f"{folder / 'groundtruth.txt'}: the pose of frame {f} is not finite")


def _frames(n: int, every: int, offset: int, cap: int = 0) -> list[int]:
    frames = list(range(offset, n, every))
    if cap and len(frames) > cap:
        import numpy as np

        frames = [frames[i] for i in np.linspace(0, len(frames) - 1, cap).round().astype(int)]
    return frames


def _plan(ds, options: LocalizeOptions) -> list[tuple[str, str, str]]:
    """(protocol, map sequence, query sequence) per protocol."""
    plan = []
    for proto in options.protocols:
        query_seq = options.query_seq
        if query_seq is None:
            if proto == "same":
                query_seq = options.map_seq
            else:
                others = [s for s in ds.sequence_names if s != options.map_seq]
                if not others:
                    raise UserError(f"protocol cross needs a second sequence besides "
                                    f"{options.map_seq} in {ds.folder}")
                query_seq = others[0]
        plan.append((proto, options.map_seq, query_seq))
    return plan


def run_localize(args: argparse.Namespace) -> int:
    options = options_from_args(args)
    from simgen_dator.run_options import resolve_device
    from simgen_eval.runs import default_localize_out

    device = resolve_device(args.device)
    out = args.out if args.out is not None else default_localize_out(args.dataset)
    localize_dataset(args.dataset, options, out, overwrite=args.overwrite,
                     progress=not args.quiet, device=device)
    return 0


def frame_objects(seq, frame: int, *, world: bool, seed: int, min_pixels: int,
                  noise=None) -> list:
    """The objects `simgen localize` perceives in one frame (simgen_eval.perception), world-frame for
    a map frame. One generator per (seed, sequence, frame, frame kind): every embedder and
    every setting sees the same degraded masks, whatever the order of the work."""
    import numpy as np

    from simgen_eval.perception import NO_NOISE, sequence_frame_objects

    rng = np.random.default_rng([seed, zlib.crc32(seq.name.encode()), frame, int(world)])
    return sequence_frame_objects(seq, frame, world=world, min_pixels=min_pixels,
                                  noise=NO_NOISE if noise is None else noise, rng=rng)


def localizer_config(options: LocalizeOptions, memory_overrides: dict | None = None):
    """The simgen_eval.localizer.LocalizerConfig of a run: the localizer's defaults, with the options'
    k_best, top_m, feature_threads, min_pixels, class gate and map frames, and memory_overrides
    (checked)."""
    from simgen_eval.localizer import LocalizerConfig
    from simgen_eval.memory import MemoryConfig
    from simgen_eval.registration import RegistrationConfig

    kwargs = {k: v for k, v in (("k_best", options.k_best), ("top_m", options.top_m))
              if v is not None}
    if options.feature_threads is not None:
        kwargs["registration"] = RegistrationConfig(feature_threads=options.feature_threads)
    cfg = LocalizerConfig(min_pixels=options.min_pixels, class_gate=options.class_gate,
                          memory=MemoryConfig(every=options.map_every, offset=options.map_offset,
                                              min_pixels=options.min_pixels,
                                              **(memory_overrides or {})), **kwargs)
    check_options(cfg, where="localizer")
    return cfg


class _Observations:
    """Each frame's perceived objects (frame_objects) and the seconds perception took, computed
    once and shared by every embedder."""

    def __init__(self, seqs: dict, options: LocalizeOptions, noise) -> None:
        self.seqs, self.options, self.noise = seqs, options, noise
        self.cache: dict[tuple, tuple[list, float]] = {}

    def __call__(self, seq_name: str, frame: int, world: bool) -> tuple[list, float]:
        key = (seq_name, frame, world)
        if key not in self.cache:
            t0 = time.perf_counter()
            obs = frame_objects(self.seqs[seq_name], frame, world=world, seed=self.options.seed,
                                min_pixels=self.options.min_pixels, noise=self.noise)
            self.cache[key] = (obs, time.perf_counter() - t0)
        return self.cache[key]


def _jobs(ds, seqs: dict, plan: list[tuple[str, str, str]], options: LocalizeOptions) -> list:
    """(protocol, map sequence, query sequence, map frames, query frames) per protocol, after
    checking there are queries and that every pose used is finite."""
    jobs = []
    for proto, map_seq, query_seq in plan:
        q_frames = _frames(len(seqs[query_seq]), options.query_every, options.query_offset,
                           options.max_queries)
        if not q_frames:
            raise UserError(f"no query frames in {query_seq} ({len(seqs[query_seq])} frames, "
                            f"offset {options.query_offset})")
        m_frames = _frames(len(seqs[map_seq]), options.map_every, options.map_offset)
        _check_poses(ds.folder / map_seq, seqs[map_seq], m_frames)
        _check_poses(ds.folder / query_seq, seqs[query_seq], q_frames)
        jobs.append((proto, map_seq, query_seq, m_frames, q_frames))
    return jobs


def localize_dataset(dataset: Path, options: LocalizeOptions, out: Path, *,
                     overwrite: bool = False, progress: bool = True, echo: bool = True,
                     memory_overrides: dict | None = None, device: str | None = None) -> dict:
    """Localize in one built scene with the given options; writes out/results.json, table.md and
    cdf.png and returns the results document. Bad input raises UserError before any work.
    memory_overrides: MemoryConfig fields to change (ablations, e.g. {"iou_eps": 0.75}).
    device: the torch device of the torch embedders (simgen_eval.embedders.make_embedder)."""
    from simgen.io.dataset import open_scene
    from simgen.io.progress import progress_bar
    from simgen.threads import one_library_thread
    from simgen_eval.embedders import make_embedder
    from simgen_eval.perception import PerceptionNoise
    from simgen_eval.runs import output_lock

    out = Path(out)
    check_out(out, overwrite)
    options = check_options(options)
    noise = PerceptionNoise.parse(options.noise)
    ds = open_scene(dataset)
    embedders = [make_embedder(spec, seed=options.seed, device=device) for spec in options.embedders]
    plan = _plan(ds, options)
    seqs = {name: _check_sequence(ds, name) for _, m, q in plan for name in (m, q)}
    cfg = localizer_config(options, memory_overrides)
    jobs = _jobs(ds, seqs, plan, options)
    run = _Run(options, cfg, seqs, _Observations(seqs, options, noise))
    with output_lock(out):
        check_out(out, overwrite)  # again, under the lock: another writer may have finished
        total = len(embedders) * sum(len(j[4]) for j in jobs)
        run.bar = progress_bar(total=total, desc="localize", unit="query", disable=not progress)
        records, summaries, series = [], [], {}
        # A query's matrix products and OpenCV calls are small: on two threads each library's
        # second thread spin-waits after every call, keeping the other core busy. Same poses to
        # the bit and about a third less CPU a query (docs/localization.md).
        with one_library_thread():
            for spec, emb in zip(options.embedders, embedders, strict=True):
                for job in jobs:
                    rows, summary = run.job(spec, emb, *job)
                    summaries.append(summary)
                    series[f"{spec} / {job[0]}"] = rows
                    records.extend(rows)
        run.bar.close()
        config = {"dataset": str(dataset), "embedders": list(options.embedders),
                  "protocols": [list(p) for p in plan], "map_every": options.map_every,
                  "map_offset": options.map_offset, "query_every": options.query_every,
                  "query_offset": options.query_offset, "max_queries": options.max_queries,
                  "noise": asdict(noise), "seed": options.seed,
                  "thresholds": asdict(run.thresholds), "localizer": asdict(cfg)}
        doc = {"config": config, "summaries": summaries, "queries": records}
        _write_outputs(out, doc, series, run.thresholds, echo)
    return doc


class _Run:
    """The map and the queries of one embedder and protocol after another."""

    def __init__(self, options: LocalizeOptions, cfg, seqs: dict, observations: _Observations
                 ) -> None:
        self.options, self.cfg, self.seqs, self.observations = options, cfg, seqs, observations
        self.thresholds = options.thresholds()
        self.bar = None

    def job(self, spec: str, emb, proto: str, map_seq: str, query_seq: str, m_frames: list[int],
            q_frames: list[int]) -> tuple[list[dict], dict]:
        """(the query records, the summary) of embedder `spec` under one protocol."""
        from simgen_eval.localizer import prepare_memory
        from simgen_eval.memory import build_memory

        map_obs = {f: self.observations(map_seq, f, True)[0] for f in m_frames}
        t0 = time.perf_counter()
        memory = build_memory(self.seqs[map_seq], emb, self.cfg.memory, observations=map_obs,
                              name=spec)
        prepare_memory(memory, self.cfg.registration)  # features once per memory object
        map_time = time.perf_counter() - t0
        # Ground-truth ids the map holds (diagnostics only: the localizer never sees them).
        mapped_ids = {i for o in memory.objects for i in o.instance_ids}
        frame_keys = {"embedder": spec, "protocol": proto, "map_seq": map_seq,
                      "query_seq": query_seq}
        rows = [{**frame_keys, "frame": f,
                 **self.query(spec, emb, memory, query_seq, f, mapped_ids)} for f in q_frames]
        summary = _summary(rows, self.thresholds, self.cfg.min_objects)
        summary.update({**frame_keys, "memory_objects": len(memory),
                        "memory_observations": memory.num_observations, "map_time_s": map_time})
        return rows, summary

    def query(self, spec: str, emb, memory, query_seq: str, frame: int, mapped_ids: set
              ) -> dict:
        """One query's record after its frame's keys (_query_record)."""
        from simgen_eval.embedders import check_finite_embeddings
        from simgen_eval.localizer import localize

        obs, t_perc = self.observations(query_seq, frame, False)
        c1 = time.process_time()
        t1 = time.perf_counter()
        q_emb = check_finite_embeddings(emb.embed(obs), obs, spec)
        t2 = time.perf_counter()
        res = localize(obs, q_emb, memory, self.cfg, seed=self.options.seed)
        cpu = time.process_time() - c1
        if self.bar is not None:
            self.bar.update(1)
        return _query_record(res, obs, memory, self.cfg, self.seqs[query_seq].poses[frame],
                             self.thresholds, mapped_ids, (t_perc, t2 - t1, cpu))


def _write_outputs(out: Path, doc: dict, series: dict, thresholds, echo: bool) -> None:
    """results.json, table.md and cdf.png in out (each written atomically)."""
    from simgen_eval.pose_metrics import plot_error_cdf

    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "results.json", doc, indent=1)
    table = markdown_table(doc["summaries"])
    write_text_atomic(out / "table.md", table)
    plot_error_cdf(series, out / "cdf.png", thresholds)
    if echo:
        print(table, end="")
        print(f"wrote {out / 'results.json'}, {out / 'table.md'}, {out / 'cdf.png'}")


def _query_record(res, obs: list, memory, cfg, true_pose, thresholds, mapped_ids: set,
                  seconds: tuple[float, float, float]) -> dict:
    """results.json's record of one query after its frame's keys: the outcome, its errors,
    times (seconds: perception, embedding, CPU of embedding and localization), the chosen
    assignment and its right pairs (by ground truth, never a decision input)."""
    import numpy as np

    from simgen_eval.pose_metrics import is_success, query_errors

    t_perc, t_embed, cpu = seconds
    te, re = query_errors(res.pose, true_pose)
    status = res.status
    if res.pose is not None and te is None:
        status = "non_finite_pose"  # counted as a failure, never as an error
    used = [o for o in obs if o.pixel_count >= cfg.min_pixels]
    assignment = []
    if res.candidate is not None:
        for d, m in zip(res.candidate.detections, res.candidate.memory, strict=True):
            assignment.append({"detection_id": used[d].instance_id, "memory_object": m,
                               "memory_id": memory.objects[m].majority_id})
    correct_pairs = sum(a["detection_id"] == a["memory_id"] for a in assignment)
    pose_ok = res.pose is not None and te is not None
    return {
        "status": status, "te": te, "re": re,
        "success": bool(te is not None and is_success(te, re, thresholds)),
        "time_s": t_perc + t_embed + res.time_s,
        "time_embed_s": t_embed, "time_localize_s": res.time_s,
        "time_split_s": {"perception": t_perc, "embedding": t_embed, **res.timings},
        "cpu_s": cpu,  # all threads; with the wall time, shows CPU contention
        "num_detections": res.num_detections, "num_registered": res.num_registered,
        "num_refined": res.num_refined,
        "num_mapped": sum(o.instance_id in mapped_ids for o in used),
        "fitness": res.fitness, "inlier_rmse": res.inlier_rmse,
        "assignment": assignment,
        "correct_pairs": correct_pairs,
        "assignment_correct": bool(assignment) and correct_pairs == len(assignment),
        "pose_est": np.round(res.pose, 6).tolist() if pose_ok else None,
    }


def _summary(rows: list[dict], thresholds, min_objects: int) -> dict:
    """summarize's figures of one embedder and protocol, with the share of the queries that saw
    >= min_objects objects the map holds and the median CPU seconds."""
    import numpy as np

    from simgen_eval.pose_metrics import summarize

    summary = summarize(rows, thresholds)
    mappable = [r for r in rows if r["num_mapped"] >= min_objects]
    summary["count_mappable"] = len(mappable)
    summary["cpu_median_s"] = float(np.median([r["cpu_s"] for r in rows]))
    summary["success_rate_mappable"] = (
        100.0 * sum(r["success"] for r in mappable) / len(mappable) if mappable else 0.0)
    return summary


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
    th = summaries[0]["thresholds"] if summaries else {"te_m": SUCCESS_TE_M, "re_rad": SUCCESS_RE_RAD}
    lines.append("")
    lines.append(f"Success: TE < {th['te_m']} m and RE < {th['re_rad']} rad (full geodesic "
                 f"angle). Success counts every query (one without a pose fails); the next columns "
                 f"only those that saw >= 3 objects, and >= 3 objects that the map holds "
                 f"(by ground truth; their number in brackets).")
    return "\n".join(lines) + "\n"



"""Localize one query RGB-D frame against an object memory (paper section 3.2).

1. the query's objects (eval.perception, camera frame) and their embeddings;
2. embedding distances to every memory object; for each detection keep only its top_m nearest
   memory objects (pruning before enumeration);
3. candidate assignments: subsets of >= min_objects detections (of the max_detections largest),
   each detection paired with one of its top_m memory objects, no memory object used twice.
   Score = product of the embedding distances, computed in log space and normalised by the
   subset size (the geometric mean), so subsets of different sizes compare; for one size this
   orders exactly as the product. Lower is better; ties prefer larger subsets, then more
   detected pixels (more points to register). Pairs farther apart than max_distance (when
   set; the paper has no such gate) are never used, so a frame whose objects are all unknown
   to the map ends with status "no_candidates" instead of a forced guess. At most
   max_candidates assignments are enumerated;
4. the k_best assignments (skipping one whose pairs are a subset of an already chosen one: it
   adds no new hypothesis) are aligned by RANSAC (eval.registration.coarse_align), best score
   first. One whose RANSAC pose already overlaps the map by accept_fitness is refined by
   coloured ICP at once, and the search ends if the refined pose keeps that overlap. Otherwise,
   of the rest, those whose RANSAC pose overlaps the map most are refined, refine_top
   refinements in all (ICP is ~80% of a registration's cost, and a pose that RANSAC could not
   lay onto the map does not win after ICP);
5. the pose of the assignment with the best overlap (fitness, then lower RMSE) is returned.
   (The reference code returned the pose from the means of the LAST assignment tried.)

Frames with fewer than min_objects detections are returned with status "too_few_objects".
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np

from eval.memory import Memory, MemoryConfig
from eval.perception import ObjectObservation
from eval.registration import (
    PreparedObject,
    RegistrationConfig,
    coarse_align,
    prepare_object,
    refine,
)
from simgen.errors import UserError


@dataclass(frozen=True)
class LocalizerConfig:
    min_objects: int = 3  # paper: subsets of at least 3 detections
    max_detections: int = 8  # the largest detections (by pixel count) considered
    max_subset_size: int = 5
    top_m: int = 3  # memory candidates kept per detection
    max_candidates: int = 50_000  # cap on enumerated assignments
    k_best: int = 5  # assignments registered (paper: the k lowest scores)
    refine_top: int = 3  # of those, the ones with the best RANSAC overlap get ICP
    accept_fitness: float | None = 0.8  # stop refining once a pose reaches this; None = all
    min_fitness: float = 0.3  # a best fitness below this gives status "low_fitness"
    distance_floor: float = 1e-3  # distances are clipped here before the log
    max_distance: float | None = None  # pairs farther apart in embedding space are never used
    min_pixels: int = 200  # detections smaller than this are ignored
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)

    def __post_init__(self):
        if self.min_objects < 3:
            raise UserError(f"min_objects must be >= 3 (a rigid pose needs 3), got "
                            f"{self.min_objects}")
        if self.max_subset_size < self.min_objects or self.max_detections < self.min_objects:
            raise UserError("max_subset_size and max_detections must be >= min_objects")
        if min(self.top_m, self.k_best, self.refine_top, self.max_candidates) < 1:
            raise UserError("top_m, k_best, refine_top and max_candidates must be >= 1")


@dataclass(frozen=True)
class Candidate:
    score: float  # mean log distance
    detections: tuple[int, ...]  # indices into the query's detections
    memory: tuple[int, ...]  # indices into memory.objects


@dataclass
class LocalizationResult:
    status: str  # ok | low_fitness | too_few_objects | no_candidates
    pose: np.ndarray | None  # 4x4 camera-to-world estimate
    fitness: float | None = None
    inlier_rmse: float | None = None
    candidate: Candidate | None = None
    num_detections: int = 0
    num_registered: int = 0  # assignments aligned by RANSAC
    num_refined: int = 0  # of those, refined by ICP
    time_s: float = 0.0
    tried: list[dict] = field(default_factory=list)


def enumerate_candidates(dist: np.ndarray, cfg: LocalizerConfig,
                         sizes: np.ndarray | None = None) -> list[Candidate]:
    """All pruned injective assignments, best first (see the module doc).

    dist: (n_detections, n_memory) embedding distances; sizes: pixel counts used to keep the
    max_detections largest detections (all kept when None)."""
    n_det, n_mem = dist.shape
    dets = np.arange(n_det)
    if sizes is not None and n_det > cfg.max_detections:
        dets = np.sort(np.argsort(-np.asarray(sizes), kind="stable")[:cfg.max_detections])
    elif n_det > cfg.max_detections:
        dets = dets[:cfg.max_detections]
    m = min(cfg.top_m, n_mem)
    logd = np.log(np.maximum(dist, cfg.distance_floor))
    top = np.argsort(dist, axis=1, kind="stable")[:, :m]  # (n_det, m)
    top_log = np.take_along_axis(logd, top, axis=1)
    top_ok = (np.ones_like(top, dtype=bool) if cfg.max_distance is None
              else np.take_along_axis(dist, top, axis=1) <= cfg.max_distance)
    pix = np.zeros(n_det) if sizes is None else np.asarray(sizes, dtype=float)
    out: list[tuple[float, int, float, tuple, tuple]] = []
    total = 0
    max_size = min(len(dets), cfg.max_subset_size, n_mem)
    for size in range(max_size, cfg.min_objects - 1, -1):
        grid = np.array(list(itertools.product(range(m), repeat=size)), dtype=np.int64)
        for subset in itertools.combinations(dets.tolist(), size):
            if total >= cfg.max_candidates:
                break
            sub = np.array(subset)
            mem = top[sub][np.arange(size), grid]  # (m^size, size) memory indices
            scores = top_log[sub][np.arange(size), grid].mean(axis=1)
            srt = np.sort(mem, axis=1)
            injective = (srt[:, 1:] != srt[:, :-1]).all(axis=1)
            injective &= top_ok[sub][np.arange(size), grid].all(axis=1)
            mem, scores = mem[injective], scores[injective]
            take = min(len(mem), cfg.max_candidates - total)
            total += take
            neg_pix = -float(pix[sub].sum())
            for row in range(take):
                out.append((float(scores[row]), -size, neg_pix, subset,
                            tuple(int(v) for v in mem[row])))
    out.sort()
    return [Candidate(s, d, mm) for s, _, _, d, mm in out]


def select_candidates(cands: list[Candidate], k: int) -> list[Candidate]:
    """The first k candidates, skipping those whose pairs are a subset of a chosen one's."""
    chosen: list[Candidate] = []
    pair_sets: list[set] = []
    for c in cands:
        pairs = set(zip(c.detections, c.memory, strict=True))
        if any(pairs <= p for p in pair_sets):
            continue
        chosen.append(c)
        pair_sets.append(pairs)
        if len(chosen) >= k:
            break
    return chosen


def prepared_memory(memory: Memory, index: int, cfg: RegistrationConfig) -> PreparedObject:
    """Memory object `index` prepared for registration, cached on the memory per config."""
    cache = memory.cache.setdefault(("prepared", cfg), {})
    if index not in cache:
        o = memory.objects[index]
        cache[index] = prepare_object(o.points, o.colors, cfg)
    return cache[index]


def localize(objects: list[ObjectObservation], embeddings: np.ndarray, memory: Memory,
             cfg: LocalizerConfig = LocalizerConfig(), seed: int = 0) -> LocalizationResult:
    """Camera-to-world pose of a query frame from its camera-frame object observations."""
    t0 = time.perf_counter()
    if len(embeddings) != len(objects):
        raise ValueError(f"{len(objects)} objects but {len(embeddings)} embeddings")
    keep = [i for i, o in enumerate(objects) if o.pixel_count >= cfg.min_pixels]
    objects = [objects[i] for i in keep]
    emb = np.asarray(embeddings)[keep]
    if len(objects) < cfg.min_objects:
        return LocalizationResult("too_few_objects", None, num_detections=len(objects),
                                  time_s=time.perf_counter() - t0)
    dist = memory.distances(emb)
    cands = enumerate_candidates(dist, cfg, np.array([o.pixel_count for o in objects]))
    chosen = select_candidates(cands, cfg.k_best)
    if not chosen:
        return LocalizationResult("no_candidates", None, num_detections=len(objects),
                                  time_s=time.perf_counter() - t0)
    rcfg = cfg.registration
    det_prep: dict[int, PreparedObject] = {}

    def pairs(c: Candidate):
        for d in c.detections:
            if d not in det_prep:
                det_prep[d] = prepare_object(objects[d].points, objects[d].colors, rcfg,
                                             viewpoint=np.zeros(3))
        return [det_prep[d] for d in c.detections], [prepared_memory(memory, a, rcfg)
                                                     for a in c.memory]

    # In score order: RANSAC (cheap); a pose that already overlaps the map well is refined at
    # once and may end the search. Afterwards the best-overlapping of the rest get ICP, up to
    # refine_top refinements in all.
    coarse: list = []
    refined: dict[int, object] = {}
    best = None
    tried = []

    def do_refine(i: int) -> bool:
        nonlocal best
        res = refine(*pairs(chosen[i]), coarse[i], rcfg)
        refined[i] = res
        tried[i].update(fitness=res.fitness, rmse=res.inlier_rmse)
        if best is None or (res.fitness, -res.inlier_rmse) > (best[1].fitness,
                                                                -best[1].inlier_rmse):
            best = (chosen[i], res)
        return cfg.accept_fitness is not None and res.fitness >= cfg.accept_fitness

    accept = cfg.accept_fitness if cfg.accept_fitness is not None else float("inf")
    done = False
    for i, c in enumerate(chosen):
        coarse.append(coarse_align(*pairs(c), rcfg, seed=seed))
        tried.append({"score": c.score, "detections": list(c.detections),
                      "memory": list(c.memory), "ransac_overlap": coarse[i].overlap})
        if coarse[i].overlap >= accept and len(refined) < cfg.refine_top and do_refine(i):
            done = True
            break
    if not done:
        rest = sorted((i for i in range(len(coarse)) if i not in refined),
                      key=lambda i: -coarse[i].overlap)
        for i in rest[:max(cfg.refine_top - len(refined), 0)]:
            if do_refine(i):
                break
    if best is None:  # refine_top used up early: keep the best RANSAC pose refined
        do_refine(max(range(len(coarse)), key=lambda i: coarse[i].overlap))
    c, res = best
    status = "ok" if res.fitness >= cfg.min_fitness else "low_fitness"
    return LocalizationResult(status, res.transform, res.fitness, res.inlier_rmse, c,
                              len(objects), len(coarse), len(refined),
                              time.perf_counter() - t0, tried)

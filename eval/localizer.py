"""Localize one query RGB-D frame against an object memory (paper section 3.2).

1. the query's objects (simgen_eval.perception, camera frame) and their embeddings;
2. embedding distances to every memory object; for each detection keep only its top_m nearest
   memory objects (pruning before enumeration);
3. candidate assignments: subsets of >= min_objects detections (of the max_detections largest),
   each detection paired with one of its top_m memory objects, no memory object used twice.
   Score = product of the embedding distances, computed in log space and normalised by the
   subset size (the geometric mean), so subsets of different sizes compare; for one size this
   orders exactly as the product. Lower is better; ties prefer larger subsets, then more
   detected pixels (more points to register). Pairs farther apart than max_distance (when
   set; the paper has no such gate) are never used, so a frame whose objects are all unknown
   to the map ends with status "no_candidates" instead of a forced guess. With class_gate
   (off by default, as in the paper's code) a detection pairs only with memory objects of its
   class: the paper's objects carry a tagger's caption, and here the ground-truth class stands
   in for it. Assignments are
   enumerated best first (a priority queue over each detection's candidate ranks, across all
   subsets and sizes), lazily, until step 4 has its k_best; at most max_candidates, so a cap
   drops only the worst;
4. the k_best assignments (skipping one whose pairs are a subset of an already chosen one: it
   adds no new hypothesis) are checked for rigid consistency (rigid_consistent: a rigid motion
   preserves the distances between the objects' centroids, up to the objects' own extents);
   an assignment that fails is pruned, never registered. The others are aligned by RANSAC
   (simgen_eval.registration.coarse_align), best score first. One whose RANSAC pose already overlaps
   the map by accept_fitness is refined by coloured ICP at once, and the search ends if the
   refined pose keeps that overlap. Otherwise, of the rest, those whose RANSAC pose overlaps
   the map most are refined, refine_top refinements in all (ICP is ~80% of a registration's
   cost, and a pose that RANSAC could not lay onto the map does not win after ICP);
5. the pose of the assignment with the best overlap (fitness, then lower RMSE) is returned.
   (The reference code returned the pose from the means of the LAST assignment tried.)

For the evaluation, the result counts how many pairs of the chosen assignment are right
(num_correct_pairs: the detection's ground-truth id is the memory object's majority id). It is
computed after the decision and nothing above reads it.

Frames with fewer than min_objects detections are returned with status "too_few_objects".
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from simgen.options import OptionError, check_options, option
from simgen_eval.defaults import MIN_PIXELS, SEED
from simgen_eval.memory import Memory, MemoryConfig, observed_class
from simgen_eval.perception import ObjectObservation
from simgen_eval.registration import (
    PairMatches,
    PreparedObject,
    RegistrationConfig,
    coarse_align,
    densify,
    open3d_threads,
    prepare_object,
    refine,
)

COUNT = (1, math.inf)
NON_NEGATIVE = (0.0, math.inf)


@dataclass(frozen=True)
class LocalizerConfig:
    """The localizer's settings (see the module docstring). Validated by simgen.options:
    localize checks the config it is given (check_options)."""

    min_objects: int = option(3, range=(3, math.inf), help="paper: subsets of at least 3 "
                                                           "detections (a rigid pose needs 3)")
    max_detections: int = option(8, range=COUNT, help="the largest detections (by pixel count) "
                                                      "considered, >= min_objects")
    max_subset_size: int = option(5, range=COUNT, help=">= min_objects")
    top_m: int = option(3, range=COUNT, help="memory candidates kept per detection")
    max_candidates: int = option(50_000, range=COUNT, help="cap on enumerated assignments")
    k_best: int = option(5, range=COUNT, help="assignments registered (paper: the k lowest "
                                              "scores)")
    # Of those, the ones with the best RANSAC overlap get ICP (was 3: the same successes and
    # right pairs on the default scene, fewer ICPs).
    refine_top: int = option(2, range=COUNT)
    # Stop refining once a pose reaches this; None = all. 0.5: on the default scene the same
    # successes and right pairs as 0.8 with half the registrations (bench/results/localize_speed*)
    accept_fitness: float | None = option(0.5, range=NON_NEGATIVE)
    min_fitness: float = option(0.3, range=NON_NEGATIVE, help="a best fitness below this gives "
                                                              "status low_fitness")
    distance_floor: float = option(1e-3, range=NON_NEGATIVE, help="distances are clipped here "
                                                                  "before the log; > 0")
    max_distance: float | None = option(None, range=NON_NEGATIVE,
                                        help="pairs farther apart in embedding space are never "
                                             "used")
    min_pixels: int = option(MIN_PIXELS, help="detections smaller than this are ignored")
    # Metres of slack beyond the objects' radii in the centroid-distance check (rigid_consistent)
    # that prunes chosen assignments before registration; None = no check.
    rigid_tolerance: float | None = option(None, range=NON_NEGATIVE)
    # The paper's objects carry a tagger's caption; with the gate a detection pairs only with
    # memory objects of its class (here the ground-truth class stands in for the caption).
    class_gate: bool = option(False, help="pair a detection only with memory objects of its "
                                          "class; one without a class pairs with any")
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)

    def check(self) -> None:
        for name in ("max_subset_size", "max_detections"):
            if getattr(self, name) < self.min_objects:
                raise OptionError(name, f"{getattr(self, name)} is below min_objects = "
                                        f"{self.min_objects}")
        if not self.distance_floor > 0:
            raise OptionError("distance_floor", f"{self.distance_floor!r} must be > 0 (the log "
                                                "of a distance is taken)")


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
    # Pairs of the chosen assignment whose detection is the memory object's instance (ground
    # truth, evaluation only), of num_pairs; None without a chosen assignment.
    num_correct_pairs: int | None = None
    num_pairs: int = 0
    num_pruned: int = 0  # chosen assignments pruned by the rigid-consistency check
    # Wall seconds per step (TIME_STEPS): candidate scoring (distances, enumeration, selection),
    # FPFH (preparing clouds: the detections, and memory objects not prepared before), RANSAC,
    # ICP (with the final overlap). Their sum is time_s up to bookkeeping.
    timings: dict[str, float] = field(default_factory=dict)


TIME_STEPS = ("candidates", "fpfh", "ransac", "icp")


class _Clock:
    """Wall time accumulated per step."""

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(TIME_STEPS, 0.0)

    def add(self, step: str, since: float) -> float:
        now = time.perf_counter()
        self.seconds[step] += now - since
        return now


@dataclass(frozen=True)
class _Subset:
    """One subset of detections with each detection's usable memory candidates, nearest first."""

    detections: tuple[int, ...]
    memory: tuple[tuple[int, ...], ...]  # per detection: memory indices by rank
    logd: tuple[tuple[float, ...], ...]  # per detection: log distances by rank (non-decreasing)
    neg_pixels: float

    def score(self, ranks: tuple[int, ...]) -> float:
        """Mean log distance: the log of the geometric mean of the pairs' distances."""
        return sum(self.logd[i][r] for i, r in enumerate(ranks)) / len(ranks)

    def assignment(self, ranks: tuple[int, ...]) -> tuple[int, ...]:
        return tuple(self.memory[i][r] for i, r in enumerate(ranks))


def _subsets(dist: np.ndarray, cfg: LocalizerConfig, sizes: np.ndarray | None) -> list[_Subset]:
    """Every subset of min_objects..max_subset_size of the kept detections whose detections all
    have a memory candidate (its top_m nearest, within max_distance when set)."""
    n_det, n_mem = dist.shape
    dets = np.arange(n_det)
    if sizes is not None and n_det > cfg.max_detections:
        dets = np.sort(np.argsort(-np.asarray(sizes), kind="stable")[:cfg.max_detections])
    elif n_det > cfg.max_detections:
        dets = dets[:cfg.max_detections]
    m = min(cfg.top_m, n_mem)
    logd = np.log(np.maximum(dist, cfg.distance_floor))
    top = np.argsort(dist, axis=1, kind="stable")[:, :m]  # (n_det, m), nearest first
    # a prefix of each row (ranks are sorted by distance): the finite ones (a gated pair is
    # infinitely far), within max_distance when set
    nearest = np.take_along_axis(dist, top, axis=1)
    limit = np.inf if cfg.max_distance is None else cfg.max_distance
    usable = (np.isfinite(nearest) & (nearest <= limit)).sum(axis=1)
    pix = np.zeros(n_det) if sizes is None else np.asarray(sizes, dtype=float)
    ok = [int(d) for d in dets if usable[d] > 0]
    out = []
    for size in range(min(len(ok), cfg.max_subset_size, n_mem), cfg.min_objects - 1, -1):
        for subset in itertools.combinations(ok, size):
            rows = [top[d, :usable[d]] for d in subset]
            out.append(_Subset(
                subset, tuple(tuple(int(v) for v in r) for r in rows),
                tuple(tuple(float(v) for v in logd[d, r]) for d, r in zip(subset, rows,
                                                                          strict=True)),
                -float(pix[list(subset)].sum())))
    return out


def iter_candidates(dist: np.ndarray, cfg: LocalizerConfig,
                    sizes: np.ndarray | None = None) -> Iterator[Candidate]:
    """Injective pruned assignments best first, at most max_candidates (see the module doc).

    Best-first enumeration: a priority queue holds, per subset, rank vectors (which of each
    detection's candidates it takes); popping the lowest score and pushing its successors
    (one rank one step further, on the last raised coordinate or a later one, so each vector is
    reached once) yields assignments in non-decreasing score over all subsets and sizes, so the
    cap drops only the worst. Ties: larger subsets, then more detected pixels, first."""
    subsets = _subsets(dist, cfg, sizes)
    heap: list[tuple] = []
    for k, sub in enumerate(subsets):
        ranks = (0,) * len(sub.detections)
        heap.append((sub.score(ranks), -len(ranks), sub.neg_pixels, sub.detections,
                     sub.assignment(ranks), k, ranks, 0))
    heapq.heapify(heap)
    emitted = 0
    while heap and emitted < cfg.max_candidates:
        score, _, _, detections, memory, k, ranks, last = heapq.heappop(heap)
        sub = subsets[k]
        for j in range(last, len(ranks)):
            if ranks[j] + 1 < len(sub.memory[j]):
                nxt = ranks[:j] + (ranks[j] + 1,) + ranks[j + 1:]
                heapq.heappush(heap, (sub.score(nxt), -len(nxt), sub.neg_pixels, detections,
                                      sub.assignment(nxt), k, nxt, j))
        if len(set(memory)) == len(memory):  # injective: no memory object used twice
            emitted += 1
            yield Candidate(score, detections, memory)


def enumerate_candidates(dist: np.ndarray, cfg: LocalizerConfig,
                         sizes: np.ndarray | None = None) -> list[Candidate]:
    """All pruned injective assignments, best first, at most max_candidates (iter_candidates).

    dist: (n_detections, n_memory) embedding distances; sizes: pixel counts used to keep the
    max_detections largest detections (all kept when None)."""
    return list(iter_candidates(dist, cfg, sizes))


def select_candidates(cands: Iterable[Candidate], k: int) -> list[Candidate]:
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


def correct_pairs(candidate: Candidate, objects: list[ObjectObservation], memory: Memory) -> int:
    """Pairs of `candidate` whose detection's ground-truth id is its memory object's majority id
    (objects: the detections the candidate indexes). Evaluation only: never a decision input."""
    return sum(objects[d].instance_id == memory.objects[m].majority_id
               for d, m in zip(candidate.detections, candidate.memory, strict=True))


def centroid_radius(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Mean point of a cloud and the largest distance of its points from it."""
    pts = np.asarray(points, dtype=np.float64)
    c = pts.mean(axis=0)
    return c, float(np.sqrt(((pts - c) ** 2).sum(axis=1).max()))


def rigid_violations(det_centroids: np.ndarray, det_radii: np.ndarray,
                     mem_centroids: np.ndarray, mem_radii: np.ndarray, tolerance: float
                     ) -> np.ndarray:
    """(n, n) bool: which two pairs (detection i <-> memory object i) no one rigid motion can
    relate, judged from the objects' centroids alone.

    A rigid motion preserves distances. A right pair's detection cloud overlaps its memory
    object at the true pose (registration needs that anyway), so the two centroids are at most
    r_det + r_mem apart (a shared point is within each cloud's radius of its centroid). Hence
    two right pairs i, j satisfy | |c_i - c_j| - |m_i - m_j| | <= s_i + s_j + tolerance, with
    s = r_det + r_mem (tolerance: depth noise and mask bleed); where this fails, one of the
    two pairs is wrong."""
    c = np.asarray(det_centroids, dtype=np.float64)
    m = np.asarray(mem_centroids, dtype=np.float64)
    s = np.asarray(det_radii, dtype=np.float64) + np.asarray(mem_radii, dtype=np.float64)
    dc = np.linalg.norm(c[:, None] - c[None, :], axis=-1)
    dm = np.linalg.norm(m[:, None] - m[None, :], axis=-1)
    return np.abs(dc - dm) > s[:, None] + s[None, :] + tolerance


def consistent_core(violations: np.ndarray, cost: np.ndarray) -> list[int]:
    """Indices of the pairs kept once inconsistent ones are dropped: repeatedly the pair that
    breaks the check with the most others (ties: the higher cost, then the later index) goes,
    until no two kept pairs violate it."""
    keep = list(range(len(violations)))
    while keep:
        counts = violations[np.ix_(keep, keep)].sum(axis=1)
        if counts.max() == 0:
            break
        worst = max(range(len(keep)), key=lambda k: (counts[k], cost[keep[k]], k))
        keep.pop(worst)
    return keep


def prune_candidates(chosen: list[Candidate], violations: np.ndarray, dist: np.ndarray
                     ) -> tuple[list[Candidate], int]:
    """The chosen assignments with their rigidly inconsistent pairs dropped (consistent_core on
    violations[detection, detection'] of the pairs, cost = embedding distance), in order;
    one whose remaining pairs are a subset of an earlier one's adds no hypothesis and is
    pruned. violations: (n_det * n_mem) x (n_det * n_mem) indexed by d * n_mem + m. Returns
    (kept, number pruned)."""
    n_mem = dist.shape[1]
    kept: list[Candidate] = []
    pair_sets: list[set] = []
    for c in chosen:
        idx = [d * n_mem + m for d, m in zip(c.detections, c.memory, strict=True)]
        core = consistent_core(violations[np.ix_(idx, idx)],
                               dist[list(c.detections), list(c.memory)])
        reduced = Candidate(c.score, tuple(c.detections[k] for k in core),
                            tuple(c.memory[k] for k in core))
        pairs = set(zip(reduced.detections, reduced.memory, strict=True))
        if not pairs or any(pairs <= p for p in pair_sets):
            continue
        kept.append(reduced)
        pair_sets.append(pairs)
    return kept, len(chosen) - len(kept)


def memory_centroids(memory: Memory) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) centroids and (n,) radii of the memory objects, cached on the memory."""
    if "centroids" not in memory.cache:
        cr = [centroid_radius(o.points) for o in memory.objects]
        memory.cache["centroids"] = (np.array([c for c, _ in cr]).reshape(-1, 3),
                                     np.array([r for _, r in cr]))
    return memory.cache["centroids"]


def prepared_memory(memory: Memory, index: int, cfg: RegistrationConfig) -> PreparedObject:
    """Memory object `index` prepared for registration, cached on the memory per config."""
    cache = memory.cache.setdefault(("prepared", cfg), {})
    if index not in cache:
        o = memory.objects[index]
        cache[index] = prepare_object(o.points, o.colors, cfg)
    return cache[index]


def prepare_memory(memory: Memory, cfg: RegistrationConfig) -> None:
    """Every memory object's registration features, computed once with the map (so a query
    pays only for its own detections)."""
    with open3d_threads(cfg.threads):
        for index in range(len(memory)):
            prepared_memory(memory, index, cfg)
    memory_centroids(memory)


def localize(objects: list[ObjectObservation], embeddings: np.ndarray, memory: Memory,
             cfg: LocalizerConfig = LocalizerConfig(), seed: int = SEED) -> LocalizationResult:
    """Camera-to-world pose of a query frame from its camera-frame object observations; a bad
    cfg is a UserError naming the field (check_options)."""
    check_options(cfg, where="localizer")
    with open3d_threads(cfg.registration.threads):
        return _localize(objects, embeddings, memory, cfg, seed)


def _localize(objects: list[ObjectObservation], embeddings: np.ndarray, memory: Memory,
              cfg: LocalizerConfig, seed: int) -> LocalizationResult:
    t0 = time.perf_counter()
    clock = _Clock()
    objects, emb = _kept_detections(objects, embeddings, cfg.min_pixels)
    if len(objects) < cfg.min_objects:
        clock.add("candidates", t0)
        return LocalizationResult("too_few_objects", None, num_detections=len(objects),
                                  time_s=time.perf_counter() - t0, timings=clock.seconds)
    dist = memory.distances(emb)
    if cfg.class_gate:
        dist = class_gated(dist, objects, memory)
    # Lazily, best first: enumeration stops once k_best assignments are chosen.
    cands = iter_candidates(dist, cfg, np.array([o.pixel_count for o in objects]))
    chosen = select_candidates(cands, cfg.k_best)
    clock.add("candidates", t0)
    if not chosen:
        return LocalizationResult("no_candidates", None, num_detections=len(objects),
                                  time_s=time.perf_counter() - t0, timings=clock.seconds)
    num_pruned = 0
    if cfg.rigid_tolerance is not None:
        since = time.perf_counter()
        chosen, num_pruned = _rigidly_pruned(chosen, objects, memory, dist, cfg.rigid_tolerance)
        clock.add("candidates", since)
    search = _PoseSearch(objects, memory, chosen, cfg, clock)
    c, res = search.run(seed)
    status = "ok" if res.fitness >= cfg.min_fitness else "low_fitness"
    elapsed = time.perf_counter() - t0
    return LocalizationResult(status, res.transform, res.fitness, res.inlier_rmse, c,
                              len(objects), len(search.coarse), len(search.refined), elapsed,
                              search.tried, num_correct_pairs=correct_pairs(c, objects, memory),
                              num_pairs=len(c.detections), timings=clock.seconds,
                              num_pruned=num_pruned)


def class_gated(dist: np.ndarray, objects: list[ObjectObservation], memory: Memory
                ) -> np.ndarray:
    """`dist` with every pair of a detection and a memory object of different known classes
    infinitely far (never used)."""
    det = np.array([observed_class(o) for o in objects])
    mem = np.array([o.object_class for o in memory.objects])
    other = (det[:, None] != mem[None, :]) & (det[:, None] != "") & (mem[None, :] != "")
    return np.where(other, np.inf, dist)


def _kept_detections(objects: list[ObjectObservation], embeddings: np.ndarray, min_pixels: int
                     ) -> tuple[list[ObjectObservation], np.ndarray]:
    """The detections of at least min_pixels pixels, and their embeddings."""
    if len(embeddings) != len(objects):
        raise ValueError(f"{len(objects)} objects but {len(embeddings)} embeddings")
    keep = [i for i, o in enumerate(objects) if o.pixel_count >= min_pixels]
    return [objects[i] for i in keep], np.asarray(embeddings)[keep]


def _rigidly_pruned(chosen: list[Candidate], objects: list[ObjectObservation], memory: Memory,
                    dist: np.ndarray, tolerance: float) -> tuple[list[Candidate], int]:
    """prune_candidates on the rigid violations among the pairs the chosen assignments use
    (the others are never looked at): (kept, number pruned)."""
    det_cr = [centroid_radius(o.points) for o in objects]
    det_c = np.repeat(np.array([c for c, _ in det_cr]), len(memory), axis=0)
    det_r = np.repeat(np.array([r for _, r in det_cr]), len(memory))
    mem_c, mem_r = memory_centroids(memory)
    mem_c, mem_r = np.tile(mem_c, (len(objects), 1)), np.tile(mem_r, len(objects))
    used = sorted({d * len(memory) + m for c in chosen
                   for d, m in zip(c.detections, c.memory, strict=True)})
    violations = np.zeros((len(det_c), len(det_c)), dtype=bool)
    violations[np.ix_(used, used)] = rigid_violations(det_c[used], det_r[used], mem_c[used],
                                                      mem_r[used], tolerance)
    return prune_candidates(chosen, violations, dist)


class _PoseSearch:
    """Steps 4 and 5 of the module docstring for one query: the chosen assignments aligned by
    RANSAC in score order, a pose that already overlaps the map by accept_fitness refined at
    once (and the search ends if the refined pose keeps it); afterwards the best-overlapping of
    the rest get ICP, up to refine_top refinements in all."""

    def __init__(self, objects: list[ObjectObservation], memory: Memory,
                 chosen: list[Candidate], cfg: LocalizerConfig, clock: _Clock) -> None:
        self.objects, self.memory, self.chosen = objects, memory, chosen
        self.cfg, self.rcfg, self.clock = cfg, cfg.registration, clock
        self.det_prep: dict[int, PreparedObject] = {}
        self.matches = PairMatches()  # nearest features per pair, shared by the assignments
        self.coarse: list = []
        self.refined: dict[int, object] = {}
        self.tried: list[dict] = []
        self.best: tuple[Candidate, object] | None = None

    def run(self, seed: int) -> tuple[Candidate, object]:
        """(the chosen assignment, its refined registration) of the best overlap."""
        cfg = self.cfg
        accept = cfg.accept_fitness if cfg.accept_fitness is not None else float("inf")
        for i, c in enumerate(self.chosen):
            self._align(c, seed)
            if (self.coarse[i].overlap >= accept and len(self.refined) < cfg.refine_top
                    and self._refine(i)):
                return self.best
        rest = sorted((i for i in range(len(self.coarse)) if i not in self.refined),
                      key=lambda i: -self.coarse[i].overlap)
        for i in rest[:max(cfg.refine_top - len(self.refined), 0)]:
            if self._refine(i):
                break
        if self.best is None:  # refine_top used up early: keep the best RANSAC pose refined
            self._refine(max(range(len(self.coarse)), key=lambda i: self.coarse[i].overlap))
        return self.best

    def _prepared(self, c: Candidate, dense: bool = False):
        """The candidate's prepared clouds; dense: with every ICP level (for refine)."""
        since = time.perf_counter()
        objects, rcfg = self.objects, self.rcfg
        for d in c.detections:
            if d not in self.det_prep:
                self.det_prep[d] = prepare_object(objects[d].points, objects[d].colors, rcfg,
                                                  viewpoint=np.zeros(3), dense=False)
            if dense:
                self.det_prep[d] = densify(self.det_prep[d], objects[d].points,
                                           objects[d].colors, rcfg, viewpoint=np.zeros(3))
        prepared = ([self.det_prep[d] for d in c.detections],
                    [prepared_memory(self.memory, a, rcfg) for a in c.memory])
        self.clock.add("fpfh", since)
        return prepared

    def _align(self, c: Candidate, seed: int) -> None:
        prepared = self._prepared(c)
        since = time.perf_counter()
        coarse = coarse_align(*prepared, self.rcfg, seed=seed, matches=self.matches)
        self.clock.add("ransac", since)
        self.coarse.append(coarse)
        self.tried.append({"score": c.score, "detections": list(c.detections),
                           "memory": list(c.memory), "ransac_overlap": coarse.overlap})

    def _refine(self, i: int) -> bool:
        """ICP from assignment i's RANSAC pose; True when it reaches accept_fitness."""
        prepared = self._prepared(self.chosen[i], dense=True)
        since = time.perf_counter()
        res = refine(*prepared, self.coarse[i], self.rcfg)
        self.clock.add("icp", since)
        self.refined[i] = res
        self.tried[i].update(fitness=res.fitness, rmse=res.inlier_rmse)
        best = self.best
        if best is None or (res.fitness, -res.inlier_rmse) > (best[1].fitness,
                                                                -best[1].inlier_rmse):
            self.best = (self.chosen[i], res)
        return self.cfg.accept_fitness is not None and res.fitness >= self.cfg.accept_fitness

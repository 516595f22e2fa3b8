"""Registration of detected objects (camera frame) against their assigned memory objects (world).

Pipeline (paper section 3.2, with the costs fixed that made the reference code take ~15 min a
query: it computed FPFH and matched features on full-resolution object clouds for every
candidate assignment):

1. per object, once: voxel-downsample to `feature_voxel` (5 cm), estimate normals, FPFH;
   and denser copies (icp_voxels) with normals for the refinement. Memory objects are prepared
   once per map and cached; detections once per query, shared by every candidate assignment,
   their levels finer than the first ICP level only when an assignment using them is refined
   (prepare_object(dense=False), then densify).
2. per candidate assignment (detection i <-> memory object a_i): every detected point is matched
   to the nearest FPFH feature of its own pair's memory object (PairMatches: once per pair and
   query, shared by the assignments that use the pair), and RANSAC (open3d
   registration_ransac_based_on_correspondence) runs on the downsampled clouds stacked pair by
   pair. These are the matches open3d's feature matching finds over the stacked clouds when the
   features carry a one-hot code of the pair index, scaled so that cross-pair feature distances
   exceed any FPFH distance (the former path, still used with mutual_filter), which searched
   every pair again for every assignment.
3. multi-scale coloured ICP (open3d registration_colored_icp) from the RANSAC pose on the denser
   clouds; point-to-plane ICP where coloured ICP finds no correspondences. Skipped when the
   RANSAC pose overlaps the memory by less than icp_min_overlap (a wrong assignment).
4. overlap: fitness (share of detected points within `fitness_distance` of the assigned memory
   points) and inlier RMSE at the final pose.

The returned transform maps camera-frame points to the world: it is the camera-to-world pose.
"""

from __future__ import annotations

import math
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, replace

import numpy as np

from simgen.options import OptionError, option
from simgen_eval.cloud import voxel_down
from simgen_eval.defaults import FEATURE_THREADS, OPEN3D_THREADS, SEED

FPFH_DIM = 33
# FPFH of open3d is three 11-bin histograms, each summing to 100: two FPFH vectors are at most
# sqrt(3 * 2 * 100^2) ~ 245 apart. A one-hot pair code scaled by ONEHOT_SCALE puts any two points
# of different pairs at least ONEHOT_SCALE * sqrt(2) apart, beyond every same-pair distance.
ONEHOT_SCALE = 1000.0


COUNT = (1, math.inf)  # thread counts and iteration counts: at least one
POSITIVE_LENGTH = (1, math.inf)  # a non-empty tuple


def _positive(config, *names: str) -> None:
    """Fields (or every value of a tuple field) that must be > 0 (the loader's ranges are
    inclusive)."""
    for name in names:
        value = getattr(config, name)
        for x in value if isinstance(value, tuple) else (value,):
            if not x > 0:
                raise OptionError(name, f"{x!r} must be > 0")


@dataclass(frozen=True)
class RegistrationConfig:
    """How a detection is registered against its memory object. Validated by simgen.options
    (check_options; simgen_eval.localizer.localize checks the config it is given)."""

    feature_voxel: float = option(0.05, help="metres: FPFH + RANSAC resolution, > 0")
    normal_radius_factor: float = option(2.0, help="x voxel")
    fpfh_radius_factor: float = option(5.0, help="x voxel")
    fpfh_max_nn: int = 100
    ransac_distance_factor: float = option(1.5, help="x feature_voxel")
    ransac_edge_length: float = 0.9
    # 10k iterations in one stage (see _ransac): a second stage changed no success on the
    # release scenes and cost ~85 ms a call; above ransac_first_iterations, more in stages.
    ransac_max_iterations: int = 10_000
    ransac_confidence: float = 0.999
    ransac_first_iterations: int = option(10_000, help="first stage (the minimum), see _ransac")
    ransac_hopeless_share: float = option(0.05, help="stop after the first stage below this "
                                                     "inlier share")
    mutual_filter: bool = False
    icp_voxels: tuple[float, ...] = option((0.05, 0.025), length=POSITIVE_LENGTH,
                                           help="metres per ICP level, each > 0")
    icp_iterations: tuple[int, ...] = option((20, 15), length=POSITIVE_LENGTH,
                                             help="per ICP level (as many as icp_voxels)")
    icp_distance_factor: float = option(1.5, help="x level voxel: max correspondence distance")
    # Skip ICP when fewer detected points than this share lie within the coarse ICP radius at
    # the RANSAC pose (every success on the release scenes started from >= 0.217).
    icp_min_overlap: float = 0.2
    fitness_distance: float = option(0.03, help="metres: overlap threshold of the final score")
    threads: int | None = option(OPEN3D_THREADS, range=COUNT,
                                 help="open3d's OpenMP threads (see set_open3d_threads); None: "
                                      "as they are")
    # OpenMP threads of the per-point loops of normals and FPFH, at most the CPUs
    # this process may use: each point's result is computed alone, so they are the same to the
    # bit on any count (RANSAC and ICP stay on `threads`); see feature_loops
    feature_threads: int = option(FEATURE_THREADS, range=COUNT)
    # False: match over the stacked pair-coded features (the former path: the same matches,
    # searched per assignment).
    match_per_pair: bool = True

    def check(self) -> None:
        _positive(self, "feature_voxel", "icp_voxels")
        if len(self.icp_voxels) != len(self.icp_iterations):
            raise OptionError("icp_iterations", f"has {len(self.icp_iterations)} entries, "
                                                f"icp_voxels {len(self.icp_voxels)}: one per level")


def set_open3d_threads(n: int) -> bool:
    """Set the OpenMP thread count of open3d's parallel loops (RANSAC, ICP, normals).

    open3d exposes no such setting and reads OMP_NUM_THREADS only when loaded, so we call
    omp_set_num_threads of the libgomp it links (the system one; torch ships its own copy, which
    this leaves alone). One thread makes RANSAC independent of thread scheduling (with two, a
    seeded run could differ in rare queries) and, measured on our shared 2-core machines under
    load, made localization ~1.6x faster than two spinning OpenMP threads. Returns False where
    libgomp is not found (then nothing changes)."""
    import ctypes

    try:
        gomp = ctypes.CDLL("libgomp.so.1")
    except OSError:
        return False
    gomp.omp_set_num_threads(int(n))
    return True


def load_open3d(threads: int | None = OPEN3D_THREADS):
    """open3d, imported (the first time) with OMP_NUM_THREADS=threads set for the import only.

    open3d's normal and FPFH loops run on as many OpenMP threads as libgomp was loaded with,
    whatever omp_set_num_threads says, unless OMP_NUM_THREADS is set both when libgomp loads
    and during the call (measured: either alone changes nothing). On our loaded 2-core machines
    the two-thread loops cost ~7 ms (normals) and ~14 ms (FPFH) for a 300-point detection
    against 0.7 and 4.6 ms on one: see open3d_threads."""
    import sys

    if threads is None or "open3d" in sys.modules:
        import open3d

        return open3d
    with _omp_variable(threads):
        import open3d
    return open3d


@contextmanager
def _omp_variable(threads: int):
    old = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = str(int(threads))
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("OMP_NUM_THREADS", None)
        else:
            os.environ["OMP_NUM_THREADS"] = old


@contextmanager
def open3d_threads(threads: int | None):
    """Run open3d's loops on `threads` OpenMP threads inside the block (None: as they are):
    OMP_NUM_THREADS is set for the block only (restored after, so that nothing else, torch
    included, sees it), open3d loaded under it if not yet (load_open3d), and
    set_open3d_threads for the loops that follow omp_set_num_threads (RANSAC, ICP). Results
    are the same to the bit as without (one thread either way); only the loops' overhead goes."""
    if threads is None:
        yield
        return
    load_open3d(threads)
    with _omp_variable(threads):
        set_open3d_threads(threads)
        yield


@contextmanager
def feature_loops(cfg: RegistrationConfig):
    """Run open3d's per-point loops inside the block (normals, FPFH) on
    cfg.feature_threads OpenMP threads, at most the CPUs this process may use; RANSAC and ICP
    get cfg.threads back afterwards. With cfg.threads None, nothing is changed.

    Their results are the same to the bit on any thread count (each point is computed alone).
    Two threads help where the second CPU is idle. simgen localize runs OpenBLAS and OpenCV on
    one thread, so during a query it is idle, and the release scenes' feature time fell by about
    a third. On a 2-core machine that is busy with something else, two threads are slower than
    one (docs/localization.md)."""
    if cfg.threads is None:
        yield
        return
    from simgen.threads import available_cpus

    n = max(1, min(cfg.feature_threads, available_cpus()))
    with _omp_variable(n):
        set_open3d_threads(n)
        try:
            yield
        finally:
            set_open3d_threads(cfg.threads)


@dataclass(frozen=True, eq=False)
class PreparedObject:
    """An object cloud ready for registration: sparse (features) and dense (ICP) levels."""

    points: np.ndarray  # (n, 3) at feature_voxel
    normals: np.ndarray
    fpfh: np.ndarray  # (n, 33)
    # (points, colors, normals) per icp_voxels level; None: not computed yet (dense=False)
    levels: tuple[tuple[np.ndarray, np.ndarray, np.ndarray] | None, ...]

    @property
    def dense(self) -> bool:
        return all(lv is not None for lv in self.levels)


@dataclass(frozen=True)
class RegistrationResult:
    transform: np.ndarray  # 4x4, camera -> world (the camera pose)
    fitness: float  # share of detected points with a memory point within fitness_distance
    inlier_rmse: float
    ransac_fitness: float
    ransac_transform: np.ndarray
    num_points: int  # detected points at the feature level
    time_s: float


def _cloud(points, normals=None, colors=None):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    if normals is not None:
        pcd.normals = o3d.utility.Vector3dVector(np.asarray(normals, np.float64))
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(np.asarray(colors, np.float64))
    return pcd


def _normals(points: np.ndarray, radius: float, viewpoint: np.ndarray | None) -> np.ndarray:
    """Normals by local PCA, oriented towards `viewpoint` (a detection: the camera), or away
    from the cloud's box centre (a memory object seen from all around)."""
    import open3d as o3d

    pcd = _cloud(points)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=30))
    n = np.asarray(pcd.normals)
    if viewpoint is not None:
        ref = np.asarray(viewpoint, float)[None, :] - points
    else:
        ref = points - (points.min(0) + points.max(0)) / 2
    flip = (n * ref).sum(1) < 0
    n[flip] *= -1
    return n


def _icp_level(points: np.ndarray, colors: np.ndarray, voxel: float, cfg: RegistrationConfig,
               viewpoint: np.ndarray | None):
    p, c = voxel_down(points, colors, voxel)
    return p, c, _normals(p, cfg.normal_radius_factor * voxel, viewpoint)


def prepare_object(points: np.ndarray, colors: np.ndarray, cfg: RegistrationConfig,
                   viewpoint: np.ndarray | None = None, dense: bool = True) -> PreparedObject:
    """Features and ICP levels of one object cloud. dense=False computes the first ICP level
    only (all that coarse_align needs); densify adds the others before refine."""
    import open3d as o3d

    v = cfg.feature_voxel
    with feature_loops(cfg):
        sparse, sparse_colors = voxel_down(points, colors, v)
        normals = _normals(sparse, cfg.normal_radius_factor * v, viewpoint)
        pcd = _cloud(sparse, normals)
        fpfh = o3d.pipelines.registration.compute_fpfh_feature(
            pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.fpfh_radius_factor * v,
                                                      max_nn=cfg.fpfh_max_nn))
        levels = []
        for k, lv in enumerate(cfg.icp_voxels):
            if lv == v:  # the feature level itself (the default coarse ICP level): the same
                levels.append((sparse, sparse_colors, normals))
            elif dense or k == 0:
                levels.append(_icp_level(points, colors, lv, cfg, viewpoint))
            else:
                levels.append(None)
    return PreparedObject(sparse, normals, np.asarray(fpfh.data).T.copy(), tuple(levels))


def densify(obj: PreparedObject, points: np.ndarray, colors: np.ndarray,
            cfg: RegistrationConfig, viewpoint: np.ndarray | None = None) -> PreparedObject:
    """`obj` (prepared from these points with dense=False) with every ICP level computed: the
    same object prepare_object(dense=True) returns."""
    if obj.dense:
        return obj
    with feature_loops(cfg):
        levels = tuple(lv if lv is not None else _icp_level(points, colors, voxel, cfg, viewpoint)
                       for lv, voxel in zip(obj.levels, cfg.icp_voxels, strict=True))
    return replace(obj, levels=levels)


def _stack_features(objs: list[PreparedObject]):
    import open3d as o3d

    n_pairs = len(objs)
    feats = []
    for i, o in enumerate(objs):
        onehot = np.zeros((len(o.points), n_pairs))
        onehot[:, i] = ONEHOT_SCALE
        feats.append(np.concatenate([o.fpfh, onehot], axis=1))
    f = o3d.pipelines.registration.Feature()
    f.data = np.concatenate(feats).T.astype(np.float64)
    return _stacked_cloud(objs), f


def _stacked_cloud(objs: list[PreparedObject]):
    """The objects' feature-level points and normals, one cloud, pair by pair."""
    return _cloud(np.concatenate([o.points for o in objs]),
                  np.concatenate([o.normals for o in objs]))


def _pair_code_width(n_pairs: int) -> int:
    """Zero columns that make a pair's own feature distances the stacked search's, bit for bit.

    nanoflann (open3d's KD-tree) sums squared differences four dimensions at a time. In the
    stacked search, the last FPFH dimension (32) is summed in a group with the pair code's
    first dimensions, whose differences are 0 within a pair; padding each pair's features with
    min(n_pairs, 3) zero columns makes the same groups, so every distance, and so every nearest
    feature, is the same (unless two features are exactly equally near)."""
    return min(n_pairs, 3)


def _features(fpfh: np.ndarray, zero_columns: int):
    import open3d as o3d

    f = o3d.pipelines.registration.Feature()
    data = np.zeros((fpfh.shape[1] + zero_columns, len(fpfh)))
    data[:fpfh.shape[1]] = fpfh.T
    f.data = data
    return f


class PairMatches:
    """Nearest-feature matches of (detection, memory object) pairs, each pair searched once:
    for every detected point, the index of the memory point with the nearest FPFH feature.
    The assignments of one query share most of their pairs, so one PairMatches per query
    (simgen_eval.localizer) searches a pair once instead of once per assignment. Keyed by the objects'
    feature arrays, which it keeps alive."""

    def __init__(self):
        self._found: dict[tuple, tuple] = {}

    def get(self, detected: PreparedObject, memory: PreparedObject, n_pairs: int) -> np.ndarray:
        import open3d as o3d

        width = _pair_code_width(n_pairs)
        key = (id(detected.fpfh), id(memory.fpfh), width)
        if key not in self._found:
            # on cfg.threads: a pair's search is short, and on two threads the query was slower
            found = o3d.pipelines.registration.correspondences_from_features(
                _features(detected.fpfh, width), _features(memory.fpfh, width), False)
            nearest = np.asarray(found)[:, 1].copy()
            self._found[key] = (detected.fpfh, memory.fpfh, nearest)
        return self._found[key][2]


def stacked_matches(detected: list[PreparedObject], memory: list[PreparedObject],
                    matches: PairMatches) -> np.ndarray:
    """(n, 2) int32 matches (detected point, memory point) of the clouds stacked pair by pair,
    in detected point order: the correspondences open3d's feature matching finds over the
    stacked pair-coded features (_stack_features)."""
    rows, src0, dst0 = [], 0, 0
    for det, mem in zip(detected, memory, strict=True):
        nearest = matches.get(det, mem, len(detected))
        rows.append(np.stack([np.arange(src0, src0 + len(nearest)), dst0 + nearest], axis=1))
        src0 += len(det.points)
        dst0 += len(mem.points)
    return np.concatenate(rows).astype(np.int32)


def _level(objs: list[PreparedObject], k: int):
    return _cloud(np.concatenate([o.levels[k][0] for o in objs]),
                  np.concatenate([o.levels[k][2] for o in objs]),
                  np.concatenate([o.levels[k][1] for o in objs]))


def _ransac(num_points: int, ransac_call, cfg: RegistrationConfig, seed: int):
    """RANSAC with an adaptive iteration count; ransac_call(criteria) runs open3d's RANSAC on
    the stacked clouds (num_points detected points), from their matches or their features.

    open3d 0.19 runs (nearly) all max_iteration iterations whatever the confidence, which costs
    ~1 s per call at 100k. So we run it in stages, starting at ransac_first_iterations, and stop
    once the iterations done reach the classic bound log(1 - confidence) / log(1 - w^3), w being
    the inlier share of the best hypothesis so far; the cap stays ransac_max_iterations. The
    first stage is not cut short: on box-like furniture a wrong pose that lays faces on faces
    can hold half the correspondences, so the bound alone stops too early (measured: 1k
    iterations left 0.3 m errors that ICP could not recover, 10k did not). And when the first
    stage's best inlier share is under ransac_hopeless_share the assignment is almost surely
    wrong (a right one shows far more): going on to the cap would cost ~1 s per such candidate
    and rescue nothing, so we stop there.

    By default the cap is the first stage (10k): the second stage ran only where the first
    stage's best inlier share lay between ransac_hopeless_share and the 8.8% at which 10k
    iterations meet the bound, which on the release scenes were wrong assignments (no success
    and no right pose moved without it, docs/localization.md), at ~85 ms a call."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    best, done, stage = None, 0, 0
    iters = min(cfg.ransac_first_iterations, cfg.ransac_max_iterations)
    while True:
        # open3d's RANSAC draws from a process-global generator: seeding it right before each
        # call is the only way to make a run reproducible (a shared generator is not
        # thread-safe either, so do not register in parallel threads).
        o3d.utility.random.seed(int(seed) * 1009 + stage)
        res = ransac_call(reg.RANSACConvergenceCriteria(iters, cfg.ransac_confidence))
        if best is None or (res.fitness, -res.inlier_rmse) > (best.fitness, -best.inlier_rmse):
            best = res
        done += iters
        stage += 1
        w = len(best.correspondence_set) / max(num_points, 1)
        if w >= 1.0:
            break
        needed = (np.log(1 - cfg.ransac_confidence) / np.log(1 - w ** 3) if w > 0
                  else float("inf"))
        if done >= needed or done >= cfg.ransac_max_iterations:
            break
        if stage == 1 and w < cfg.ransac_hopeless_share:
            break
        iters = int(min(cfg.ransac_max_iterations - done, max(done * 4, needed - done)))
    return best


@dataclass(frozen=True)
class CoarseResult:
    transform: np.ndarray  # RANSAC pose (or the given init)
    ransac_fitness: float
    overlap: float  # share of detected points within the coarse ICP radius at that pose
    num_points: int
    time_s: float


def _check_pairs(detected, memory, dense: bool = False) -> None:
    if len(detected) != len(memory) or not detected:
        raise ValueError("registration needs equally many (>= 1) detected and memory objects")
    if dense and not all(o.dense for o in (*detected, *memory)):
        raise ValueError("refine needs every ICP level: densify the objects prepared with "
                         "dense=False")


def _ransac_call(detected: list[PreparedObject], memory: list[PreparedObject],
                 cfg: RegistrationConfig, dist: float, matches: PairMatches | None):
    """ransac_call for _ransac: from the pairs' own matches by default, from the stacked
    pair-coded features with mutual_filter or match_per_pair false."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    checkers = [reg.CorrespondenceCheckerBasedOnEdgeLength(cfg.ransac_edge_length),
                reg.CorrespondenceCheckerBasedOnDistance(dist)]
    estimation = reg.TransformationEstimationPointToPoint(False)
    if cfg.mutual_filter or not cfg.match_per_pair:  # mutual: its fallback is global
        src, src_f = _stack_features(detected)
        dst, dst_f = _stack_features(memory)
        return lambda criteria: reg.registration_ransac_based_on_feature_matching(
            src, dst, src_f, dst_f, cfg.mutual_filter, dist, estimation, 3, checkers, criteria)
    src, dst = _stacked_cloud(detected), _stacked_cloud(memory)
    found = o3d.utility.Vector2iVector(stacked_matches(
        detected, memory, matches if matches is not None else PairMatches()))
    return lambda criteria: reg.registration_ransac_based_on_correspondence(
        src, dst, found, dist, estimation, 3, checkers, criteria)


def coarse_align(detected: list[PreparedObject], memory: list[PreparedObject],
                 cfg: RegistrationConfig = RegistrationConfig(), seed: int = SEED,
                 init: np.ndarray | None = None,
                 matches: PairMatches | None = None) -> CoarseResult:
    """Step 2 of the module doc: RANSAC on the pairs' nearest-feature matches, and the overlap
    of its pose at the coarse ICP level (a cheap score to decide which candidates deserve ICP).
    matches: the query's PairMatches, shared by its assignments (None: searched here)."""
    import open3d as o3d

    t0 = time.perf_counter()
    _check_pairs(detected, memory)
    if cfg.threads is not None:
        set_open3d_threads(cfg.threads)
    num_points = sum(len(o.points) for o in detected)
    if init is None:
        dist = cfg.ransac_distance_factor * cfg.feature_voxel
        ransac = _ransac(num_points, _ransac_call(detected, memory, cfg, dist, matches), cfg,
                         seed)
        transform = np.asarray(ransac.transformation).copy()
        ransac_fitness = float(ransac.fitness)
    else:
        transform = np.asarray(init, dtype=np.float64).copy()
        ransac_fitness = float("nan")
    overlap = o3d.pipelines.registration.evaluate_registration(
        _level(detected, 0), _level(memory, 0), cfg.icp_distance_factor * cfg.icp_voxels[0],
        transform).fitness
    return CoarseResult(transform, ransac_fitness, float(overlap), num_points,
                        time.perf_counter() - t0)


def refine(detected: list[PreparedObject], memory: list[PreparedObject], coarse: CoarseResult,
           cfg: RegistrationConfig = RegistrationConfig()) -> RegistrationResult:
    """Steps 3-4 of the module doc: multi-scale coloured ICP from the coarse pose, then the
    final overlap (fitness) and inlier RMSE."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    t0 = time.perf_counter()
    _check_pairs(detected, memory, dense=True)
    if cfg.threads is not None:
        set_open3d_threads(cfg.threads)
    current = coarse.transform.copy()
    # A pose this far off is a wrong assignment; ICP (~0.1-0.2 s a level) would not rescue it.
    run_icp = coarse.overlap >= cfg.icp_min_overlap
    levels = [(_level(detected, k), _level(memory, k)) for k in range(len(cfg.icp_voxels))]
    for k, (lv, iters) in enumerate(zip(cfg.icp_voxels, cfg.icp_iterations, strict=True)):
        if not run_icp:
            break
        s, t = levels[k]
        radius = cfg.icp_distance_factor * lv
        crit = reg.ICPConvergenceCriteria(relative_fitness=1e-5, relative_rmse=1e-5,
                                          max_iteration=iters)
        try:
            res = reg.registration_colored_icp(
                s, t, radius, current, reg.TransformationEstimationForColoredICP(), crit)
        except RuntimeError:  # no correspondences with colour: fall back to geometry only
            res = reg.registration_icp(s, t, radius, current,
                                       reg.TransformationEstimationPointToPlane(), crit)
        if res.fitness > 0 and np.isfinite(np.asarray(res.transformation)).all():
            current = np.asarray(res.transformation).copy()
    ev = reg.evaluate_registration(*levels[-1], cfg.fitness_distance, current)
    return RegistrationResult(current, float(ev.fitness), float(ev.inlier_rmse),
                              coarse.ransac_fitness, coarse.transform, coarse.num_points,
                              coarse.time_s + time.perf_counter() - t0)


def register(detected: list[PreparedObject], memory: list[PreparedObject],
             cfg: RegistrationConfig = RegistrationConfig(), seed: int = SEED,
             init: np.ndarray | None = None) -> RegistrationResult:
    """Pose aligning detected[i] with memory[i] for all i: coarse_align, then refine.

    init: skip RANSAC and start ICP from this transform (tests, tracking)."""
    return refine(detected, memory, coarse_align(detected, memory, cfg, seed, init), cfg)

"""Object memory from a posed sequence, and its consolidation (paper Algorithm 1).

Memory formation: every `every`-th frame (paper: 30) of the mapping sequence, each visible
instance's mask (ground truth, optionally degraded by simgen_eval.perception.PerceptionNoise) is
back-projected to world points with the intrinsics and the frame's pose, and its crop embedded.
Each observation becomes one memory object (points, colours, [embedding]).

Consolidation, in three stages as in Algorithm 1:

1. agglomerative clustering of all objects on the distance 1 - IoU of their 3-D axis-aligned
   boxes, merging while it is below 1 - eps_iou = 0.75: objects (clusters, with the linkage's
   average distance) whose boxes overlap with IoU > eps_iou = 0.25 are merged, the paper's
   threshold and its public code's.
2. agglomerative clustering of the merged objects on the L2 distance of their mean embeddings
   (unit vectors), cut at eps_emb = 0.5: the semantic groups, across the whole map.
3. DBSCAN inside each semantic group, on space: two objects are neighbours when their clouds come
   within dbscan_eps metres of each other; with min_samples = 1 the clusters are the connected
   components of that relation (the same partition as point-level DBSCAN with min_points = 1,
   computed per object). Identical-looking instances in different places therefore stay apart,
   while views of one object (which overlap in space) join.

Merging concatenates point clouds (then voxel-downsampled to `voxel`) and KEEPS ALL embeddings
(capped at max_embeddings, evenly subsampled); a detection's distance to a memory object is the
minimum over that object's embeddings (its nearest view), or their mean direction with
embedding_distance="mean".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from simgen.errors import UserError
from simgen.options import OptionError, check_options, option
from simgen_eval.cloud import aabb, aabb_iou_matrix, voxel_down
from simgen_eval.defaults import MIN_PIXELS, OPEN3D_THREADS
from simgen_eval.perception import NO_NOISE, ObjectObservation, PerceptionNoise, sequence_frame_objects

LINKAGES = ("average", "single", "complete")
EMBEDDING_DISTANCES = ("min", "mean")


@dataclass(frozen=True)
class MemoryConfig:
    """How the memory is formed and consolidated. Validated by simgen.options (check_options;
    build_memory checks the config it is given)."""

    every: int = option(30, range=(1, math.inf), help="map frame stride (paper: 30)")
    offset: int = option(0, range=(0, math.inf))
    min_pixels: int = MIN_PIXELS
    voxel: float = option(0.01, range=(0.0, math.inf), help="metres, memory clouds after merging")
    iou_eps: float = option(0.25, help="stage 1 merges boxes overlapping with IoU > iou_eps "
                                       "(paper: 0.25); 0 < iou_eps < 1")
    embedding_eps: float = option(0.5, help="cut on L2 distance of unit mean embeddings, > 0")
    dbscan_eps: float = option(0.05, help="metres between clouds, > 0")
    linkage: str = option("average", choices=LINKAGES, kind="linkage")
    max_embeddings: int = 64
    embedding_distance: str = option("min", choices=EMBEDDING_DISTANCES,
                                     kind="embedding distance",
                                     help="min over an object's embeddings, or their mean")

    def check(self) -> None:
        for name in ("embedding_eps", "dbscan_eps"):
            if not getattr(self, name) > 0:
                raise OptionError(name, f"{getattr(self, name)!r} must be > 0")
        if not 0 < self.iou_eps < 1:
            raise OptionError("iou_eps", f"{self.iou_eps!r} is out of range (0 < iou_eps < 1)")


@dataclass(eq=False)
class MemoryObject:
    points: np.ndarray  # (N, 3) world
    colors: np.ndarray  # (N, 3) float32 [0, 1]
    embeddings: np.ndarray  # (M, E) unit rows
    instance_ids: tuple[int, ...]  # ground truth of the merged observations (diagnostics only)
    frames: tuple[int, ...]
    # each merged observation's class ("" where none is known): the caption a tagger gives each
    # object in the paper's pipeline, here the ground truth; read only by the class gate
    classes: tuple[str, ...] = ()

    @property
    def box(self) -> np.ndarray:
        return aabb(self.points)

    @property
    def mean_embedding(self) -> np.ndarray:
        m = self.embeddings.mean(axis=0)
        return m / max(float(np.linalg.norm(m)), 1e-12)

    @property
    def majority_id(self) -> int:
        ids, counts = np.unique(self.instance_ids, return_counts=True)
        return int(ids[np.argmax(counts)])

    @property
    def object_class(self) -> str:
        """The most frequent known class of the merged observations ("" where none is known;
        ties: the first in alphabetical order)."""
        known = [c for c in self.classes if c]
        if not known:
            return ""
        names, counts = np.unique(known, return_counts=True)
        return str(names[np.argmax(counts)])


def observed_class(obs: ObjectObservation) -> str:
    """The observation's class label, "" where it has none."""
    return obs.labels.object_class if obs.labels is not None else ""


def object_from_observation(obs: ObjectObservation, embedding: np.ndarray, voxel: float
                            ) -> MemoryObject:
    pts, cols = voxel_down(obs.points, obs.colors, voxel)
    return MemoryObject(pts, cols, np.asarray(embedding, np.float32).reshape(1, -1),
                        (obs.instance_id,), (obs.frame,), (observed_class(obs),))


def merge_objects(objs: list[MemoryObject], voxel: float, max_embeddings: int) -> MemoryObject:
    if len(objs) == 1:
        return objs[0]
    pts, cols = voxel_down(np.concatenate([o.points for o in objs]),
                           np.concatenate([o.colors for o in objs]), voxel)
    emb = np.concatenate([o.embeddings for o in objs])
    if len(emb) > max_embeddings:
        emb = emb[np.linspace(0, len(emb) - 1, max_embeddings).round().astype(int)]
    return MemoryObject(pts, cols, emb, sum((o.instance_ids for o in objs), ()),
                        sum((o.frames for o in objs), ()), sum((o.classes for o in objs), ()))


def _agglomerative(dist: np.ndarray, eps: float, linkage: str) -> np.ndarray:
    """Flat cluster labels (0..k-1) cutting the dendrogram at distance eps (merge while <= eps)."""
    from scipy.cluster.hierarchy import fcluster
    from scipy.cluster.hierarchy import linkage as scipy_linkage
    from scipy.spatial.distance import squareform

    n = dist.shape[0]
    if n == 1:
        return np.zeros(1, dtype=int)
    d = np.clip((dist + dist.T) / 2, 0.0, None)
    np.fill_diagonal(d, 0.0)
    z = scipy_linkage(squareform(d, checks=False), method=linkage)
    labels = fcluster(z, t=eps, criterion="distance")
    return np.unique(labels, return_inverse=True)[1]


def _spatial_components(objs: list[MemoryObject], eps: float) -> np.ndarray:
    """Labels of the connected components of 'clouds within eps' (DBSCAN, min_samples=1)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(objs)
    if n == 1:
        return np.zeros(1, dtype=int)
    boxes = np.stack([o.box for o in objs])
    trees: dict[int, cKDTree] = {}
    rows, cols = [], []
    for i in range(n):
        for j in range(i + 1, n):
            if np.any(boxes[i, 0] - eps > boxes[j, 1]) or np.any(boxes[j, 0] - eps > boxes[i, 1]):
                continue  # boxes further apart than eps: clouds cannot be within eps
            if i not in trees:
                trees[i] = cKDTree(objs[i].points)
            d, _ = trees[i].query(objs[j].points, k=1, distance_upper_bound=eps)
            if np.isfinite(d).any():
                rows.append(i)
                cols.append(j)
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _merge_by_labels(objs: list[MemoryObject], labels: np.ndarray, cfg: MemoryConfig
                     ) -> list[MemoryObject]:
    return [merge_objects([o for o, lab in zip(objs, labels, strict=True) if lab == k],
                          cfg.voxel, cfg.max_embeddings) for k in np.unique(labels)]


def consolidate(objects: list[MemoryObject], cfg: MemoryConfig = MemoryConfig()
                ) -> list[MemoryObject]:
    """Algorithm 1: IoU grouping, then embedding grouping, then spatial DBSCAN per group."""
    if len(objects) <= 1:
        return list(objects)
    boxes = np.stack([o.box for o in objects])
    below = np.nextafter(1.0 - cfg.iou_eps, -np.inf)  # merge while 1 - IoU < 1 - iou_eps
    stage1 = _merge_by_labels(objects, _agglomerative(1.0 - aabb_iou_matrix(boxes), below,
                                                      cfg.linkage), cfg)
    if len(stage1) == 1:
        return stage1
    means = np.stack([o.mean_embedding for o in stage1])
    emb_dist = np.sqrt(np.maximum(2.0 - 2.0 * means @ means.T, 0.0))
    semantic = _agglomerative(emb_dist, cfg.embedding_eps, cfg.linkage)
    out = []
    for k in np.unique(semantic):
        group = [o for o, lab in zip(stage1, semantic, strict=True) if lab == k]
        out.extend(_merge_by_labels(group, _spatial_components(group, cfg.dbscan_eps), cfg))
    return out


@dataclass(eq=False)
class Memory:
    """A consolidated object map plus per-object caches used by the registration."""

    objects: list[MemoryObject]
    config: MemoryConfig
    frames: tuple[int, ...] = ()
    num_observations: int = 0
    cache: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.objects)

    def distances(self, query_embeddings: np.ndarray) -> np.ndarray:
        """(n_query, n_objects) L2 distances between unit embeddings (min over each object's
        views, or to its mean embedding; see MemoryConfig.embedding_distance)."""
        q = np.asarray(query_embeddings, np.float32)
        if self.config.embedding_distance == "mean":
            means = np.stack([o.mean_embedding for o in self.objects])
            return np.sqrt(np.maximum(2.0 - 2.0 * q @ means.T, 0.0))
        if "stacked" not in self.cache:
            self.cache["stacked"] = (np.concatenate([o.embeddings for o in self.objects]),
                                     np.concatenate([np.full(len(o.embeddings), i)
                                                     for i, o in enumerate(self.objects)]))
        emb, owner = self.cache["stacked"]
        d = np.sqrt(np.maximum(2.0 - 2.0 * q @ emb.T, 0.0))
        out = np.full((len(q), len(self.objects)), np.inf, dtype=np.float32)
        for i in range(len(self.objects)):
            out[:, i] = d[:, owner == i].min(axis=1)
        return out


def map_frames(num_frames: int, every: int, offset: int) -> list[int]:
    return list(range(offset, num_frames, every))


def build_memory(seq, embedder, cfg: MemoryConfig = MemoryConfig(),
                 noise: PerceptionNoise = NO_NOISE, rng: np.random.Generator | None = None,
                 observations: dict[int, list[ObjectObservation]] | None = None,
                 name: str | None = None) -> Memory:
    """Memory of a simgen.io.dataset.Sequence with `embedder` (see the module doc).

    observations: precomputed world-frame observations per frame (shared between embedders);
    extracted here when None. name: the embedder as messages name it (a non-finite embedding is
    a UserError before any clustering); by default simgen_eval.embedders.embedder_name."""
    from simgen_eval.embedders import check_finite_embeddings, embedder_name
    from simgen_eval.registration import load_open3d

    check_options(cfg, where="memory")
    load_open3d(OPEN3D_THREADS)  # before voxel_down's first use of open3d
    frames = map_frames(len(seq), cfg.every, cfg.offset)
    if not frames:
        raise UserError(f"no map frames in {seq.name}: {len(seq)} frames, offset {cfg.offset}")
    objs: list[MemoryObject] = []
    for f in frames:
        obs = (observations[f] if observations is not None else
               sequence_frame_objects(seq, f, world=True, min_pixels=cfg.min_pixels,
                                      noise=noise, rng=rng))
        if not obs:
            continue
        emb = check_finite_embeddings(embedder.embed(obs), obs, name or embedder_name(embedder))
        objs.extend(object_from_observation(o, e, cfg.voxel) for o, e in zip(obs, emb,
                                                                              strict=True))
    if not objs:
        raise UserError(f"no objects seen in the map frames of {seq.name}")
    return Memory(consolidate(objs, cfg), cfg, tuple(frames), len(objs))

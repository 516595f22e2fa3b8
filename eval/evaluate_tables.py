"""The figures of `simgen evaluate` (simgen_eval.evaluate): one embedder's Market-1501 metrics on a
ReID set's query vs gallery, overall, per class and per lighting-profile pair, and table.md.

    overall            every query against the whole gallery
    per class          the queries of one class (the query crop's), against the whole gallery
    per profile pair   the queries lit by profile A against the gallery crops lit by profile B
                       (cross-lighting retrieval: the gallery holds only B's crops, distractors
                       included); a pair without a query that has a match there is left out
    per size           the queries whose object shows SIZE_BINS visible pixels in the crop
    rank-1 confusions  what each query with a match ranks first: its own identity (right), a
                       twin (another instance of the same model and material), the same model
                       in another material, another model of the class, or another class

Each group is simgen_dator.metrics.evaluate on the rows and columns of one distance matrix, ties broken
by the seeded random gallery order (tie_seed).
"""

from __future__ import annotations

import numpy as np

METRICS = ("mAP", "rank1", "rank5", "rank10", "mINP")
HEADERS = ("mAP (%)", "rank-1 (%)", "rank-5 (%)", "rank-10 (%)", "mINP (%)")
PAIR_SEPARATOR = " -> "  # how a profile pair is named: "QUERY_PROFILE -> GALLERY_PROFILE"
SIZE_BINS = ((0, 1_000), (1_000, 4_000), (4_000, 16_000), (16_000, None))  # visible pixels
CONFUSIONS = ("right", "twin", "same model", "same class", "other class")
CONFUSION_HEADERS = ("right (%)", "twin (%)", "same model, other material (%)",
                     "same class, other model (%)", "other class (%)")


def size_label(low: int, high: int | None) -> str:
    return f">= {low:,} px" if high is None else f"{low:,} - {high:,} px"


def rank1_items(dist: np.ndarray, q_pids, g_pids, q_cams, g_cams, tie_seed: int) -> np.ndarray:
    """The gallery index each query ranks first under the protocol: views of its own identity
    from its own sequence left out, ties in simgen_dator.metrics' seeded random order."""
    from simgen_dator.metrics import tie_priorities

    q_pids, g_pids = np.asarray(q_pids), np.asarray(g_pids)
    left_out = (q_pids[:, None] == g_pids[None, :]) & \
        (np.asarray(q_cams)[:, None] == np.asarray(g_cams)[None, :])
    d = np.where(left_out, np.inf, dist)
    prio = tie_priorities(tie_seed, range(len(q_pids)), len(g_pids))
    return np.array([np.lexsort((prio[i], d[i]))[0] for i in range(len(q_pids))], dtype=np.int64)


def confusion_kind(query_labels, gallery_labels, right: bool) -> str:
    """One of CONFUSIONS for a query's rank-1 gallery crop."""
    if right:
        return "right"
    if query_labels.object_class != gallery_labels.object_class:
        return "other class"
    if query_labels.model != gallery_labels.model:
        return "same class"
    return "twin" if query_labels.material == gallery_labels.material else "same model"


def rank1_confusions(dist: np.ndarray, query, gallery, tie_seed: int) -> dict | None:
    """Counts of CONFUSIONS over the queries with a match (the rank-1 metric's queries), and
    their number; None without labels."""
    if any(o.labels is None for o in (*query.observations, *gallery.observations)):
        return None
    qp, gp, qc, gc = query.pids, gallery.pids, query.cameras, gallery.cameras
    valid = np.flatnonzero(has_valid_match(qp, qc, gp, gc))
    if valid.size == 0:
        return None
    first = rank1_items(dist[valid], qp[valid], gp, qc[valid], gc, tie_seed)
    counts = dict.fromkeys(CONFUSIONS, 0)
    for i, j in zip(valid, first, strict=True):
        counts[confusion_kind(query.observations[i].labels, gallery.observations[j].labels,
                              qp[i] == gp[j])] += 1
    return {**counts, "queries": int(valid.size)}


def has_valid_match(q_pids, q_cams, g_pids, g_cams) -> np.ndarray:
    """(num_query,) bool: the query has a gallery view of its pid from another sequence (the
    protocol's only countable matches)."""
    same_pid = np.asarray(q_pids)[:, None] == np.asarray(g_pids)[None, :]
    other_cam = np.asarray(q_cams)[:, None] != np.asarray(g_cams)[None, :]
    return (same_pid & other_cam).any(axis=1)


def group_metrics(dist: np.ndarray, q_pids, g_pids, q_cams, g_cams, tie_seed: int
                  ) -> dict | None:
    """mAP, rank1/5/10, mINP (percent) and num_valid_queries of one group; None when no query
    of the group has a match in its gallery."""
    from simgen_dator.metrics import evaluate

    if dist.shape[0] == 0 or dist.shape[1] == 0 or not has_valid_match(
            q_pids, q_cams, g_pids, g_cams).any():
        return None
    result = evaluate(dist, q_pids, g_pids, q_cams, g_cams, tie_seed=tie_seed)
    return {**{key: float(result[key]) for key in METRICS},
            "num_valid_queries": int(result["num_valid_queries"])}


def breakdown(dist: np.ndarray, query, gallery, tie_seed: int) -> dict:
    """The figures of one (num_query, num_gallery) distance matrix over two SplitCrops
    (simgen_eval.reid_table): overall, per_class, per_profile_pair. Classes and profiles come from the
    crops' labels; a set without crops.csv has neither breakdown."""
    qp, gp, qc, gc = query.pids, gallery.pids, query.cameras, gallery.cameras
    out = {"overall": group_metrics(dist, qp, gp, qc, gc, tie_seed), "per_class": {},
           "per_profile_pair": {}}
    classes = np.array([o.labels.object_class if o.labels else "" for o in query.observations])
    for name in sorted(set(classes) - {""}):
        rows = classes == name
        figures = group_metrics(dist[rows], qp[rows], gp, qc[rows], gc, tie_seed)
        if figures is not None:
            out["per_class"][name] = figures
    out["rank1_confusions"] = rank1_confusions(dist, query, gallery, tie_seed)
    out["per_size"] = {}
    pixels = np.array([int(o.mask.sum()) for o in query.observations])
    for low, high in SIZE_BINS:
        rows = (pixels >= low) & (pixels < (np.inf if high is None else high))
        figures = group_metrics(dist[rows], qp[rows], gp, qc[rows], gc, tie_seed)
        if figures is not None:
            out["per_size"][size_label(low, high)] = figures
    q_prof, g_prof = np.array(query.profiles), np.array(gallery.profiles)
    for a in sorted(set(q_prof) - {""}):
        for b in sorted(set(g_prof) - {""}):
            rows, cols = q_prof == a, g_prof == b
            figures = group_metrics(dist[rows][:, cols], qp[rows], gp[cols], qc[rows], gc[cols],
                                    tie_seed)
            if figures is not None:
                out["per_profile_pair"][f"{a}{PAIR_SEPARATOR}{b}"] = figures
    return out


def _cells(figures: dict | None) -> list[str]:
    if figures is None:
        return ["-"] * len(METRICS) + ["0"]
    return [f"{figures[key]:.1f}" for key in METRICS] + [str(figures["num_valid_queries"])]


def _table(keys: tuple[str, ...], rows: list[tuple[list[str], dict | None]]) -> list[str]:
    header = [*keys, *HEADERS, "queries"]
    lines = ["| " + " | ".join(header) + " |",
             "| " + " | ".join(["---"] * len(keys) + ["---:"] * (len(HEADERS) + 1)) + " |"]
    lines += ["| " + " | ".join([*names, *_cells(figures)]) + " |" for names, figures in rows]
    return lines


def _embedder_cell(entry: dict) -> str:
    return f"{entry['spec']} (ground truth)" if entry["ground_truth"] else entry["spec"]


def set_section(entry: dict, embedders: list[dict]) -> list[str]:
    """The Markdown of one set: its overall, per-class and per-profile-pair tables."""
    results = entry["results"]
    names = {e["spec"]: _embedder_cell(e) for e in embedders}
    lines = [f"## {entry['name']}", "",
             f"`{entry['path']}`: {entry['queries']} queries, {entry['gallery']} gallery crops; "
             f"digest {entry['digest'][:16]}", ""]
    lines += _table(("embedder",), [([names[s]], r["overall"]) for s, r in results.items()])
    classes = sorted({c for r in results.values() for c in r["per_class"]})
    pairs = sorted({p for r in results.values() for p in r["per_profile_pair"]})
    if classes:
        lines += ["", "### Per class (the query's)", ""]
        lines += _table(("class", "embedder"), [([c, names[s]], r["per_class"].get(c))
                                                for c in classes for s, r in results.items()])
    if pairs:
        lines += ["", "### Per lighting profile: query vs gallery", ""]
        lines += _table(("query profile", "gallery profile", "embedder"), [
            ([*p.split(PAIR_SEPARATOR), names[s]], r["per_profile_pair"].get(p))
            for p in pairs for s, r in results.items()])
    sizes = [size_label(*b) for b in SIZE_BINS
             if any(size_label(*b) in r.get("per_size", {}) for r in results.values())]
    if sizes:
        lines += ["", "### Per size (the query object's visible pixels)", ""]
        lines += _table(("size", "embedder"), [([z, names[s]], r["per_size"].get(z))
                                               for z in sizes for s, r in results.items()])
    confusions = [(names[s], r["rank1_confusions"]) for s, r in results.items()
                  if r.get("rank1_confusions")]
    if confusions:
        lines += ["", "### What each query ranks first", "",
                  "| embedder | " + " | ".join(CONFUSION_HEADERS) + " | queries |",
                  "| --- | " + " | ".join(["---:"] * (len(CONFUSIONS) + 1)) + " |"]
        lines += ["| " + " | ".join([name, *(f"{100 * c[k] / c['queries']:.1f}"
                                           for k in CONFUSIONS), str(c["queries"])]) + " |"
                  for name, c in confusions]
    if not classes and not pairs:
        lines += ["", "(no crops.csv: no per-class or per-profile figures)"]
    return lines


def format_report(doc: dict) -> str:
    """table.md of a results.json document (simgen_eval.evaluate.evaluate_sets)."""
    lines = ["# ReID evaluation", "",
             f"Market-1501 protocol (simgen_dator.metrics), cosine distance; ties broken by a random "
             f"gallery order, seed {doc['tie_seed']}; embedder seed {doc['seed']}. Rows marked "
             "ground truth are ceilings (simgen_eval.oracles), not methods.", ""]
    for entry in doc["sets"]:
        lines += set_section(entry, doc["embedders"]) + [""]
    return "\n".join(lines)

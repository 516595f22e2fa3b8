"""Pose errors and localization summaries (conventions: docs/formats.md; poses camera-to-world).

    TE = |t_est - t_gt|                                   metres
    RE = arccos(clip((trace(R_gt^T R_est) - 1) / 2, -1, 1))   radians, the full geodesic angle

The paper's public code reports half of that angle (it uses the quaternion angle without the
factor 2), which doubles the apparent rotation accuracy; we use the full angle throughout.
A query succeeds when TE < te_m and RE < re_rad (paper: 0.6 m, 0.3 rad). A non-finite
estimate is no pose (a failure); a non-finite ground-truth pose is bad input (UserError).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.errors import UserError
from simgen.io.atomic import atomic_path
from simgen_eval.defaults import SUCCESS_RE_RAD, SUCCESS_TE_M


@dataclass(frozen=True)
class SuccessThresholds:
    te_m: float = SUCCESS_TE_M
    re_rad: float = SUCCESS_RE_RAD

    def __post_init__(self):
        if not (math.isfinite(self.te_m) and math.isfinite(self.re_rad) and self.te_m > 0
                and self.re_rad > 0):
            raise UserError(f"success thresholds must be finite and > 0, got te_m={self.te_m}, "
                            f"re_rad={self.re_rad}")


DEFAULT_THRESHOLDS = SuccessThresholds()


def translation_error(pose_est: np.ndarray, pose_gt: np.ndarray) -> float:
    return float(np.linalg.norm(np.asarray(pose_est)[:3, 3] - np.asarray(pose_gt)[:3, 3]))


def rotation_error(rot_est: np.ndarray, rot_gt: np.ndarray) -> float:
    """Full geodesic angle between two rotations (3x3, or the rotation blocks of 4x4 poses)."""
    r_est = np.asarray(rot_est, dtype=np.float64)[:3, :3]
    r_gt = np.asarray(rot_gt, dtype=np.float64)[:3, :3]
    cos = (np.trace(r_gt.T @ r_est) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def pose_errors(pose_est: np.ndarray, pose_gt: np.ndarray) -> tuple[float, float]:
    """(TE in metres, RE in radians) of two 4x4 camera-to-world poses."""
    return translation_error(pose_est, pose_gt), rotation_error(pose_est, pose_gt)


def query_errors(pose_est: np.ndarray | None, pose_gt: np.ndarray
                 ) -> tuple[float | None, float | None]:
    """(TE, RE) of one query, or (None, None) when it has no usable estimate (none, or one with
    a non-finite entry): such a query fails. A non-finite ground truth is a UserError."""
    gt = np.asarray(pose_gt, dtype=np.float64)
    if gt.shape != (4, 4) or not np.isfinite(gt).all():
        raise UserError("ground-truth pose is not a finite 4x4 matrix")
    if pose_est is None:
        return None, None
    est = np.asarray(pose_est, dtype=np.float64)
    if est.shape != (4, 4) or not np.isfinite(est).all():
        return None, None
    return pose_errors(est, gt)


def _has_pose(record: dict) -> bool:
    """A record with finite te and re (a non-finite one counts as a failure without a pose)."""
    te, re = record.get("te"), record.get("re")
    return te is not None and re is not None and math.isfinite(te) and math.isfinite(re)


def is_success(te: float, re: float, thresholds: SuccessThresholds = DEFAULT_THRESHOLDS) -> bool:
    return bool(te < thresholds.te_m and re < thresholds.re_rad)


def summarize(records: list[dict], thresholds: SuccessThresholds = DEFAULT_THRESHOLDS) -> dict:
    """Summary of per-query records with keys status, te, re (te/re None without a pose).

    The success rate is over ALL queries: a query that produced no pose (too few objects,
    registration failed) counts as a failure. Error statistics are over queries with a pose.
    failures_by_reason counts the unsuccessful queries by status; a query that produced a pose
    outside the thresholds is counted as "pose_error". success_rate_localizable is over the
    queries that saw enough objects to try (status other than "too_few_objects"). A te or re
    that is not finite counts as no pose (reason "non_finite_pose" unless the status says
    more). Latency statistics use the key "time_s" when present."""
    n = len(records)
    with_pose = [r for r in records if _has_pose(r)]
    te = np.array([r["te"] for r in with_pose], dtype=float)
    re = np.array([r["re"] for r in with_pose], dtype=float)
    ok = [is_success(r["te"], r["re"], thresholds) for r in with_pose]
    n_success = int(sum(ok))
    reasons: Counter[str] = Counter()
    for r in records:
        if r.get("te") is not None and r.get("re") is not None and not _has_pose(r):
            status = r.get("status", "ok")
            reasons["non_finite_pose" if status == "ok" else str(status)] += 1
        elif not _has_pose(r):
            reasons[str(r.get("status", "no_pose"))] += 1
        elif not is_success(r["te"], r["re"], thresholds):
            reasons["pose_error"] += 1
    localizable = [r for r in records if r.get("status") != "too_few_objects"]
    times = np.array([r["time_s"] for r in records if r.get("time_s") is not None], dtype=float)

    def stat(a: np.ndarray, fn) -> float | None:
        return float(fn(a)) if a.size else None

    return {
        "count": n,
        "count_with_pose": len(with_pose),
        "success_count": n_success,
        "success_rate": 100.0 * n_success / n if n else 0.0,
        # among queries that saw enough objects to try (status other than too_few_objects)
        "count_localizable": len(localizable),
        "success_rate_localizable": (100.0 * n_success / len(localizable) if localizable
                                     else 0.0),
        "te_mean": stat(te, np.mean), "te_median": stat(te, np.median),
        "re_mean": stat(re, np.mean), "re_median": stat(re, np.median),
        "time_median_s": stat(times, np.median),
        "time_p95_s": stat(times, lambda a: np.percentile(a, 95)),
        "failures_by_reason": dict(sorted(reasons.items())),
        "thresholds": {"te_m": thresholds.te_m, "re_rad": thresholds.re_rad},
    }


def plot_error_cdf(series: dict[str, list[dict]], path: Path,
                   thresholds: SuccessThresholds = DEFAULT_THRESHOLDS) -> None:
    """PNG with two panels, the CDFs of TE and RE, one curve per named record list.

    Queries without a pose count as infinite error, so each curve ends at its pose rate and the
    height at the threshold line is that series' share of queries under that threshold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    floor = 1e-4  # log axis: smaller errors are drawn at the floor
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, limit, unit in ((axes[0], "te", thresholds.te_m, "m"),
                                 (axes[1], "re", thresholds.re_rad, "rad")):
        top = limit * 10
        for name, records in series.items():
            n = len(records)
            vals = np.sort([max(r[key], floor) for r in records if _has_pose(r)])
            if n == 0 or vals.size == 0:
                continue
            top = max(top, float(vals[-1]) * 1.5)
            ax.step(np.concatenate([[floor], vals, [1e9]]),
                    np.concatenate([[0.0], np.arange(1, vals.size + 1), [vals.size]]) / n,
                    where="post", label=name)
        ax.axvline(limit, color="k", linestyle="--", linewidth=0.8)
        ax.set_xscale("log")
        ax.set_xlim(floor, top)
        ax.set_xlabel(f"{key.upper()} ({unit}), log scale")
        ax.set_ylabel("fraction of queries")
        ax.set_ylim(0, 1)
        ax.grid(True, alpha=0.3)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=8)
    else:  # every query failed: say so instead of an empty legend (and matplotlib's warning)
        for ax in axes:
            ax.text(0.5, 0.5, "no query has a pose", transform=ax.transAxes, ha="center",
                    va="center")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)

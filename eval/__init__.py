"""Evaluation: ReID metrics, pose metrics, embedders, and the object-map localizer (DESIGN.md 6).

    reid_metrics   Market-1501 evaluator: mAP, CMC rank-k, mINP (evaluate, evaluate_embeddings)
    pose_metrics   TE / RE (full geodesic angle), success, summaries, error-CDF plot
    perception     object observations from a frame's instance masks; PerceptionNoise
    embedders      oracle | random | colorhist | random-vit | dator:CKPT (make_embedder)
    memory         memory formation and consolidation (paper Algorithm 1)
    registration   FPFH + one-hot pair codes, RANSAC, multi-scale coloured ICP
    localizer      candidate assignments, registration, best-overlap pose (localize)
    localize_cmd   `simgen localize` (same / cross protocols, results.json, table.md, cdf.png)
    synthetic      a ray-cast box scene in the dataset layout, for tests and trials
    cloud          point-cloud helpers

Heavy imports (open3d, torch, matplotlib) stay inside the functions that need them, so
`import eval` and `simgen --help` stay cheap.
"""

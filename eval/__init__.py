"""Evaluation: pose metrics, embedders, and the object-map localizer (DESIGN.md 6).

    pose_metrics   TE / RE (full geodesic angle), success, summaries, error-CDF plot
    perception     object observations from a frame's instance masks; PerceptionNoise
    embedders      oracle | random | colorhist | random-vit | dator:CKPT (make_embedder)
    memory         memory formation and consolidation (paper Algorithm 1)
    registration   FPFH + one-hot pair codes, RANSAC, multi-scale coloured ICP
    localizer      candidate assignments, registration, best-overlap pose (localize)
    localize_cmd   `simgen localize` (same / cross protocols, results.json, table.md, cdf.png)
    reid_table     Table 3: DATOR (RGB-D, colour-only, depth-only) beside the baselines
    synthetic      a ray-cast box scene in the dataset layout, for tests and trials
    cloud          point-cloud helpers

Heavy imports (open3d, torch, matplotlib) stay inside the functions that need them, so
`import eval` and `simgen --help` stay cheap.
"""

"""Evaluation: pose metrics, embedders, and the object-map localizer (README.md, "The rest of
the system"). The folder eval/ installs as the package simgen_eval.

    pose_metrics   TE / RE (full geodesic angle), success, summaries, error-CDF plot
    perception     object observations from a frame's instance masks (with their scene.json
                   labels, CropLabels); PerceptionNoise
    embedders      the embedder registry: oracle | random | colorhist | random-vit | dator:CKPT
                   | class-oracle | model-oracle | appearance-oracle
    oracles        the ReID and localization ceilings: ground-truth class, model, model +
                   material codes (class-oracle, model-oracle, appearance-oracle)
    memory         memory formation and consolidation (paper Algorithm 1)
    registration   FPFH + one-hot pair codes, RANSAC, multi-scale coloured ICP
    localizer      candidate assignments, registration, best-overlap pose (localize)
    localize_cmd   `simgen localize` (LocalizeOptions; same / cross protocols, results.json,
                   table.md, cdf.png)
    regression/    `simgen bench`: regression suites against eval/baselines/
    reid_table     Table 3: DATOR (RGB-D, colour-only, depth-only) beside the baselines and
                   the ceilings
    evaluate       `simgen evaluate`: any embedder on any ReID sets (results.json, table.md)
    evaluate_tables  its figures overall, per class and per lighting-profile pair; table.md
    synthetic      a ray-cast box scene in the dataset layout, for tests and trials
    cloud          point-cloud helpers
    entry          the shared UserError tail of scripts' main()

Heavy imports (open3d, torch, matplotlib) stay inside the functions that need them, so
`import simgen_eval` and `simgen --help` stay cheap.
"""

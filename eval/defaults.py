"""Defaults that several eval modules share, each defined once here.

Plain numbers and no imports: the command-line modules (simgen_eval.localize_cmd, the bench suites)
read them for their options and --help without loading numpy or open3d.
"""

# Masks smaller than this many pixels are ignored: map observations and query detections alike.
MIN_PIXELS = 200
# The seed of a localization run: perception noise, the embedders' draws, RANSAC.
SEED = 0
# A query succeeds when its translation error is below SUCCESS_TE_M metres and its rotation
# error below SUCCESS_RE_RAD radians (the paper's thresholds).
SUCCESS_TE_M = 0.6
SUCCESS_RE_RAD = 0.3
# open3d's OpenMP threads for RANSAC and ICP (simgen_eval.registration.set_open3d_threads).
OPEN3D_THREADS = 1
# OpenMP threads of registration's per-point normal and FPFH loops (simgen_eval.registration
# .feature_loops), at most the CPUs the process may use.
FEATURE_THREADS = 2

"""Evaluation: ReID metrics, pose metrics, embedders, and the object-map localizer (DESIGN.md 6).

Heavy imports (open3d, torch, matplotlib) stay inside the modules and functions that need them,
so `import eval` is cheap.
"""

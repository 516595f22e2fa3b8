"""Rendering: the EGL renderer (renderer: the frame passes; meshes, view, gl: its batches, culling
and GL resources), its shaders and shadow maps, procedural textures, and the per-frame streams a
build writes (streams)."""

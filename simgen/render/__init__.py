"""Rendering: the EGL renderer (renderer), its shaders and shadow maps, procedural textures."""

import os

# Headless GL for every test that renders; must be set before any OpenGL import.
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

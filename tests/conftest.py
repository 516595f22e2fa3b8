import os

import pytest

# Headless GL for every test that renders; must be set before any OpenGL import.
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


@pytest.fixture(scope="module")
def one_torch_thread():
    """One intra-op thread for torch tests: the 2-core test machine is shared, and oversubscribed
    OpenMP threads made them 4x slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)

import os

import pytest
import torch

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


@pytest.fixture(autouse=True)
def _two_threads():
    torch.set_num_threads(2)
    yield


@pytest.fixture
def broken_method(monkeypatch):
    """Registers a method ``broken_fake`` whose render raises ``TypeError("boom")``; yields its name."""
    from dataclasses import dataclass

    import toolkit.methods
    from toolkit.methods import MethodSpec

    @dataclass(frozen=True)
    class Opts:
        step: float = 0.5

    def boom(scene, opts, stats):
        raise TypeError("boom")

    toolkit.methods.names()  # load the registry first, so the fake is an addition to it
    monkeypatch.setitem(toolkit.methods._REGISTRY, "broken_fake",
                        MethodSpec("broken_fake", Opts, boom, lambda scene, opts: None, "image-order"))
    yield "broken_fake"

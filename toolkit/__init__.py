"""Direct volume rendering toolkit: one scene, many methods, measured side by side.

>>> import toolkit
>>> scene = toolkit.scenes.load("gaussian_blob", size=32)
>>> res = toolkit.render(scene, method="raycast", step=0.5)
>>> res.image.shape
torch.Size([128, 128, 3])
"""
from .volume import Volume
from .transfer import (TransferFunction, TransferFunction1D, TransferFunction2D, LabelTransferFunction,
                       CurvatureTransferFunction, FuzzyTransferFunction, RegionOfInterest, StyleTransferFunction,
                       correct_opacity)
from .camera import Camera
from .compositing import Alpha, MIP, MinIP, Average, XRay, FirstHit, TwoLevel
from .shading import BlinnPhong
from .scene import Scene, RenderResult, RenderStats
from . import reconstruction, methods
from .render import render
from . import scenes, metrics, io, peers, acceleration
from .allocator import tune_allocator

__all__ = ["Volume", "TransferFunction", "TransferFunction1D", "TransferFunction2D",
           "LabelTransferFunction", "CurvatureTransferFunction", "FuzzyTransferFunction", "RegionOfInterest",
           "StyleTransferFunction", "correct_opacity", "Camera", "Alpha", "MIP", "MinIP", "Average",
           "XRay", "FirstHit", "TwoLevel", "BlinnPhong", "Scene", "RenderResult", "RenderStats", "render",
           "methods", "reconstruction", "scenes", "metrics", "tune_allocator"]
__version__ = "0.1.0"

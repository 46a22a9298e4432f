"""The catalogue of named scenes: analytic volumes (with their exact fields) and real data.

``names()`` lists them; ``load(name, size=..., width=..., height=..., **changes)`` builds the scene
(``changes`` go to :meth:`Scene.replace`, e.g. ``compositing="mip"``). Analytic scenes live on the
cube [-1, 1]³ sampled with ``size`` points per axis and carry the analytic ``field`` that the
reference method samples exactly. ``from_volume(volume_or_path, ...)`` builds a scene for your own
volume with a transfer function chosen from its histogram; ``parse_tf(spec, volume)`` reads the
``--tf`` specs of the command line (a colormap with an opacity ramp, or a JSON file of points).

Modules: :mod:`.catalogue` (registering, listing, describing and loading scenes by name),
:mod:`.analytic` (the analytic fields and their scenes), :mod:`.real_data` (the frog and MNI152
scenes), :mod:`.hard_cases` (numerically hard scenes) and :mod:`.own_volume` (a scene for your own
volume, and the transfer functions derived from a volume).
"""
from .catalogue import _CATALOGUE, describe, load, names, register
# the scene modules register themselves in this order, the order names() lists them in
from .analytic import (SHELL_RADII, TORUS_RADIUS, TORUS_SIGMA, TORUS_TILT, cube_volume, gaussian_blob_field,
                       marschner_lobb_field, nested_shells_field, small_blobs_field, sphere_field, surface_tf,
                       torus_axes, torus_field)
from .real_data import (FROG_DENSITY, FROG_DENSITY_TF, FROG_NAMES, FROG_OPERATORS, FROG_STYLES, FROG_TISSUES,
                        MNI_MATERIALS, _downsample, downsample, frog_body_volume, frog_density_volume)
from .hard_cases import HARD_CASE_OPTIONS
from .own_volume import DEFAULT_COLORMAP, default_tf, from_volume, histogram_ramp, parse_tf, profile_tf

__all__ = ["names", "describe", "load", "register", "from_volume", "parse_tf", "default_tf", "histogram_ramp",
           "profile_tf", "DEFAULT_COLORMAP", "cube_volume", "marschner_lobb_field", "gaussian_blob_field",
           "sphere_field", "nested_shells_field", "small_blobs_field", "torus_field", "torus_axes", "surface_tf",
           "SHELL_RADII", "TORUS_RADIUS", "TORUS_SIGMA", "TORUS_TILT", "downsample", "frog_density_volume",
           "frog_body_volume", "FROG_TISSUES", "FROG_NAMES", "FROG_DENSITY", "FROG_OPERATORS", "FROG_DENSITY_TF",
           "FROG_STYLES", "MNI_MATERIALS", "HARD_CASE_OPTIONS"]

"""Scene helpers shared by the renderer's tests: the reference scene of ../shared/data/render and
an image metric."""

import json

import numpy as np

from animkit.render import InverseSquare, Material, PointLight
from tests.conftest import shared_file


def psnr(image, reference, peak=1.0):
    """PSNR in dB of linear float images; peak 1.0 (display white) is stricter than the
    reference's maximum (~2.5 with Gooch highlights)."""
    mse = np.mean((np.asarray(image, np.float64) - np.asarray(reference, np.float64)) ** 2)
    return np.inf if mse == 0 else 10 * np.log10(peak * peak / mse)


def reference_scene(size):
    """(keyword arguments of render() for the reference scene at size², scene dict)."""
    scene = json.loads(shared_file("render", "scene.json").read_text())
    # Square images share one projection (aspect 1), so any size can reuse the 256² matrices.
    mats = scene["matrices"]["256x256"]
    lights = [PointLight(l["position"], l["color"], InverseSquare(r0=scene["falloff"]["r0"],
                                                                   epsilon=scene["falloff"]["epsilon"],
                                                                   r_max=l["r_max"]))
              for l in scene["lights"]]
    kwargs = dict(view=np.array(mats["view"]), projection=np.array(mats["projection"]), lights=lights,
                  material=Material("gooch", scene["surface_color"]), width=size, height=size,
                  background=scene["clear_color"][:3])
    return kwargs, scene


def load_mesh(name):
    data = np.load(shared_file("render", "meshes", f"{name}.npz"))
    return {k: data[k] for k in data.files}

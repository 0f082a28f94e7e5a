"""The demo's pictures: the methods side by side, labelled, as a PNG and an animated GIF.

Each panel is one method's decoded frame drawn by animkit's rasterizer with the same camera and
lights (``animkit render``'s three-point rig), so the panels differ only by the skinning. The
camera fits the points it is given (the twist frame for the PNG, every frame for the GIF) as
tightly as the frustum allows, from a three-quarter view. Labels are drawn with Pillow's
ImageDraw into a coverage mask that is blended into the linear float image, so text and render
go through the same writer.
"""

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from animkit.math import projection
from animkit.math.mesh import bounding_box
from animkit.render import Material, render
from animkit.render.camera import bounding_sphere
from animkit.render.image import write_gif, write_png
from animkit.render.lights import three_point_rig

PNG_PANEL = 420
GIF_PANEL = 300
GIF_FPS = 12
LABEL_BAND = 0.13          # of the panel height, above each panel
BACKGROUND = (0.93, 0.93, 0.95)
TEXT_COLOR = (0.05, 0.05, 0.08)
SURFACE = (0.85, 0.52, 0.36)
FOVY = np.radians(28.0)
# From the front, a little from above and from the hand's side: the bend and the hand's twist
# both read in the silhouette, and the shading shows the collapse at the wrist.
VIEW_DIRECTION = np.array([0.25, 0.3, 1.0])


def render_units(methods, gif_frames):
    """Progress units of draw_comparison: one per rendered panel."""
    return methods * (1 + gif_frames)


def _camera(points, aspect):
    """View and projection matrices that fit ``points`` (N, 3) with a small margin.

    The target is the centre of the points' extent across the screen; the distance is the
    smallest at which every point lies inside the frustum, then 12% more.
    """
    forward = -VIEW_DIRECTION / np.linalg.norm(VIEW_DIRECTION)
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    x, y, z = p @ right, p @ up, p @ forward
    target = right * 0.5 * (x.min() + x.max()) + up * 0.5 * (y.min() + y.max()) + forward * z.mean()
    q = p - target
    x, y, depth = q @ right, q @ up, q @ forward
    tan = np.tan(0.5 * FOVY)
    # A point at depth `depth` beyond the target, seen from distance d, fits when
    # |x| <= (d + depth) tan * aspect and |y| <= (d + depth) tan.
    distance = 1.12 * np.max(np.maximum(np.abs(x) / (tan * aspect), np.abs(y) / tan) - depth)
    eye = target - forward * distance
    radius = np.sqrt((q ** 2).sum(1).max())
    view = projection.look_at(eye, target, up)
    proj = projection.perspective(FOVY, aspect, max(1e-3, distance - 2 * radius), distance + 2 * radius)
    return view, proj


def _lights(points):
    # animkit render's default key/fill/rim rig, around the bounding sphere of what is framed.
    return three_point_rig(*bounding_sphere(*bounding_box(points)))


def _panel(points, faces, setup, size):
    view, proj, lights = setup
    result = render(
        points, faces, view=view, projection=proj, lights=lights,
        material=Material(model="lambert", surface_color=SURFACE),
        width=size, height=size, background=BACKGROUND,
    )
    return np.asarray(result.color, dtype=np.float32)


def _font(pixels):
    return ImageFont.load_default(size=max(10, int(pixels)))


def _stamp(image, text, xy, size, *, anchor="mm"):
    """Blend ``text`` into the float image (H, W, 3) at ``xy`` in place."""
    height, width, _ = image.shape
    mask = Image.new("L", (width, height), 0)
    ImageDraw.Draw(mask).text(xy, text, fill=255, font=_font(size), anchor=anchor)
    alpha = (np.asarray(mask, dtype=np.float32) / 255.0)[..., None]
    image *= 1.0 - alpha
    image += alpha * np.asarray(TEXT_COLOR, dtype=np.float32)


def _compose(panels, labels, title=None):
    """Panels (each (S, S, 3)) side by side under a band with their labels (and a title).

    ``labels`` holds one label per panel: a string, or (headline, detail) drawn on two lines,
    the headline larger.
    """
    size = panels[0].shape[0]
    band = int(round(LABEL_BAND * size))
    two_lines = any(not isinstance(label, str) for label in labels)
    label_band = int(band * (1.6 if two_lines else 1.0))
    title_band = band if title else 0
    image = np.empty((title_band + label_band + size, size * len(panels), 3), dtype=np.float32)
    image[:] = BACKGROUND
    for k, (panel, label) in enumerate(zip(panels, labels)):
        image[title_band + label_band:, k * size:(k + 1) * size] = panel
        centre = k * size + size // 2
        if isinstance(label, str):
            _stamp(image, label, (centre, title_band + label_band // 2), 0.5 * band)
        else:
            headline, detail = label
            _stamp(image, headline, (centre, title_band + int(0.45 * band)), 0.55 * band)
            _stamp(image, detail, (centre, title_band + int(1.15 * band)), 0.38 * band)
    if title:
        _stamp(image, title, (image.shape[1] // 2, title_band // 2 + 2), 0.42 * band)
    return image


def draw_comparison(out_dir, faces, decoded, details, *, twist_frame, gif_every, title, progress=None):
    """Write comparison.png (frame ``twist_frame``) and comparison.gif (every ``gif_every``-th
    frame) of ``decoded``: method → (F, V, 3) positions. In the PNG each method's name is shown
    over ``details[method]`` (a line of text). Returns {file name: path}."""
    tick = progress or (lambda n: None)
    methods = list(decoded)
    twist_points = np.concatenate([decoded[m][twist_frame] for m in methods])
    setup = (*_camera(twist_points, 1.0), _lights(twist_points))
    panels = []
    for m in methods:
        panels.append(_panel(decoded[m][twist_frame], faces, setup, PNG_PANEL))
        tick(1)
    png = out_dir / "comparison.png"
    write_png(png, _compose(panels, [(m, details[m]) for m in methods], title))

    frames = range(0, decoded[methods[0]].shape[0], gif_every)
    # One camera and one light rig for the whole clip (every method, every frame) so the GIF
    # neither zooms nor flickers.
    clip_points = np.concatenate([decoded[m][::gif_every].reshape(-1, 3) for m in methods])
    setup = (*_camera(clip_points, 1.0), _lights(clip_points))
    gif_frames = []
    for f in frames:
        row = []
        for m in methods:
            row.append(_panel(decoded[m][f], faces, setup, GIF_PANEL))
            tick(1)
        gif_frames.append(_compose(row, methods))
    gif = out_dir / "comparison.gif"
    write_gif(gif, gif_frames, fps=GIF_FPS)
    return {"comparison.png": png, "comparison.gif": gif}

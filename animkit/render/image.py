"""Writing linear float images as 8-bit PNG and animated GIF (Pillow), atomically.

Colours are clamped to [0, 1] and quantized as round(c · 255) with no transfer curve, exactly
as the reference PNGs of ../shared/data/render were written, so a PNG of a render can be
compared with theirs byte for byte.
"""

import numpy as np

from animkit.atomic import atomic_write
from animkit.errors import InputError


def to_uint8(rgb):
    """(H, W, 3) linear float → uint8: round(clip(c, 0, 1) · 255); NaN becomes 0."""
    a = np.asarray(rgb, dtype=np.float32)
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"rgb: expected an (H, W, 3) image, got shape {a.shape}")
    return np.rint(np.clip(np.nan_to_num(a, nan=0.0), 0.0, 1.0) * 255.0).astype(np.uint8)


def write_png(path, rgb_float):
    """Write one (H, W, 3) linear float image as an RGB PNG."""
    from PIL import Image

    image = Image.fromarray(to_uint8(rgb_float), mode="RGB")
    with atomic_write(path) as handle:
        image.save(handle, format="PNG")


def write_gif(path, frames, fps):
    """Write (H, W, 3) float frames as a looping animated GIF at ``fps`` frames per second.

    Each frame gets its own adaptive 256-colour palette (the previews are smooth shading, where
    one shared palette would band).
    """
    from PIL import Image

    frames = list(frames)
    if not frames:
        raise InputError("frames: expected at least one image")
    fps = float(fps)
    if not fps > 0:
        raise InputError(f"fps: expected a positive frame rate, got {fps}")
    shape = np.shape(frames[0])
    images = []
    for i, frame in enumerate(frames):
        if np.shape(frame) != shape:
            raise InputError(f"frames[{i}]: shape {np.shape(frame)} differs from frame 0's {shape}")
        images.append(Image.fromarray(to_uint8(frame), mode="RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT))
    # GIF stores delays in hundredths of a second.
    duration = max(2, int(round(100.0 / fps))) * 10
    with atomic_write(path) as handle:
        images[0].save(handle, format="GIF", save_all=True, append_images=images[1:], duration=duration,
                       loop=0, disposal=1)

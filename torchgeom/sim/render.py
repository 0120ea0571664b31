"""Pictures of a trial: frames from PyBullet's CPU TinyRenderer (DIRECT mode, no GUI) and a filmstrip PNG."""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np

from torchgeom.sim.scene import Scene

__all__ = ["render", "filmstrip", "FRAME_SIZE"]

FRAME_SIZE = (320, 240)  # width, height in pixels
# The camera looks at the object from the robot's front right, above the table.
CAMERA_OFFSET = np.array([0.3, -0.8, 0.6])
TARGET_OFFSET = np.array([-0.15, 0.0, 0.15])


def render(scene: Scene, size: tuple[int, int] = FRAME_SIZE) -> np.ndarray:
    """An RGB frame ``(H, W, 3)`` uint8 of the scene, looking at the object's nominal place."""
    if scene.spec is None:
        raise RuntimeError("Scene.reset(spec, q) must be called before rendering")
    centre = np.array(scene.spec.position)
    return scene.world.camera_image(size[0], size[1], centre + CAMERA_OFFSET, centre + TARGET_OFFSET)


def filmstrip(frames: Mapping[str, np.ndarray], path: str | os.PathLike, title: str = "") -> str:
    """Write the frames side by side, each under its label, as a PNG; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not frames:
        raise ValueError("frames must hold at least one frame (run_trial(..., record_frames=True))")
    n = len(frames)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 2.75), squeeze=False)
    for ax, (label, image) in zip(axes[0], frames.items()):
        ax.imshow(np.asarray(image))
        ax.set_title(label, fontsize=10)
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return os.fspath(path)

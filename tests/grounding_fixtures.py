"""Generated scenes for the grounding tests: coloured object images, a colour encoder, a taught agent.

The colour encoder turns an image into a histogram of the hues of its
saturated pixels (plus one bin for grey), so crops of a red object and a blue
one have near-orthogonal features and a few-shot head tells them apart exactly;
no weights, no data set, milliseconds per crop.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

#: Object colours (RGB) by label; hues far apart. The scenes are made of these.
COLOURS = {"red": (220, 30, 30), "green": (30, 190, 40), "blue": (40, 60, 220), "yellow": (230, 220, 30)}


def _hue(degrees: float) -> tuple[int, int, int]:
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(degrees / 360.0, 0.85, 0.85)
    return round(255 * r), round(255 * g), round(255 * b)


#: More labels, taught but never in a scene: at the centres of hue bins of the encoder that the scene
#: colours (and their noise) do not reach. The memory's confidence
#: opens "I think" only when enough never-seen objects (left-out labels) have been tried against it (about
#: 11: fewshot/calibration.py), so a memory of the four scene colours alone answers "I am not sure" only.
EXTRA_COLOURS = {f"hue{d:g}": _hue(d) for d in (37.5, 97.5, 157.5, 187.5, 202.5, 277.5, 307.5, 322.5)}
ALL_COLOURS = {**COLOURS, **EXTRA_COLOURS}


class HueEncoder:
    """Encoder protocol: 25-d L2-normalised histogram (24 hue bins of saturated pixels + 1 grey bin)."""

    name = "test-hue"
    dim = 25

    def __init__(self) -> None:
        self.calls = 0
        self.images = 0

    def encode(self, images):
        self.calls += 1
        self.images += len(images)
        out = np.zeros((len(images), self.dim), dtype=np.float32)
        for i, img in enumerate(images):
            hsv = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2HSV)
            sat = hsv[:, :, 1] > 80
            hue_bins = (hsv[:, :, 0][sat].astype(np.int32) * 24) // 180
            out[i, :24] = np.bincount(hue_bins, minlength=24)[:24]
            out[i, 24] = (~sat).sum()
        out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
        return out


def object_image(label: str, rng: np.random.Generator, size: tuple[int, int] = (120, 100)) -> np.ndarray:
    """A photo-like object image: the label's colour with a darker band and sensor noise (w x h)."""
    w, h = size
    img = np.empty((h, w, 3), dtype=np.float32)
    img[:] = ALL_COLOURS[label]
    img[h // 3 : h // 2] *= 0.7
    img += rng.normal(0, 6, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def write_tree(root: Path, labels=tuple(COLOURS), per_label: int = 8, seed: int = 2) -> Path:
    """An ImageFolder tree (<label>/<label><i>.png) of generated object images, for evaluate_scenes."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    for lbl in labels:
        (root / lbl).mkdir(parents=True)
        for i in range(per_label):
            Image.fromarray(object_image(lbl, rng)).save(root / lbl / f"{lbl}{i}.png")
    return root


def teach(agent, labels=tuple(ALL_COLOURS), shots: int = 5, seed: int = 1) -> None:
    """Teach each label from shots generated object images."""
    rng = np.random.default_rng(seed)
    for lbl in labels:
        for _ in range(shots):
            agent.learn(lbl, object_image(lbl, rng, (int(rng.integers(80, 160)), int(rng.integers(80, 160)))))


def open_taught_agent(path: Path, labels=tuple(ALL_COLOURS)):
    """An agent over a fresh memory with the colour encoder, every label taught."""
    from fastvg.agent import Agent

    agent = Agent.open(path, encoder=HueEncoder())
    teach(agent, labels)
    return agent


def scene(labels, seed: int = 0, kind: str = "plain"):
    """A composed 640 x 480 scene of generated objects (fastvg.experiments.scenes.compose_scene)."""
    from fastvg.experiments.scenes import compose_scene

    rng = np.random.default_rng(seed)
    items = [(lbl, object_image(lbl, rng), f"{lbl}.png") for lbl in labels]
    return compose_scene(items, rng, kind=kind)

"""The shape and material classifier: a small CNN on RGB + height crops of each detection.

Input, per detection, a square crop around its bounding box (the box's longer side plus a
margin), resized to ``CROP`` × ``CROP`` pixels, with five channels:

* the colour divided by the bare table's colour in the same frame (a white reference the cell
  always shows), so that a material looks the same under bright and dim light as long as the
  camera does not clip or drown in noise;
* the height above the table [m] / 0.1, which carries the shape (flat top, dome, ridge);
* the detection mask, which says which of the objects in the crop is meant;

and two numbers: the crop's side in metres / 0.1 (the object's scale, lost by the resize) and
the table's brightness / 255 (how much light there is, so the network can be less sure in the
dark). Two heads give the shape class (box, upright cylinder, lying cylinder, sphere) and the
material (the catalog's six). About 78 k parameters; a batch of seven crops costs ≈ 4 ms on
one core.

The shipped weights (``perception/weights/classifier.pt``) hold only tensors, numbers and
strings and are loaded with ``torch.load(..., weights_only=True)``, which refuses anything that
could run code.
"""

from __future__ import annotations

import importlib.resources
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from adaptarm.errors import PerceptionError

FloatArray = npt.NDArray[np.float64]

CROP = 32  # [px] side of the classifier's input
CROP_MARGIN = 4  # [px] added on each side of the bounding box before the resize
HEIGHT_SCALE = 0.1  # [m] heights are divided by this
SCALE_REF = 0.1  # [m] crop sides are divided by this
N_CHANNELS = 5
N_SCALARS = 2
WEIGHTS_FORMAT = 1
DEFAULT_WEIGHTS = "classifier.pt"


def crop_window(bbox: tuple[int, int, int, int], shape: tuple[int, int]) -> tuple[int, int, int]:
    """The square window ``(x0, y0, side)`` [px] around a bounding box (may leave the image)."""
    x, y, w, h = bbox
    side = max(w, h) + 2 * CROP_MARGIN
    cx, cy = x + 0.5 * w, y + 0.5 * h
    return round(cx - 0.5 * side), round(cy - 0.5 * side), side


def make_crop(
    rgb: npt.NDArray[np.uint8],
    heights: npt.NDArray[np.float32],
    mask_full: npt.NDArray[np.bool_] | None,
    bbox: tuple[int, int, int, int],
    table_rgb: FloatArray,
    *,
    mask: npt.NDArray[np.bool_] | None = None,
) -> npt.NDArray[np.float32]:
    """The classifier's (5, CROP, CROP) input for one detection.

    Args:
        rgb: The frame's colour image (H, W, 3).
        heights: Height of every pixel above the table (H, W) [m], NaN where unknown.
        mask_full: The detection's mask in the full image, or None to use ``mask``.
        bbox: The detection's bounding box ``(x, y, w, h)`` [px].
        table_rgb: The bare table's colour in this frame (3,) [0-255].
        mask: The detection's mask inside ``bbox`` (used when ``mask_full`` is None).

    Returns:
        The crop, float32.
    """
    H, W = heights.shape
    x0, y0, side = crop_window(bbox, (H, W))
    pad = max(0, -x0, -y0, x0 + side - W, y0 + side - H)
    xs, ys = x0 + pad, y0 + pad
    rgb_p = np.pad(rgb, ((pad, pad), (pad, pad), (0, 0)), mode="edge") if pad else rgb
    h_p = np.pad(heights, pad, mode="constant") if pad else heights
    c_rgb = rgb_p[ys : ys + side, xs : xs + side].astype(np.float32)
    c_h = np.nan_to_num(h_p[ys : ys + side, xs : xs + side], nan=0.0)
    c_m = np.zeros((side, side), np.float32)
    if mask_full is not None:
        m_p = np.pad(mask_full, pad) if pad else mask_full
        c_m[:] = m_p[ys : ys + side, xs : xs + side]
    elif mask is not None:
        bx, by, bw, bh = bbox
        c_m[by - y0 : by - y0 + bh, bx - x0 : bx - x0 + bw] = mask
    white = np.where(np.isfinite(table_rgb) & (table_rgb > 1.0), table_rgb, 255.0)
    c_rgb = np.clip(c_rgb / white.astype(np.float32) * 0.5, 0.0, 2.0)
    # cv2.resize takes at most four channels: colour, then height and mask.
    size = (CROP, CROP)
    colour = cv2.resize(c_rgb, size, interpolation=cv2.INTER_AREA)
    rest = np.dstack([np.clip(c_h / HEIGHT_SCALE, 0.0, 2.0), c_m]).astype(np.float32)
    rest = np.asarray(cv2.resize(rest, size, interpolation=cv2.INTER_AREA), dtype=np.float32)
    out = np.concatenate([colour.transpose(2, 0, 1), rest.transpose(2, 0, 1)])
    return np.ascontiguousarray(out, dtype=np.float32)


def crop_scalars(side_px: int, depth: float, focal: float, table_rgb: FloatArray) -> FloatArray:
    """The classifier's two scalar inputs: crop side [m] / 0.1 and table brightness / 255."""
    side_m = side_px * depth / focal if math.isfinite(depth) else 0.0
    bright = float(np.mean(table_rgb)) / 255.0 if np.all(np.isfinite(table_rgb)) else 0.0
    return np.array([side_m / SCALE_REF, bright], dtype=np.float32)


class ObjectNet(nn.Module):
    """The CNN: three conv blocks, global average pooling, scalars appended, two heads.

    Args:
        n_shapes: Number of shape classes.
        n_materials: Number of material classes.
        width: Channels of the first block (doubled in the later ones).
    """

    def __init__(self, n_shapes: int, n_materials: int, width: int = 16) -> None:
        super().__init__()

        def block(c_in: int, c_out: int) -> nn.Sequential:
            return nn.Sequential(
                nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
                nn.BatchNorm2d(c_out),
                nn.ReLU(inplace=True),
                nn.Conv2d(c_out, c_out, 3, padding=1, bias=False),
                nn.BatchNorm2d(c_out),
                nn.ReLU(inplace=True),
                nn.MaxPool2d(2),
            )

        self.features = nn.Sequential(
            block(N_CHANNELS, width), block(width, 2 * width), block(2 * width, 4 * width)
        )
        self.hidden = nn.Sequential(nn.Linear(4 * width + N_SCALARS, 64), nn.ReLU(inplace=True))
        self.shape_head = nn.Linear(64, n_shapes)
        self.material_head = nn.Linear(64, n_materials)

    def forward(self, x: torch.Tensor, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits of the shape and material classes for crops ``x`` and scalars ``s``."""
        f = self.features(x).mean(dim=(2, 3))
        z = self.hidden(torch.cat([f, s], dim=1))
        return self.shape_head(z), self.material_head(z)


@dataclass(frozen=True)
class ClassProbabilities:
    """The classifier's answer for one crop.

    Attributes:
        shape: Shape class probabilities (in ``Classifier.shape_classes`` order).
        material: Material class probabilities (in ``Classifier.material_classes`` order).
    """

    shape: FloatArray
    material: FloatArray


class Classifier:
    """The trained CNN with its class names, ready for inference (CPU, eval mode).

    Args:
        net: The network.
        shape_classes: Shape class names, in the head's order.
        material_classes: Material class names, in the head's order.
        temperature: Softmax temperature (≥ 1 softens over-confident logits), fitted on
            validation scenes at training time.
    """

    def __init__(
        self,
        net: ObjectNet,
        shape_classes: tuple[str, ...],
        material_classes: tuple[str, ...],
        temperature: tuple[float, float] = (1.0, 1.0),
    ) -> None:
        self.net = net.eval()
        self.shape_classes = shape_classes
        self.material_classes = material_classes
        self.temperature = temperature

    @classmethod
    def load(cls, path: str | Path | None = None) -> Classifier:
        """Load weights saved by :meth:`save` (default: the shipped ones), safely.

        Args:
            path: A ``.pt`` file, or None for ``perception/weights/classifier.pt``.

        Returns:
            The classifier.

        Raises:
            PerceptionError: The file is missing, not a weights file of this format, or holds
                anything but tensors, numbers and strings.
        """
        if path is None:
            resource = importlib.resources.files("adaptarm.perception") / "weights"
            path = Path(str(resource / DEFAULT_WEIGHTS))
        path = Path(path)
        if not path.is_file():
            raise PerceptionError(
                f"classifier weights {path} not found; retrain them with "
                "`python -m adaptarm.perception.train --out perception/weights/classifier.pt`"
            )
        try:
            blob: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # torch raises UnpicklingError, RuntimeError, EOFError, ...
            raise PerceptionError(f"cannot load classifier weights {path} safely: {err}") from err
        if not isinstance(blob, dict) or blob.get("format") != WEIGHTS_FORMAT:
            raise PerceptionError(
                f"{path} is not an adaptarm classifier weights file of format {WEIGHTS_FORMAT}"
            )
        try:
            shapes = tuple(str(c) for c in blob["shape_classes"])
            materials = tuple(str(c) for c in blob["material_classes"])
            net = ObjectNet(len(shapes), len(materials), int(blob["width"]))
            net.load_state_dict(blob["state_dict"])
            temp = tuple(float(t) for t in blob.get("temperature", (1.0, 1.0)))
            if len(temp) != 2 or not all(math.isfinite(t) and t > 0 for t in temp):
                raise ValueError(f"temperature must be two finite numbers > 0, got {temp}")
        # A format tag with missing keys, wrong shapes or bad values is a foreign file too.
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            raise PerceptionError(
                f"{path} is not a valid adaptarm classifier weights file of format "
                f"{WEIGHTS_FORMAT}: {type(err).__name__}: {err}"
            ) from err
        return cls(net, shapes, materials, (temp[0], temp[1]))

    def save(self, path: str | Path, extra: dict[str, Any] | None = None) -> None:
        """Save the weights and class names (tensors, numbers and strings only)."""
        first = self.net.features[0]  # nn.Sequential: conv, norm, activation
        width = int(first[0].out_channels)  # type: ignore[index]
        blob = {
            "format": WEIGHTS_FORMAT,
            "width": int(width),
            "shape_classes": list(self.shape_classes),
            "material_classes": list(self.material_classes),
            "temperature": list(self.temperature),
            "state_dict": {k: v.detach().cpu() for k, v in self.net.state_dict().items()},
            **(extra or {}),
        }
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        torch.save(blob, path)

    @torch.inference_mode()
    def predict(self, crops: npt.ArrayLike, scalars: npt.ArrayLike) -> list[ClassProbabilities]:
        """Class probabilities for a batch of crops (N, 5, CROP, CROP) and scalars (N, 2)."""
        x = torch.as_tensor(np.asarray(crops, dtype=np.float32))
        if x.ndim != 4 or x.shape[0] == 0:
            return []
        s = torch.as_tensor(np.asarray(scalars, dtype=np.float32))
        shape_logits, material_logits = self.net(x, s)
        p_shape = torch.softmax(shape_logits / self.temperature[0], dim=1).numpy()
        p_mat = torch.softmax(material_logits / self.temperature[1], dim=1).numpy()
        return [
            ClassProbabilities(p_shape[i].astype(np.float64), p_mat[i].astype(np.float64))
            for i in range(len(p_shape))
        ]


def classifier_inputs(
    rgb: npt.NDArray[np.uint8],
    depth: npt.NDArray[np.float32],
    focal: float,
    segmentation: Any,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Crops (N, 5, CROP, CROP) and scalars (N, 2) of every detection of a segmentation.

    Training (:mod:`adaptarm.perception.dataset`) and inference
    (:class:`~adaptarm.perception.pipeline.Perception`) both call this, so the network sees the
    same inputs in both.

    Args:
        rgb: The frame's colour image.
        depth: The frame's depth image [m].
        focal: The camera's focal length [px].
        segmentation: A :class:`~adaptarm.perception.segmentation.Segmentation`.

    Returns:
        The crops and the scalars.
    """
    dets = segmentation.detections
    crops = np.empty((len(dets), N_CHANNELS, CROP, CROP), np.float32)
    scalars = np.empty((len(dets), N_SCALARS), np.float32)
    for i, d in enumerate(dets):
        crops[i] = make_crop(
            rgb, segmentation.heights, None, d.bbox, segmentation.table_rgb, mask=d.mask
        )
        side = crop_window(d.bbox, depth.shape)[2]
        z = float(np.median(depth[d.rows, d.cols]))
        scalars[i] = crop_scalars(side, z, focal, segmentation.table_rgb)
    return crops, scalars

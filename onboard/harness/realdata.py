"""Labelled real-image sets for the perception bench: COCO-style boxes or SUIM colour-coded masks.

Two layouts are read (:func:`load_image_set` tells them apart):

- **COCO** (``annotations_coco.json`` or ``annotations.json`` in the folder, as
  ../shared/data/robosub_transdec): ``images[].file_name`` relative to the folder, ``annotations[]``
  with ``bbox = [x, y, w, h]`` in pixels, optional ``segmentation`` (polygons ``[[x0, y0, x1, y1,
  ...], ...]`` or uncompressed RLE ``{"counts": [...], "size": [h, w]}``, column-major as COCO) and
  optional ``track_id``. Per image an optional ``clip_id`` and ``upstream_index`` (the frame number
  in the source video) place it in a sequence; without them the file order is the frame number.
- **SUIM** (``images/*.jpg`` and ``masks/*.bmp`` of the same stem, as ../shared/data/suim_sample):
  RGB masks in the SUIM colour code (each channel thresholded at 128). The object classes are
  divers (HD, blue), wrecks (WR, cyan), robots (RO, red) and fish (FV, yellow); every 8-connected
  region of one of them of at least ``min_region_px`` pixels is one object (no track ids). Water,
  plants, reef and sea floor are background.

All coordinates are pixels of the image as stored (x right, y down).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

SUIM_OBJECT_CLASSES: dict[str, tuple[int, int, int]] = {  # name -> (R, G, B) in the SUIM code
    "diver": (0, 0, 1),
    "wreck": (0, 1, 1),
    "robot": (1, 0, 0),
    "fish": (1, 1, 0),
}
COCO_ANNOTATION_FILES = ("annotations_coco.json", "annotations.json")


class DatasetError(ValueError):
    """A dataset folder is missing or not in a supported layout."""


@dataclass(frozen=True)
class LabelledObject:
    """One labelled object: box (x, y, width, height) px, class name, optional mask and track id."""

    bbox: tuple[float, float, float, float]
    label: str
    track_id: int | None = None
    mask: np.ndarray | None = None  # bool [height, width], or None when the set has boxes only


@dataclass(frozen=True)
class LabelledImage:
    """One image of a set: its file, size, place in a sequence and labelled objects."""

    path: Path
    width: int
    height: int
    sequence: int  # clip id (0 when the set is not a sequence)
    frame: int  # frame number within the source (upstream index or file order)
    objects: tuple[LabelledObject, ...]

    def read(self) -> np.ndarray:
        """The image, BGR uint8."""
        img = cv2.imread(str(self.path), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"{self.path}: not a readable image")
        return img

    def jpeg_bytes(self) -> bytes:
        """The image as JPEG bytes (the file itself when it is a JPEG, as a camera would send it)."""
        if self.path.suffix.lower() in (".jpg", ".jpeg"):
            return self.path.read_bytes()
        ok, buf = cv2.imencode(".jpg", self.read(), [cv2.IMWRITE_JPEG_QUALITY, 90])
        if not ok:
            raise DatasetError(f"{self.path}: JPEG encoding failed")
        return buf.tobytes()


@dataclass(frozen=True)
class ImageSet:
    """A labelled image set: ``kind`` is ``coco`` or ``suim``."""

    name: str
    kind: str
    root: Path
    images: tuple[LabelledImage, ...]

    @property
    def has_masks(self) -> bool:
        return any(o.mask is not None for im in self.images for o in im.objects)

    @property
    def has_tracks(self) -> bool:
        return any(o.track_id is not None for im in self.images for o in im.objects)

    def subset(self, step: int = 1, offset: int = 0, limit: int | None = None) -> ImageSet:
        """Every ``step``-th image starting at ``offset`` (at most ``limit``)."""
        picked = self.images[offset :: max(1, step)]
        return ImageSet(self.name, self.kind, self.root, picked[:limit] if limit else picked)

    def sequences(self, ids: set[int] | frozenset[int]) -> ImageSet:
        """The images of the given sequences (clip ids) only, in order; a :class:`DatasetError` when
        an id is not in the set (a typo would otherwise score an empty or partial set)."""
        have = {im.sequence for im in self.images}
        missing = sorted(set(ids) - have)
        if missing:
            raise DatasetError(f"{self.name}: no sequence (clip id) {missing}; it has {sorted(have)}")
        return ImageSet(self.name, self.kind, self.root, tuple(im for im in self.images if im.sequence in ids))


def _coco_mask(seg: object, width: int, height: int) -> np.ndarray | None:
    if not seg:
        return None
    if isinstance(seg, list):  # polygons
        mask = np.zeros((height, width), np.uint8)
        for poly in seg:
            pts = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
            if len(pts) >= 3:
                cv2.fillPoly(mask, [np.round(pts).astype(np.int32)], 1)
        return mask.astype(bool)
    if isinstance(seg, dict) and isinstance(seg.get("counts"), list):  # uncompressed RLE, column-major
        h, w = (int(v) for v in seg.get("size", (height, width)))
        flat = np.zeros(h * w, bool)
        pos, val = 0, False
        for run in seg["counts"]:
            flat[pos : pos + int(run)] = val
            pos += int(run)
            val = not val
        return flat.reshape(w, h).T.copy()
    raise DatasetError("segmentation: only polygons and uncompressed RLE are supported (no compressed RLE)")


def load_coco(root: Path, annotation_file: Path | None = None) -> ImageSet:
    """A COCO-style set (see the module docstring)."""
    root = Path(root)
    ann_path = annotation_file or next((root / n for n in COCO_ANNOTATION_FILES if (root / n).is_file()), None)
    if ann_path is None:
        raise DatasetError(f"{root}: no {' or '.join(COCO_ANNOTATION_FILES)}")
    try:
        doc = json.loads(Path(ann_path).read_text(encoding="utf-8"))
        cats = {int(c["id"]): str(c["name"]) for c in doc.get("categories", [])}
        per_image: dict[int, list[LabelledObject]] = {}
        images = {int(im["id"]): im for im in doc["images"]}
        for a in doc.get("annotations", []):
            im = images[int(a["image_id"])]
            x, y, w, h = (float(v) for v in a["bbox"])
            track = a.get("track_id")
            per_image.setdefault(int(a["image_id"]), []).append(
                LabelledObject(
                    bbox=(x, y, w, h),
                    label=cats.get(int(a.get("category_id", -1)), str(a.get("category_id"))),
                    track_id=None if track is None else int(track),
                    mask=_coco_mask(a.get("segmentation"), int(im["width"]), int(im["height"])),
                )
            )
        out = []
        for order, (iid, im) in enumerate(sorted(images.items(), key=lambda kv: kv[0])):
            out.append(
                LabelledImage(
                    path=root / str(im["file_name"]),
                    width=int(im["width"]),
                    height=int(im["height"]),
                    sequence=int(im.get("clip_id", 0)),
                    frame=int(im.get("upstream_index", order)),
                    objects=tuple(per_image.get(iid, ())),
                )
            )
    except (KeyError, TypeError, ValueError) as exc:
        raise DatasetError(f"{ann_path}: not a COCO detection file (bad or missing {exc})") from exc
    for im in out:
        if not im.path.is_file():
            raise DatasetError(f"{im.path}: image listed in {Path(ann_path).name} is missing")
    return ImageSet(root.name, "coco", root, tuple(out))


def suim_objects(mask_rgb: np.ndarray, min_region_px: int = 500) -> list[LabelledObject]:
    """The object regions of a SUIM RGB mask [h, w, 3] (R, G, B order)."""
    bits = mask_rgb >= 128
    out = []
    for name, code in SUIM_OBJECT_CLASSES.items():
        sel = np.all(bits == np.asarray(code, bool), axis=2).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(sel, connectivity=8)
        for k in range(1, n):
            x, y, w, h, area = (int(v) for v in stats[k])
            if area >= min_region_px:
                out.append(LabelledObject(bbox=(float(x), float(y), float(w), float(h)), label=name, mask=labels == k))
    return out


def load_suim(root: Path, min_region_px: int = 500) -> ImageSet:
    """A SUIM-style set: ``images/<stem>.jpg`` with ``masks/<stem>.bmp``."""
    root = Path(root)
    out = []
    for order, img_path in enumerate(sorted((root / "images").glob("*.jpg"))):
        mask_path = root / "masks" / f"{img_path.stem}.bmp"
        if not mask_path.is_file():
            raise DatasetError(f"{img_path}: no mask {mask_path.name} in {root / 'masks'}")
        bgr = cv2.imread(str(mask_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DatasetError(f"{mask_path}: not a readable image")
        h, w = bgr.shape[:2]
        out.append(
            LabelledImage(
                path=img_path,
                width=w,
                height=h,
                sequence=0,
                frame=order,
                objects=tuple(suim_objects(bgr[:, :, ::-1], min_region_px)),
            )
        )
    if not out:
        raise DatasetError(f"{root}: no images/*.jpg")
    return ImageSet(root.name, "suim", root, tuple(out))


def load_image_set(root: str | Path) -> ImageSet:
    """The set in ``root``: COCO when it holds a COCO annotation file, SUIM when it has images/ and masks/."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: not a folder")
    if any((root / n).is_file() for n in COCO_ANNOTATION_FILES):
        return load_coco(root)
    if (root / "images").is_dir() and (root / "masks").is_dir():
        return load_suim(root)
    raise DatasetError(
        f"{root}: neither a COCO set ({', '.join(COCO_ANNOTATION_FILES)}) nor a SUIM set (images/ and masks/)"
    )

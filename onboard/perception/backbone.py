"""The DINO backbone: an onnxruntime session over an OASIS patch-token model.

Takes a BGR image of any size (OpenCV order, uint8), resizes it to the network input
(``perception.input_width x input_height``, each a multiple of the patch size; the aspect ratio
follows the config, so a 640x480 frame at 448x336 keeps its shape), converts it to RGB 0..255 NCHW
float32 and runs the model. Normalisation is inside the graph (see
:mod:`onboard.perception.onnx_graph`). The patch grid is ``h = H / patch`` rows by ``w = W / patch``
columns; patch (r, c) covers input pixels ``[r*p, (r+1)*p) x [c*p, (c+1)*p)``, i.e. image pixels
scaled by ``image_size / input_size`` per axis.

Sessions: one per input size, created with that size fixed (``add_free_dimension_override_by_name``
on the interface's ``height`` and ``width``), so onnxruntime folds everything that depends only on
the size, above all the bicubic interpolation of the position embeddings (about 13 % of an int8
forward when the size is left dynamic), into constants once. The configured size gets its session
at start; up to :data:`MAX_FIXED_SESSIONS` other sizes (the crop embedding's 224x224) get theirs on
first use, and any further size runs on one shared dynamic-size session.

Execution providers (``perception.providers``): tried in the order given, CPU always appended as
the fallback; one the onnxruntime build lacks, or that fails to start, is skipped with a logged
notice counted in :attr:`DinoBackbone.provider_notices`.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from onboard.perception.model_setup import resolve_model_path, verify_model_file

log = logging.getLogger("oasis.perception.backbone")

# perception.providers names -> onnxruntime's provider names
PROVIDER_NAMES = {
    "tensorrt": "TensorrtExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "openvino": "OpenVINOExecutionProvider",
    "dnnl": "DnnlExecutionProvider",
    "xnnpack": "XnnpackExecutionProvider",
    "acl": "ACLExecutionProvider",
    "cpu": "CPUExecutionProvider",
}
CPU_PROVIDER = PROVIDER_NAMES["cpu"]
MAX_FIXED_SESSIONS = 3  # sessions with a fixed input size (the configured one included)
DEFAULT_PATCH = 14  # ViT-S/14; the model's metadata (oasis.patch_size) decides
INPUT_HEIGHT_DIM, INPUT_WIDTH_DIM = "height", "width"  # symbolic input dimensions of the OASIS interface


@dataclass(frozen=True)
class PatchFeatures:
    """Backbone outputs for one image, on the ``grid = (rows, cols)`` patch grid.

    tokens, keys: [rows*cols, D] float32, row-major over the grid (CLS removed).
    cls: [D] final CLS token. norms: [rows*cols] pre-norm residual token norms (artefact detection).
    saliency: [rows, cols] in [0, 1] or None when the model has no saliency output.
    input_size / image_size: (width, height) in pixels of the network input and of the source image.
    """

    tokens: np.ndarray
    keys: np.ndarray | None
    cls: np.ndarray
    norms: np.ndarray | None
    saliency: np.ndarray | None
    grid: tuple[int, int]
    input_size: tuple[int, int]
    image_size: tuple[int, int]
    forward_s: float
    forward_cpu_s: float = 0.0  # process CPU seconds (all threads) of preprocessing + forward

    def features(self, kind: str) -> np.ndarray:
        """``tokens`` or ``keys`` (falls back to tokens when the model has no keys)."""
        if kind == "keys" and self.keys is not None:
            return self.keys
        return self.tokens


def select_providers(requested: Sequence[str], available: Sequence[str]) -> tuple[list[str], list[str]]:
    """(onnxruntime provider names to ask for, in order and CPU last; a notice for each requested
    provider that ``available`` lacks). Names are ``perception.providers`` names or onnxruntime's."""
    chosen: list[str] = []
    notices: list[str] = []
    for name in requested:
        ort_name = PROVIDER_NAMES.get(name.lower(), name)
        if ort_name not in PROVIDER_NAMES.values():
            raise ValueError(f"unknown execution provider {name!r}: expected one of {', '.join(PROVIDER_NAMES)}")
        if ort_name in chosen:
            continue
        if ort_name not in available:
            notices.append(
                f"execution provider {name} ({ort_name}) is not in this onnxruntime build "
                f"(available: {', '.join(available)}): skipped"
            )
            continue
        chosen.append(ort_name)
    if CPU_PROVIDER in chosen:
        chosen = chosen[: chosen.index(CPU_PROVIDER)]  # nothing after CPU is ever used
    return chosen + [CPU_PROVIDER], notices


def snap_to_patch(size: int, patch: int) -> int:
    """The nearest multiple of ``patch`` (at least one patch)."""
    return max(patch, int(round(size / patch)) * patch)


class DinoBackbone:
    """One onnxruntime session of an OASIS patch-token model (see ``models/README.md``)."""

    def __init__(
        self,
        model_path: str | os.PathLike,
        *,
        input_size: tuple[int, int] = (448, 336),
        threads: int = 2,
        spin: bool = False,
        providers: Sequence[str] = ("cpu",),
    ) -> None:
        import onnxruntime as ort

        path = Path(model_path)
        if not path.is_file():
            raise FileNotFoundError(f"perception model {path} not found: run 'oasis models setup' (or ./run.sh setup)")
        verify_model_file(path)  # sha256 against the manifest, before onnxruntime parses it
        self.path = path
        self.threads = int(threads)
        self.spin = bool(spin)
        self.requested_providers = tuple(providers)
        self._providers, self.provider_notices = select_providers(providers, ort.get_available_providers())
        self._sessions: dict[tuple[int, int] | None, Any] = {}
        w, h = input_size
        # the patch size is in the model's metadata: open at the size snapped to the usual 14 px, and again
        # below in the rare case the model's patch differs
        guess = (snap_to_patch(w, DEFAULT_PATCH), snap_to_patch(h, DEFAULT_PATCH))
        self.session = self._session(guess)
        meta = self.session.get_modelmeta().custom_metadata_map
        self.metadata = dict(meta)
        self.patch = int(meta.get("oasis.patch_size", DEFAULT_PATCH))
        self.dim = int(meta.get("oasis.embed_dim", 384))
        self.family = meta.get("oasis.family", "unknown")
        self.input_name = self.session.get_inputs()[0].name
        self.output_names = [o.name for o in self.session.get_outputs()]
        if "tokens" not in self.output_names:
            raise ValueError(f"{path} is not an OASIS patch-token model (outputs {self.output_names})")
        self.has_saliency = "saliency" in self.output_names
        self.input_size = (snap_to_patch(w, self.patch), snap_to_patch(h, self.patch))
        if self.input_size != (w, h):
            log.warning(
                "input size %dx%d rounded to %dx%d (multiples of the patch size %d)", w, h, *self.input_size, self.patch
            )
        if self.input_size != guess:
            self._sessions.clear()
            self.session = self._session(self.input_size)
        self.providers = list(self.session.get_providers())  # what onnxruntime actually runs on
        for name in self._providers:
            if name not in self.providers:
                self.provider_notices.append(
                    f"execution provider {name} failed to start for {path.name} "
                    f"(see onnxruntime's log): running on {self.providers[0]}"
                )
        for notice in self.provider_notices:
            log.warning("perception: %s", notice)

    @property
    def provider(self) -> str:
        """The execution provider the model runs on (the first active one)."""
        return self.providers[0]

    def _options(self, size: tuple[int, int] | None) -> Any:
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = self.threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # Busy-waiting worker threads steal the CPU from the rest of the onboard pipeline (measured: with
        # spinning on, an int8 forward took ~25 % more CPU time and more wall time on the shared 2 cores).
        so.add_session_config_entry("session.intra_op.allow_spinning", "1" if self.spin else "0")
        if size is not None:  # the OASIS interface's symbolic input dimensions (onnx_graph.image_input)
            so.add_free_dimension_override_by_name(INPUT_HEIGHT_DIM, int(size[1]))
            so.add_free_dimension_override_by_name(INPUT_WIDTH_DIM, int(size[0]))
        return so

    def _session(self, size: tuple[int, int]) -> Any:
        """The session for an input size (fixed-size while there are fewer than MAX_FIXED_SESSIONS)."""
        import onnxruntime as ort

        key: tuple[int, int] | None = size
        if size not in self._sessions:
            fixed = sum(k is not None for k in self._sessions)
            if fixed >= MAX_FIXED_SESSIONS:
                key = None
        if key not in self._sessions:
            self._sessions[key] = ort.InferenceSession(str(self.path), self._options(key), providers=self._providers)
        return self._sessions[key]

    @classmethod
    def from_config(cls, cfg: Any) -> DinoBackbone:
        """From a ``PerceptionConfig`` (model path relative to the project root)."""
        return cls(
            resolve_model_path(cfg.model),
            input_size=(cfg.input_width, cfg.input_height),
            threads=cfg.threads,
            providers=cfg.providers,
        )

    def preprocess(self, image_bgr: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray:
        """[1, 3, H, W] float32 RGB 0..255 at ``size`` (width, height), default the configured input."""
        if image_bgr.ndim == 2:
            image_bgr = cv2.cvtColor(image_bgr, cv2.COLOR_GRAY2BGR)
        w, h = size or self.input_size
        ih, iw = image_bgr.shape[:2]
        interp = cv2.INTER_AREA if (w < iw and h < ih) else cv2.INTER_LINEAR
        resized = cv2.resize(image_bgr, (w, h), interpolation=interp) if (iw, ih) != (w, h) else image_bgr
        rgb = cv2.cvtColor(resized, cv2.COLOR_BGR2RGB)
        return np.ascontiguousarray(rgb.transpose(2, 0, 1)[None], dtype=np.float32)

    def encode(self, image_bgr: np.ndarray, size: tuple[int, int] | None = None) -> PatchFeatures:
        """Run the model on one BGR image."""
        w, h = size or self.input_size
        w, h = snap_to_patch(w, self.patch), snap_to_patch(h, self.patch)
        c0 = time.process_time()
        x = self.preprocess(image_bgr, (w, h))
        session = self._session((w, h))
        t0 = time.perf_counter()
        outs = dict(zip(self.output_names, session.run(None, {self.input_name: x})))
        dt = time.perf_counter() - t0
        cpu = time.process_time() - c0
        rows, cols = h // self.patch, w // self.patch
        n = rows * cols
        tokens = outs["tokens"][0]
        if tokens.shape[0] != n + 1:
            raise RuntimeError(f"model returned {tokens.shape[0]} tokens for a {rows}x{cols} grid")
        keys = outs["keys"][0, 1:] if "keys" in outs else None
        norms = outs["token_norms"][0, 1:] if "token_norms" in outs else None
        sal = outs["saliency"][0, 0] if "saliency" in outs else None
        return PatchFeatures(
            tokens=tokens[1:],
            keys=keys,
            cls=tokens[0],
            norms=norms,
            saliency=sal,
            grid=(rows, cols),
            input_size=(w, h),
            image_size=(int(image_bgr.shape[1]), int(image_bgr.shape[0])),
            forward_s=dt,
            forward_cpu_s=cpu,
        )

"""XFeat (Potje et al., CVPR 2024) through onnxruntime: the mutual-nearest-neighbour export.

Model IO (read by name, checked at load): inputs ``image0``, ``image1`` float32 [1, 3, H, W] RGB in
[0, 1] at the export's fixed size (480 x 640 for the shared model); outputs ``kpts0``, ``kpts1``
float32 [1, K, 2] pixel (x, y), ``matches`` int64 [1, K] (index into kpts1 or -1), ``mscores0``
float32 [1, K]. The BEV and the window are scaled by one common factor (<= 1) into the fixed
canvas, padded with zeros; keypoints in the padding or off the valid pixels are dropped.
"""

from __future__ import annotations

import cv2
import numpy as np

from frontend.matchers import Matches, eroded, fit_into, on_valid, open_onnx_session, place
from fusion.core.config import MatcherConfig

_INPUTS = {"image0": "tensor(float)", "image1": "tensor(float)"}
_OUTPUTS = {"kpts0": "tensor(float)", "kpts1": "tensor(float)", "matches": "tensor(int64)",
            "mscores0": "tensor(float)"}


def _rgb01(image: np.ndarray) -> np.ndarray:
    rgb = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB) if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    return rgb.astype(np.float32) / 255.0


class XFeatMatcher:
    """``match(bev, window) -> Matches`` with XFeat keypoints and mutual-NN matches."""

    name = "xfeat"

    def __init__(self, cfg: MatcherConfig) -> None:
        self.cfg = cfg
        self.session = open_onnx_session(cfg.model_path, cfg.threads, _INPUTS, _OUTPUTS, "xfeat")
        shape = next(i.shape for i in self.session.get_inputs() if i.name == "image0")  # type: ignore[attr-defined]
        h, w = shape[2], shape[3]
        self.shape_hw = (int(h) if isinstance(h, int) else 480, int(w) if isinstance(w, int) else 640)

    def match(self, bev, window) -> Matches:  # noqa: ANN001
        """(N, 2) BEV px <-> (N, 2) window px; scores = the model's cosine similarity."""
        s = fit_into(self.shape_hw, [bev.image.shape[:2], window.image.shape[:2]])
        a = place(_rgb01(bev.image), s, self.shape_hw)
        b = place(_rgb01(window.image), s, self.shape_hw)
        feed = {"image0": a.transpose(2, 0, 1)[None].copy(), "image1": b.transpose(2, 0, 1)[None].copy()}
        k0, k1, m, sc = self.session.run(["kpts0", "kpts1", "matches", "mscores0"], feed)  # type: ignore[attr-defined]
        k0, k1, m, sc = k0[0], k1[0], m[0].astype(np.int64), sc[0]
        sel = np.flatnonzero((m >= 0) & (m < len(k1)))
        if len(sel) == 0:
            return Matches.empty(len(k0), len(k1))
        xb = k0[sel] / s
        xw = k1[m[sel]] / s
        ok = on_valid(xb, eroded(bev.valid, 3)) & on_valid(xw, eroded(window.valid, 3))
        return Matches(xb[ok], xw[ok], sc[sel][ok], len(k0), len(k1))

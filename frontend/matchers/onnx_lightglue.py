"""SuperPoint + LightGlue through onnxruntime: the LightGlue-ONNX v2 end-to-end pipeline interface.

Model IO (read by name, checked at load): input ``images`` float32 [B, 1, H, W], grey in [0, 1]
(0.299 R + 0.587 G + 0.114 B), B even (pairs 0/1, 2/3, ...); outputs ``keypoints`` int64 [B, N, 2]
(x, y pixels), ``matches`` int64 [M, 3] = (pair index, index into image 0's keypoints, index into
image 1's), ``mscores`` float32 [M]. The BEV and the window are padded (scaled down only if a fixed
export size requires it) to one common size, a multiple of 8. No weights ship with skyfix: the
model path comes from ``cfg.model_path``.
"""

from __future__ import annotations

import numpy as np

from frontend.matchers import Matches, eroded, fit_into, on_valid, open_onnx_session, place
from fusion.core.config import MatcherConfig

_INPUTS = {"images": "tensor(float)"}
_OUTPUTS = {"keypoints": "tensor(int64)", "matches": "tensor(int64)", "mscores": "tensor(float)"}


def gray01(image: np.ndarray) -> np.ndarray:
    """HxW[x3] uint8 BGR -> HxW float32 grey in [0, 1] with the v2 pipeline's weights."""
    if image.ndim == 2:
        return image.astype(np.float32) / 255.0
    b, g, r = (image[..., k].astype(np.float32) for k in range(3))
    return ((0.299 * r + 0.587 * g + 0.114 * b) / 255.0).astype(np.float32)


class LightGlueMatcher:
    """``match(bev, window) -> Matches`` with the v2 pipeline (pair 0 = BEV, image 1 = window)."""

    name = "superpoint-lightglue"

    def __init__(self, cfg: MatcherConfig) -> None:
        self.cfg = cfg
        self.session = open_onnx_session(cfg.model_path, cfg.threads, _INPUTS, _OUTPUTS, "superpoint-lightglue")
        shape = next(i.shape for i in self.session.get_inputs() if i.name == "images")  # type: ignore[attr-defined]
        self.fixed_hw = (shape[2], shape[3]) if isinstance(shape[2], int) and isinstance(shape[3], int) else None

    def batch(self, bev_image: np.ndarray, window_image: np.ndarray) -> tuple[np.ndarray, float]:
        """The [2, 1, H, W] float32 input and the scale applied to both images."""
        sizes = [bev_image.shape[:2], window_image.shape[:2]]
        if self.fixed_hw is not None:
            shape = (int(self.fixed_hw[0]), int(self.fixed_hw[1]))
            s = fit_into(shape, sizes)
        else:
            s = 1.0
            shape = (int(np.ceil(max(h for h, _ in sizes) / 8) * 8), int(np.ceil(max(w for _, w in sizes) / 8) * 8))
        imgs = np.stack([place(gray01(bev_image), s, shape), place(gray01(window_image), s, shape)])
        return imgs[:, None].astype(np.float32), s

    def match(self, bev, window) -> Matches:  # noqa: ANN001
        """(N, 2) BEV px <-> (N, 2) window px; scores = ``mscores``."""
        imgs, s = self.batch(bev.image, window.image)
        kps, matches, mscores = self.session.run(["keypoints", "matches", "mscores"], {"images": imgs})  # type: ignore[attr-defined]
        kps = np.asarray(kps, dtype=np.int64)
        matches = np.asarray(matches, dtype=np.int64).reshape(-1, 3)
        mscores = np.asarray(mscores, dtype=np.float32).reshape(-1)
        n0, n1 = kps.shape[1], kps.shape[1]
        sel = (matches[:, 0] == 0) & (matches[:, 1] >= 0) & (matches[:, 1] < n0) & (matches[:, 2] >= 0) & \
              (matches[:, 2] < n1)
        m = matches[sel]
        if len(m) == 0:
            return Matches.empty(n0, n1)
        xb = kps[0][m[:, 1]].astype(np.float32) / s
        xw = kps[1][m[:, 2]].astype(np.float32) / s
        ok = on_valid(xb, eroded(bev.valid, 3)) & on_valid(xw, eroded(window.valid, 3))
        return Matches(xb[ok], xw[ok], mscores[sel][ok], n0, n1)



"""The ONNX matcher adapters: XFeat on its real weights (shared data), and the LightGlue-ONNX v2 interface
on a tiny generated model (Laplacian detector + TopK, random conv descriptors, mutual-NN matcher)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from frontend.aerial import AerialWindow
from frontend.ipm import Bev
from frontend.matchers import Matches, make_matcher
from frontend.registration import Registrar
from fusion.core.config import MatcherConfig, RegistrationConfig
from fusion.core.errors import InputError
from fusion.core.raster import RasterGeoref

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

N_KP = 256


def tiny_pipeline(path: Path, *, threshold: float = 0.7, n_kp: int = N_KP, seed: int = 0,
                  out_names: tuple[str, str, str] = ("keypoints", "matches", "mscores")) -> Path:
    """An ONNX graph with the v2 end-to-end IO: images [2,1,H,W] -> keypoints int64 [2,N,2],
    matches int64 [M,3], mscores [M]."""
    from onnx import TensorProto as TP
    from onnx import helper as oh
    from onnx import numpy_helper as nh

    rng = np.random.default_rng(seed)
    lap = np.array([[0, 1, 0], [1, -4, 1], [0, 1, 0]], np.float32).reshape(1, 1, 3, 3)
    desc_w = rng.standard_normal((32, 1, 9, 9)).astype(np.float32)
    inits = [nh.from_array(lap, "lap"), nh.from_array(desc_w, "desc_w"),
             nh.from_array(np.array([n_kp], np.int64), "k"),
             nh.from_array(np.array([0, -1], np.int64), "shape_bf"),
             nh.from_array(np.array([0, 32, -1], np.int64), "shape_bdf"),
             nh.from_array(np.array([0], np.int64), "i0"), nh.from_array(np.array([1], np.int64), "i1"),
             nh.from_array(np.array(3, np.int64), "i3"),
             nh.from_array(np.array(0.0, np.float32), "zero"), nh.from_array(np.array(threshold, np.float32), "thr"),
             nh.from_array(np.array(0, np.int64), "s0"), nh.from_array(np.array(1, np.int64), "s1"),
             nh.from_array(np.array(n_kp, np.int64), "nk"), nh.from_array(np.array([-1], np.int64), "ax_last"),
             nh.from_array(np.array([1], np.int64), "ax1")]
    kp_name, m_name, s_name = out_names
    nodes = [
        # detector: |Laplacian| with 5x5 non-maximum suppression, top-k over the flattened map
        oh.make_node("Conv", ["images", "lap"], ["lapc"], pads=[1, 1, 1, 1]),
        oh.make_node("Abs", ["lapc"], ["score"]),
        oh.make_node("MaxPool", ["score"], ["pooled"], kernel_shape=[5, 5], pads=[2, 2, 2, 2], strides=[1, 1]),
        oh.make_node("Equal", ["score", "pooled"], ["ismax"]),
        oh.make_node("Where", ["ismax", "score", "zero"], ["nms"]),
        oh.make_node("Reshape", ["nms", "shape_bf"], ["flat"]),
        oh.make_node("TopK", ["flat", "k"], ["topv", "topi"], axis=1),
        oh.make_node("Shape", ["images"], ["ishape"]),
        oh.make_node("Gather", ["ishape", "i3"], ["W"], axis=0),
        oh.make_node("Mod", ["topi", "W"], ["kx"]),
        oh.make_node("Div", ["topi", "W"], ["ky"]),
        oh.make_node("Unsqueeze", ["kx", "ax_last"], ["kx1"]),
        oh.make_node("Unsqueeze", ["ky", "ax_last"], ["ky1"]),
        oh.make_node("Concat", ["kx1", "ky1"], [kp_name], axis=-1),
        # descriptors: random 9x9 convolution, sampled at the keypoints, L2-normalised
        oh.make_node("Conv", ["images", "desc_w"], ["dmap"], pads=[4, 4, 4, 4]),
        oh.make_node("Reshape", ["dmap", "shape_bdf"], ["dflat"]),
        oh.make_node("Transpose", ["dflat"], ["dT"], perm=[0, 2, 1]),
        oh.make_node("Unsqueeze", ["topi", "ax_last"], ["gi"]),
        oh.make_node("GatherND", ["dT", "gi"], ["draw"], batch_dims=1),
        oh.make_node("LpNormalization", ["draw"], ["desc"], axis=-1, p=2),
        # mutual nearest neighbour between image 0 and image 1
        oh.make_node("Gather", ["desc", "s0"], ["d0"], axis=0),
        oh.make_node("Gather", ["desc", "s1"], ["d1"], axis=0),
        oh.make_node("Transpose", ["d1"], ["d1T"], perm=[1, 0]),
        oh.make_node("MatMul", ["d0", "d1T"], ["sim"]),
        oh.make_node("ArgMax", ["sim"], ["a01"], axis=1, keepdims=0),
        oh.make_node("ArgMax", ["sim"], ["a10"], axis=0, keepdims=0),
        oh.make_node("Gather", ["a10", "a01"], ["back"], axis=0),
        oh.make_node("Range", ["s0", "nk", "s1"], ["ar"]),
        oh.make_node("Equal", ["back", "ar"], ["mutual"]),
        oh.make_node("ReduceMax", ["sim", "ax1"], ["smax"], keepdims=0),
        oh.make_node("Greater", ["smax", "thr"], ["strong"]),
        oh.make_node("And", ["mutual", "strong"], ["keep"]),
        oh.make_node("NonZero", ["keep"], ["nz"]),
        oh.make_node("Squeeze", ["nz", "i0"], ["idx0"]),
        oh.make_node("Gather", ["a01", "idx0"], ["idx1"], axis=0),
        oh.make_node("Mul", ["idx0", "s0"], ["pairi"]),
        oh.make_node("Unsqueeze", ["pairi", "ax_last"], ["c0"]),
        oh.make_node("Unsqueeze", ["idx0", "ax_last"], ["c1"]),
        oh.make_node("Unsqueeze", ["idx1", "ax_last"], ["c2"]),
        oh.make_node("Concat", ["c0", "c1", "c2"], [m_name], axis=1),
        oh.make_node("Gather", ["smax", "idx0"], [s_name], axis=0),
    ]
    g = oh.make_graph(nodes, "tiny_pipeline",
                      [oh.make_tensor_value_info("images", TP.FLOAT, [2, 1, "height", "width"])],
                      [oh.make_tensor_value_info(kp_name, TP.INT64, [2, n_kp, 2]),
                       oh.make_tensor_value_info(m_name, TP.INT64, ["num_matches", 3]),
                       oh.make_tensor_value_info(s_name, TP.FLOAT, ["num_matches"])], inits)
    m = oh.make_model(g, opset_imports=[oh.make_opsetid("", 18)])
    m.ir_version = 9
    onnx.checker.check_model(m, full_check=True)
    onnx.save(m, str(path))
    return path


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_pipeline(tmp_path_factory.mktemp("onnx") / "tiny_lightglue.onnx")


def _texture(h: int, w: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 2.0)
    img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX)
    return img.astype(np.uint8)


def shifted_pair(shift_uv: tuple[int, int], seed: int = 3, size: int = 160) -> tuple[Bev, AerialWindow]:
    """A window of random texture and a BEV that is its crop at a known offset (a pure shift)."""
    win_img = _texture(size + 80, size + 80, seed)
    du, dv = shift_uv
    bev_img = win_img[dv:dv + size, du:du + size].copy()
    bev = Bev(cv2.cvtColor(bev_img, cv2.COLOR_GRAY2BGR), np.ones(bev_img.shape, bool), 0.1, (size / 2, size + 20.0))
    georef = RasterGeoref.centred(500.0, 200.0, 0.1, win_img.shape[1], win_img.shape[0])
    window = AerialWindow(cv2.cvtColor(win_img, cv2.COLOR_GRAY2BGR), win_img.astype(np.float32),
                          np.zeros(win_img.shape + (2,), np.float32), np.ones(win_img.shape, bool), georef, np.pi / 2,
                          (0.0, 0.0), np.eye(2, 3))
    return bev, window


def test_lightglue_adapter_batches_pairs_as_v2_expects(tiny_model: Path) -> None:
    m = make_matcher(MatcherConfig(name="superpoint-lightglue", model_path=tiny_model))
    bev, win = shifted_pair((17, 9))
    imgs, s = m.batch(bev.image, win.image)
    assert imgs.dtype == np.float32 and imgs.shape[:2] == (2, 1)
    assert imgs.shape[2] % 8 == 0 and imgs.shape[3] % 8 == 0 and s == 1.0
    b, g, r = (bev.image[5, 7, k] for k in range(3))
    assert imgs[0, 0, 5, 7] == pytest.approx((0.299 * r + 0.587 * g + 0.114 * b) / 255.0, abs=1e-6)
    assert imgs[1, 0, 10, 11] == pytest.approx(win.image[10, 11, 0] / 255.0, abs=1e-6)
    assert np.all(imgs[0, 0, bev.image.shape[0]:, :] == 0)  # padding


def test_lightglue_matches_recover_a_shift(tiny_model: Path) -> None:
    m = make_matcher(MatcherConfig(name="superpoint-lightglue", model_path=tiny_model))
    bev, win = shifted_pair((17, 9))
    res = m.match(bev, win)
    assert isinstance(res, Matches) and len(res) >= 8
    assert res.xy_bev_px.dtype == np.float32 and res.xy_window_px.dtype == np.float32
    d = res.xy_window_px - res.xy_bev_px
    assert np.mean(np.all(np.abs(d - [17, 9]) < 0.5, axis=1)) > 0.5
    reg = Registrar(RegistrationConfig(min_inliers=6)).register(res, bev, win, np.array([500.0, 200.0]),
                                                                np.eye(2) * 100)
    assert reg.ok, reg.detail
    A = reg.A_window_from_bev
    assert np.allclose(A[:2, 2], [17, 9], atol=0.05) and np.allclose(A[:2, :2], np.eye(2), atol=1e-3)


def test_lightglue_no_matches_gives_empty_and_few_matches(tmp_path: Path) -> None:
    path = tiny_pipeline(tmp_path / "never.onnx", threshold=2.0)  # cosine similarity never exceeds 2
    m = make_matcher(MatcherConfig(name="superpoint-lightglue", model_path=path))
    bev, win = shifted_pair((5, 5))
    res = m.match(bev, win)
    assert len(res) == 0 and res.xy_bev_px.shape == (0, 2) and res.n_keypoints_bev == N_KP
    reg = Registrar(RegistrationConfig()).register(res, bev, win, np.zeros(2), np.eye(2))
    assert reg.status == "few-matches"


def test_lightglue_bad_models_fail_naming_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "corrupt.onnx"
    bad.write_bytes(b"not a protobuf at all")
    with pytest.raises(InputError, match="corrupt.onnx"):
        make_matcher(MatcherConfig(name="superpoint-lightglue", model_path=bad))
    renamed = tiny_pipeline(tmp_path / "renamed.onnx", out_names=("kpts", "matches", "mscores"))
    with pytest.raises(InputError, match="keypoints"):
        make_matcher(MatcherConfig(name="superpoint-lightglue", model_path=renamed))
    with pytest.raises(InputError, match="missing.onnx"):
        make_matcher(MatcherConfig(name="superpoint-lightglue", model_path=tmp_path / "missing.onnx"))


XFEAT = Path(__file__).resolve().parents[3] / "shared" / "data" / "xfeat_onnx" / "xfeat_mnn_480x640.onnx"


@pytest.mark.skipif(not XFEAT.exists(), reason="real XFeat export not present")
def test_xfeat_real_weights_recover_a_shift() -> None:
    m = make_matcher(MatcherConfig(name="xfeat", model_path=XFEAT))
    bev, win = shifted_pair((23, 11), seed=5, size=200)
    res = m.match(bev, win)
    assert len(res) >= 20
    reg = Registrar(RegistrationConfig()).register(res, bev, win, np.array([500.0, 200.0]), np.eye(2) * 100)
    assert reg.ok, reg.detail
    assert np.allclose(reg.A_window_from_bev[:2, 2], [23, 11], atol=0.3)


@pytest.mark.skipif(not XFEAT.exists(), reason="real XFeat export not present")
def test_xfeat_wrong_model_is_refused(tiny_model: Path) -> None:
    with pytest.raises(InputError, match="image0"):
        make_matcher(MatcherConfig(name="xfeat", model_path=tiny_model))

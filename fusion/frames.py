"""The steps on one frame that the pipeline's passes share (fusion.pipeline, fusion.passes): reading a
frame (an unreadable file becomes a status and a note, not a crash), reading rows ahead in threads, and
one frame's visual fix around its prior.

``WARNED`` collects the notes per sequence folder (``warn_once``) until the run's summary takes them.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterator
from collections.abc import Sequence as Sequence_
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

from fusion.core.errors import InputError
from fusion.core.types import AbsoluteFix, Estimate
from fusion.io.run import FrameStatus
from fusion.io.sequence import Sequence


def read_frame(seq: Sequence, i: int, warn: bool = True) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """Image and LiDAR scan of row ``i``; an unreadable file becomes a status, not a crash (and a note,
    unless ``warn`` is false: a resumed run that warned already)."""
    img = scan = None
    status = "ok"
    try:
        img = seq.read_image(i)
    except InputError as e:
        status = "bad-image"
        if warn:
            warn_once(seq, f"frame {int(seq.frames.frame[i])}: {e}")
    if seq.frames.lidar is not None:
        try:
            scan = seq.read_lidar(i)
        except InputError as e:
            if warn:
                warn_once(seq, f"frame {int(seq.frames.frame[i])}: {e}")
    return img, scan, status


#: notes per sequence folder (str(seq.root)), taken by the run's summary
WARNED: dict[str, list[str]] = {}


def prefetched(fn: Callable[[int], Any], n: int, ahead: int = 2, workers: int = 1,
               then: Sequence_[Callable[[Any], Any]] = ()) -> Iterator[Any]:
    """``fn(0)``, ..., ``fn(n - 1)`` in order, computed by ``workers`` background threads up to
    ``ahead`` rows before each is asked for; with ``then`` (stages g1, g2, ...), ``g2(g1(fn(i)))``
    instead, each stage in a thread of its own that takes the rows in order (a stage may keep state
    from row to row). For the offline passes only: pass 1 decodes and finds line segments, tracks the
    horizon and finds the ground features, each a row ahead of the next, while the main thread fuses
    the previous row; pass 3 localizes independent rows side by side. An exception in any stage is
    raised where its row is asked for. (The online loop does not read ahead: a frame's latency there
    includes its own decode and line detection.)"""
    from concurrent.futures import Future, ThreadPoolExecutor

    with ExitStack() as stack:
        ex = stack.enter_context(ThreadPoolExecutor(max_workers=workers, thread_name_prefix="skyfix"))
        # one worker per stage, rows submitted in order: each stage sees the rows in order
        stage_ex = [stack.enter_context(ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"skyfix-stage{k}"))
                    for k in range(len(then))]
        pending: deque[Future[Any]] = deque()
        nxt = 0
        for i in range(n):
            while nxt < n and nxt <= i + ahead:
                fut = ex.submit(fn, nxt)
                for g, sx in zip(then, stage_ex, strict=True):
                    fut = sx.submit(lambda f=fut, g=g: g(f.result()))
                pending.append(fut)
                nxt += 1
            yield pending.popleft().result()


def warn_once(seq: Sequence, msg: str) -> None:
    WARNED.setdefault(str(seq.root), []).append(msg)


def localize_one(seq: Sequence, fe: Any, i: int, att: Any, prior: Estimate | None,
                 debug_dir: Path | None, image: np.ndarray | None = None, localizer: Any = None
                 ) -> tuple[FrameStatus, AbsoluteFix | None]:
    """The visual fix of row ``i`` around ``prior`` (position, covariance and heading from the
    fused or predicted estimate), or the reason there is none; and the fix a far-from-prior
    registration would have given (else None). ``image``: already decoded, if so; ``localizer``: the
    FrameLocalizer to use (default ``fe.localizer``)."""
    f, t = int(seq.frames.frame[i]), float(seq.frames.t[i])
    if att.status != "ok":
        return FrameStatus(f, t, str(att.status)), None
    if prior is None:
        return FrameStatus(f, t, "no-prior"), None
    img, st = image, "ok"
    if img is None:
        img, _, st = read_frame(seq, i)
    if img is None:
        return FrameStatus(f, t, st), None
    cov = np.asarray(prior.cov)
    res = (localizer or fe.localizer).localize(f, t, img, prior.xy, cov[:2, :2], float(prior.yaw),
                                               float(math.sqrt(max(cov[2, 2], 1e-8))), attitude=att)
    if debug_dir is not None and res.debug:
        write_debug(debug_dir, f, res.debug)
    if res.status == "ok" and res.fix is not None:
        return FrameStatus(f, t, "ok", res.fix, res.aerial_cover), None
    return FrameStatus(f, t, str(res.status), None, res.aerial_cover), res.candidate


def write_debug(debug_dir: Path, frame: int, images: dict[str, np.ndarray]) -> None:
    import cv2

    from fusion.io.csvtable import atomic_write_bytes

    for name, img in images.items():
        ok, buf = cv2.imencode(".png", img)
        if ok:
            atomic_write_bytes(debug_dir / f"{frame:06d}_{name}.png", buf.tobytes())

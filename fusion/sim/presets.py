"""Named simulator presets. ``simulate(out, preset, seed, **overrides)`` replaces any field by name."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace


@dataclass(frozen=True)
class SimPreset:
    """Everything that shapes a simulated sequence.

    Frames: ``n_frames`` (a (lo, hi) range drawn per seed), ``frame_rate_hz``, ``frame_jitter_s``
    (timestamp jitter), ``drop_prob`` (dropped frames leave gaps in the ids), ``t0_s`` (the epoch of
    the first frame, Unix seconds). Camera: ``width``/``height`` px, ``hfov_deg``, ``distortion``
    (OpenCV k1 k2 p1 p2 k3), ``platform`` ('helmet': 2.0 m, pitch 8-15 deg drifting, roll jitter with
    frames beyond 4 deg, head yaw jitter; 'car': 1.65 m, a steady pitch drawn from ``mount_pitch_deg``,
    roll within 1 deg),
    ``known_mount`` (write pitch_deg/roll_deg to sequence.yaml), ``height_error`` (sequence.yaml's
    camera height is the nominal one times 1 + this: a mount measured wrongly; the truth is unchanged),
    ``height_error_max`` (and off by a further uniform draw within +-this per seed). Image: ``lens_blur_px``,
    ``far_blur_px_per_m`` and ``noise_sigma`` ((lo, hi) drawn per seed; see :class:`fusion.sim.render.Effects`),
    ``far_blur_from_m``, ``far_blur_max_px``, ``frame_jpeg`` ((lo, hi) JPEG quality of the frames, per seed). Motion: ``speed_mps`` cruise,
    ``stop_prob`` at stop lines. GPS: ``gps_rate_hz``, ``gps_bias_rms_m`` (lo, hi) drawn per seed,
    ``gps_bias_tau_s``, ``gps_white_m``, ``multipath_per_min``, ``multipath_m`` (lo, hi) burst size.
    World: ``route_style`` ('random' or 'serpentine'), ``road_width_m`` (lo, hi), ``urban_share``,
    ``featureless_prob``, ``lane_frac`` (drive offset from the centre line, as a fraction of the
    half width). Output: ``aerial_gsd_m``, ``aerial_margin_m`` (the orthophoto covers the frames' positions plus
    this margin: room for GPS errors, the prior's search window and the BEV's reach),
    ``ground_gsd_m`` (finest ground texture), ``aerial_jpeg``
    (quality of the JPEG-like compression of the aerial), ``image_format`` ('jpg' or 'png'),
    ``write_images`` (False: frames.csv names images that are not written: for back-end scaling
    only), ``lidar`` (write lidar/*.bin), ``lidar_beams``, ``lidar_azimuth_steps``.
    """

    name: str
    n_frames: tuple[int, int] = (60, 60)
    frame_rate_hz: float = 2.0
    frame_jitter_s: float = 0.002
    drop_prob: float = 0.0
    t0_s: float = 1_717_400_000.0
    width: int = 640
    height: int = 360
    hfov_deg: float = 90.0
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    platform: str = "helmet"
    mount_pitch_deg: tuple[float, float] = (5.0, 7.0)
    known_mount: bool = False
    height_error: float = 0.0
    height_error_max: float = 0.0
    lens_blur_px: tuple[float, float] = (0.0, 0.0)
    far_blur_px_per_m: tuple[float, float] = (0.0, 0.0)
    far_blur_from_m: float = 8.0
    far_blur_max_px: float = 3.0
    noise_sigma: tuple[float, float] = (2.5, 2.5)
    frame_jpeg: tuple[int, int] = (92, 92)
    speed_mps: float = 4.5
    stop_prob: float = 0.5
    gps_rate_hz: float = 1.0
    gps_bias_rms_m: tuple[float, float] = (3.0, 4.5)
    gps_bias_tau_s: float = 90.0
    gps_white_m: float = 0.4
    multipath_per_min: float = 1.0
    multipath_m: tuple[float, float] = (5.0, 9.0)
    route_style: str = "random"
    road_width_m: tuple[float, float] = (7.5, 10.0)
    urban_share: float = 0.65
    featureless_prob: float = 0.5
    lane_frac: float = 0.55
    sidewalk_m: tuple[float, float] = (2.0, 3.5)
    building_setback_m: tuple[float, float] = (0.5, 4.0)
    flush_facades: bool = False
    tree_share: float = 0.4
    aerial_gsd_m: float = 0.05
    aerial_margin_m: float = 75.0
    ground_gsd_m: float = 0.025
    aerial_jpeg: int = 70
    image_format: str = "jpg"
    write_images: bool = True
    lidar: bool = False
    lidar_beams: int = 32
    lidar_azimuth_steps: int = 1800
    crs: str = "EPSG:32632"
    #: one line for ``skyfix simulate --help``
    about: str = ""

    @property
    def route_length_m(self) -> float:
        """Enough road for the longest draw of ``n_frames`` at the cruise speed, with margin."""
        duration = self.n_frames[1] / self.frame_rate_hz
        return max(150.0, duration * self.speed_mps * 1.15 + 40.0)

    def with_overrides(self, **overrides: object) -> SimPreset:
        names = {f.name for f in fields(self)}
        bad = sorted(set(overrides) - names)
        if bad:
            from fusion.core.errors import ConfigError

            raise ConfigError(f"simulate: unknown preset field(s) {', '.join(bad)}; known: {', '.join(sorted(names))}")
        ov = dict(overrides)
        if "n_frames" in ov and isinstance(ov["n_frames"], int):
            ov["n_frames"] = (ov["n_frames"], ov["n_frames"])
        return replace(self, **ov)  # type: ignore[arg-type]


PRESETS: dict[str, SimPreset] = {
    # small and quick: a helmet camera on a bike, ~60 frames at 2 Hz, 640x360
    "demo": SimPreset("demo", n_frames=(60, 60), frame_rate_hz=2.0, width=640, height=360, speed_mps=4.5,
                      gps_bias_rms_m=(3.0, 4.0),
                      about="a helmet camera on a bike, 60 frames at 2 Hz, 640x360 (quick)"),
    # like the report's sets: 1.6 Hz, 50-220 frames, 960x540 at 90 deg hfov, helmet at 2 m
    "set-like": SimPreset("set-like", n_frames=(50, 220), frame_rate_hz=1.6, width=960, height=540,
                          hfov_deg=90.0, distortion=(-0.02, 0.004, 0.0, 0.0, 0.0), speed_mps=4.5,
                          drop_prob=0.02, gps_bias_rms_m=(3.4, 5.2),
                          about="the report's helmet sets: 1.6 Hz, 50-220 frames, 960x540"),
    # a car camera at 10 Hz
    "dense": SimPreset("dense", n_frames=(300, 300), frame_rate_hz=10.0, width=640, height=360, hfov_deg=80.0,
                       platform="car", known_mount=False, speed_mps=8.0, lane_frac=0.5,
                       gps_bias_rms_m=(2.5, 4.0),
                       about="a car camera at 10 Hz, 300 frames, 640x360"),
    # a car (1.65 m, nearly level) at 10 m/s logging 1.6 frames a second in a street canyon: facades
    # 1-2 m behind the kerb on both sides, trees over the road, a GNSS 5-8 m off with frequent multipath
    "car-canyon": SimPreset("car-canyon", n_frames=(80, 110), frame_rate_hz=1.6, width=960, height=540,
                            hfov_deg=90.0, distortion=(-0.02, 0.004, 0.0, 0.0, 0.0), platform="car", speed_mps=10.0,
                            stop_prob=0.3, drop_prob=0.02, lane_frac=0.5, road_width_m=(6.5, 9.0),
                            urban_share=1.0, sidewalk_m=(1.5, 2.5), building_setback_m=(0.0, 0.5), flush_facades=True,
                            tree_share=0.6,
                            gps_bias_rms_m=(5.0, 8.0), multipath_per_min=2.0, aerial_gsd_m=0.1,
                            about="a car at 10 m/s, 1.6 Hz, street canyons, GNSS 5-8 m off with multipath"),
    # the same car and camera in open suburban streets: few buildings, a GNSS 2-3.5 m off
    "car-open": SimPreset("car-open", n_frames=(80, 110), frame_rate_hz=1.6, width=960, height=540, hfov_deg=90.0,
                          distortion=(-0.02, 0.004, 0.0, 0.0, 0.0), platform="car", speed_mps=10.0, stop_prob=0.3,
                          drop_prob=0.02, lane_frac=0.5, urban_share=0.15, tree_share=0.3,
                          gps_bias_rms_m=(2.0, 3.5), multipath_per_min=0.5, aerial_gsd_m=0.1,
                          about="the same car in open suburban streets, GNSS 2-3.5 m off"),
    # a KITTI-like rig: 1242x375 (fx about 721 px: 81.5 deg), 1.65 m up, 10 Hz, mixed streets
    "car-10hz": SimPreset("car-10hz", n_frames=(250, 320), frame_rate_hz=10.0, width=1242, height=375,
                          hfov_deg=81.5, platform="car", speed_mps=9.0, stop_prob=0.3, drop_prob=0.01, lane_frac=0.5,
                          urban_share=0.5, gps_bias_rms_m=(2.5, 5.0), aerial_gsd_m=0.1,
                          about="a KITTI-sized rig (1242x375, 81.5 deg) at 10 Hz in mixed streets"),
    # scaling: 3000 frames (25 min at 2 Hz, ~6 km) on a serpentine route; small 320x180 images, a 5 cm
    # finest ground texture and a 0.2 m aerial keep it tractable. write_images=False skips the images
    # (frames.csv still names them) for back-end-only scaling runs.
    "long": SimPreset("long", n_frames=(3000, 3000), frame_rate_hz=2.0, width=320, height=180, hfov_deg=90.0,
                      speed_mps=5.0, route_style="serpentine", aerial_gsd_m=0.2, ground_gsd_m=0.05,
                      gps_bias_rms_m=(2.5, 4.5),
                      about="3000 frames on a serpentine route, small images (scaling)"),
    # a car with a 32-beam LiDAR at 10 Hz (scans in lidar/, KITTI .bin)
    "lidar": SimPreset("lidar", n_frames=(180, 180), stop_prob=0.3, frame_rate_hz=10.0, width=640, height=360, hfov_deg=80.0,
                       platform="car", speed_mps=6.0, lidar=True, lane_frac=0.5, gps_bias_rms_m=(2.5, 4.0),
                       about="a car with a 32-beam LiDAR at 10 Hz (KITTI .bin scans)"),
}
# the car regimes under the names a navigation engineer looks for
PRESETS["car-urban"] = replace(PRESETS["car-canyon"], name="car-urban",
                               about="car-canyon: a car at 1.6 Hz in street canyons, GNSS 5-8 m off")
PRESETS["car-suburban"] = replace(PRESETS["car-open"], name="car-suburban",
                                  about="car-open: a car at 1.6 Hz in open suburban streets")
# KITTI's rig: 1242x375 at about 81 deg, 1.65 m up and within a degree or so of level, 10 Hz
PRESETS["kitti-like"] = replace(PRESETS["car-10hz"], name="kitti-like", mount_pitch_deg=(0.5, 1.5),
                                about="KITTI: 1242x375, 81.5 deg, 1.65 m up, about 1 deg from level, 10 Hz")


def unkind(pr: SimPreset, name: str | None = None) -> SimPreset:
    """``pr`` as a real camera films it: lens blur of 0.5-1 px that grows by 0.04-0.12 px per metre
    of depth beyond 8 m (to at most 2.5 px more), sensor noise of 2.5-5 DN, frames saved as JPEG at
    quality 75-90, and the camera height in sequence.yaml off the truth by up to 10 %. (The aerial
    is another day's already: other sun and shadows, other parked cars, tree crowns over the road.)"""
    return replace(pr, name=name or pr.name, lens_blur_px=(0.5, 1.0), far_blur_px_per_m=(0.04, 0.12),
                   far_blur_from_m=8.0, far_blur_max_px=2.5, noise_sigma=(2.5, 5.0), frame_jpeg=(75, 90),
                   height_error_max=0.1)


#: the regimes skyfix is judged on, as a real camera films them; each as the sharp world with the exact
#: height too, ``<name>-sharp``, for regression (car-canyon, car-open and car-10hz stay sharp as well)
REGIMES = ("set-like", "car-urban", "car-suburban", "kitti-like")
for _n in REGIMES:
    PRESETS[f"{_n}-sharp"] = replace(PRESETS[_n], name=f"{_n}-sharp", about=PRESETS[_n].about + " (sharp, exact height)")
    PRESETS[_n] = replace(unkind(PRESETS[_n]), about=PRESETS[_n].about + "; blur, noise, JPEG, height off")


def get_preset(name: str) -> SimPreset:
    if name not in PRESETS:
        from fusion.core.errors import ConfigError

        raise ConfigError(f"unknown simulator preset {name!r}; available: {', '.join(PRESETS)}")
    return PRESETS[name]

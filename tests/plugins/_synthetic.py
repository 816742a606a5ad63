"""A small synthetic disk renderer for detector/tracker tests (known centres and radii).

Red channel: bright anti-aliased disks with a darker rim on a dark background, uneven
light, Gaussian blur and noise; green channel: smooth random texture; each channel
leaks into the other. Positions come from random sequential addition (touching
allowed) inside an annulus or a box.
"""

from __future__ import annotations

import cv2
import numpy as np
import yaml

from granlab.core.experiment import Experiment


def pack_annulus(rng, centre, r_in, r_out, radii_choices, n_target, gap=0.3,
                 tries=40000):
    """Random sequential addition of disks between two circles (px)."""
    xs, ys, rs = [], [], []
    for _ in range(tries):
        if len(xs) >= n_target:
            break
        rad = float(rng.choice(radii_choices))
        rho = np.sqrt(rng.uniform((r_in + rad) ** 2, (r_out - rad) ** 2))
        th = rng.uniform(-np.pi, np.pi)
        x, y = centre[0] + rho * np.cos(th), centre[1] + rho * np.sin(th)
        if xs:
            d = np.hypot(np.asarray(xs) - x, np.asarray(ys) - y) - np.asarray(rs) - rad
            if d.min() < gap:
                continue
        xs.append(x)
        ys.append(y)
        rs.append(rad)
    return np.array(xs), np.array(ys), np.array(rs)


def pack_box(rng, x0, y0, x1, y1, radii_choices, n_target, gap=0.3, tries=40000):
    xs, ys, rs = [], [], []
    for _ in range(tries):
        if len(xs) >= n_target:
            break
        rad = float(rng.choice(radii_choices))
        x, y = rng.uniform(x0 + rad, x1 - rad), rng.uniform(y0 + rad, y1 - rad)
        if xs:
            d = np.hypot(np.asarray(xs) - x, np.asarray(ys) - y) - np.asarray(rs) - rad
            if d.min() < gap:
                continue
        xs.append(x)
        ys.append(y)
        rs.append(rad)
    return np.array(xs), np.array(ys), np.array(rs)


def render_red(shape, x, y, r, level=0.78, background=0.06, rim_depth=0.45,
               rim_width=2.5, blur=0.8, noise=0.015, illumination=0.18, rng=None):
    """(H, W) float32 red channel of disks at (x, y) with radii r (px)."""
    h, w = shape
    img = np.full(shape, background, np.float32)
    for xc, yc, rc in zip(x, y, r):
        m = int(np.ceil(rc)) + 2
        x0, x1 = max(int(xc) - m, 0), min(int(xc) + m + 1, w)
        y0, y1 = max(int(yc) - m, 0), min(int(yc) + m + 1, h)
        yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
        inner = rc - np.hypot(xx - xc, yy - yc)
        cover = np.clip(inner + 0.5, 0, 1)
        shade = 1 - rim_depth * np.exp(-np.maximum(inner, 0) / rim_width)
        patch = img[y0:y1, x0:x1]
        img[y0:y1, x0:x1] = patch * (1 - cover) + level * shade * cover
    ys = np.linspace(-1, 1, h, dtype=np.float32)[:, None]
    xs = np.linspace(-1, 1, w, dtype=np.float32)[None, :]
    img *= 1 - illumination * 0.5 * (xs**2 + ys**2) + 0.05 * xs
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    if rng is not None and noise > 0:
        img = img + rng.normal(0, noise, shape).astype(np.float32)
    return img


def rgb_frame(red, rng, leak_g2r=0.03, leak_r2g=0.05):
    """uint8 RGB with a random smooth green texture and channel leaks."""
    h, w = red.shape
    green = cv2.GaussianBlur(rng.uniform(0, 1, (h, w)).astype(np.float32), (0, 0), 3)
    green = np.clip((green - green.min()) / (np.ptp(green) + 1e-9), 0, 1) * 0.8
    raw_r = red + leak_g2r * green
    raw_g = green + leak_r2g * red
    rgb = np.stack([raw_r, raw_g, np.zeros_like(red)], axis=2)
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)


def annulus_experiment(tmp_path, size_px, centre, r_in_px, r_out_px, pixel_size_m,
                       diameters_px, frame_interval_s=0.1, wall_speed=0.0, sense="ccw",
                       leaks=(0.03, 0.05), kind="annulus", box=None) -> Experiment:
    """Write an experiment.yaml in tmp_path and load it."""
    from granlab.core.experiment import load_experiment

    geo = {"kind": kind}
    if kind == "annulus":
        geo.update(inner_radius_m=r_in_px * pixel_size_m, outer_radius_m=r_out_px * pixel_size_m,
                   centre_px=list(centre) if centre != "fit" else "fit")
    if box is not None:
        geo["box_walls"] = dict(zip(("left_px", "right_px", "top_px", "bottom_px"), box))
    data = {
        "name": "synthetic", "geometry": geo,
        "particles": {"diameters_m": [float(d * pixel_size_m) for d in diameters_px]},
        "optics": {"pixel_size_m": pixel_size_m, "leak_green_into_red": leaks[0],
                   "leak_red_into_green": leaks[1]},
        "timing": {"frame_interval_s": frame_interval_s},
        "drive": {"inner_wall_speed_m_s": wall_speed, "sense": sense},
        "frames": {"path": "frames"},
    }
    tmp_path.mkdir(parents=True, exist_ok=True)
    (tmp_path / "experiment.yaml").write_text(yaml.safe_dump(data))
    (tmp_path / "frames").mkdir(exist_ok=True)
    return load_experiment(tmp_path)

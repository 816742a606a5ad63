"""Digital-twin benchmarks: frame rendering at paper scale, DEM steps/s (own numba DEM
vs pymunk at the same disk count), demo-set generation time.

Run: ``nice python benchmarks/bench_twin.py [--demo]`` (``--demo`` also times the full
and quick demo sets; several minutes). Prints a Markdown block for RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

import numpy as np

from granlab.plugins.twin.cell import make_cell
from granlab.plugins.twin.dem import DemOptions, DemState
from granlab.plugins.twin.kinematic import stress_contacts
from granlab.plugins.twin.packing import random_packing
from granlab.plugins.twin.render import RenderOptions, group_contacts, render_frame
from granlab.plugins.twin.writer import contact_rows, image_geometry


def bench_render(px_per_d: float = 50.0, repeats: int = 3) -> dict:
    cell = make_cell("paper", "smooth")
    rng = np.random.default_rng(0)
    rad = cell.sizes(rng)
    x, y = random_packing(rad, cell.inner_radius_m, cell.outer_radius_m, rng, tol=1e-4)
    pairs = stress_contacts(x, y, rad, cell, 40.0, 0.45, 1.0, 0.03 * cell.mean_diameter_m)
    c = contact_rows(0, pairs, x, y)
    pix, shape, centre = image_geometry(cell, px_per_d)
    xp = (x / pix + centre[0])
    yp = (-y / pix + centre[1])
    per = group_contacts(rad.size, c.i.to_numpy(), c.beta.to_numpy(), c.alpha.to_numpy(),
                         c.f.to_numpy())
    opts = RenderOptions(f_sigma_n_per_m=100.0)
    render_frame(shape, xp, yp, rad / pix, pix, per, opts, rng)  # warm-up (numba, buffers)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        render_frame(shape, xp, yp, rad / pix, pix, per, opts, rng)
        times.append(time.perf_counter() - t)
    return {"disks": int(rad.size), "shape": shape, "contacts_per_disk": len(c) / rad.size,
            "median_s": float(np.median(times)), "min_s": float(np.min(times))}


def bench_dem(cell_name: str, steps: int = 2000) -> dict:
    cell = make_cell(cell_name, "SI")
    st = DemState(cell, np.random.default_rng(0), DemOptions(), 40.0, 1.0)
    st.advance(4000)  # compress to contact
    t = time.perf_counter()
    st.advance(steps)
    el = time.perf_counter() - t
    return {"disks": int(st.rad.size), "steps_per_s": steps / el, "dt_s": st.dt,
            "pressure": st.outer_pressure()}


def bench_pymunk(n: int, steps: int = 1000) -> dict | None:
    try:
        import pymunk
    except ImportError:
        return None
    space = pymunk.Space()
    space.iterations = 10
    rng = np.random.default_rng(0)
    side = np.sqrt(n * np.pi * 0.005**2 / 0.8)
    static = space.static_body
    for a, b in (((0, 0), (side, 0)), ((side, 0), (side, side)), ((side, side), (0, side)),
                 ((0, side), (0, 0))):
        seg = pymunk.Segment(static, a, b, 0.001)
        seg.friction = 0.5
        space.add(seg)
    for _ in range(n):
        r = 0.0045 if rng.random() < 0.5 else 0.0055
        body = pymunk.Body(6.73 * np.pi * r * r, 0.5 * 6.73 * np.pi * r**4)
        body.position = tuple(rng.uniform(r, side - r, 2))
        body.velocity = tuple(rng.normal(0, 0.05, 2))
        shape = pymunk.Circle(body, r)
        shape.friction = 0.5
        space.add(body, shape)
    for _ in range(100):
        space.step(3e-5)
    t = time.perf_counter()
    for _ in range(steps):
        space.step(3e-5)
    return {"disks": n, "steps_per_s": steps / (time.perf_counter() - t)}


def bench_demo(quick: bool) -> float:
    from granlab.plugins.twin import synth_demo

    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        synth_demo(d, quick=quick)
        return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", action="store_true")
    args = ap.parse_args()
    print(f"## twin\n\nMachine: {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores shared with other agents (timings noisy), "
          f"{time.strftime('%Y-%m-%d')}.\n")
    r = bench_render()
    print(f"- render one paper-scale frame ({r['disks']} disks, {r['shape'][1]}x{r['shape'][0]} "
          f"px, 50 px/d, {r['contacts_per_disk']:.1f} contact rows/disk): median "
          f"{r['median_s']:.2f} s, best {r['min_s']:.2f} s (one core)")
    for name in ("mini", "paper"):
        d = bench_dem(name)
        p = bench_pymunk(d["disks"])
        peer = (f"; pymunk (Chipmunk2D, same disk count, box, 10 iterations) "
                f"{p['steps_per_s']:.0f} steps/s" if p else "")
        print(f"- DEM {name} cell ({d['disks']} disks, dt {d['dt_s']:.2e} s): "
              f"{d['steps_per_s']:.0f} steps/s{peer}")
    if args.demo:
        print(f"- demo set, quick: {bench_demo(True):.0f} s; full: {bench_demo(False):.0f} s "
              f"(2 worker processes)")


if __name__ == "__main__":
    main()

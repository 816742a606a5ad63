"""Draw docs/img/conventions.png: image and cell frames, r, theta, dr, contact angles.

Run ``python docs/gen_conventions_figure.py`` (matplotlib, no display needed).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Arc, Circle, FancyArrowPatch  # noqa: E402

OUT = Path(__file__).resolve().parent / "img" / "conventions.png"


def _arrow(ax, p, q, color="k", **kw):
    ax.add_patch(FancyArrowPatch(p, q, arrowstyle="-|>", mutation_scale=12, color=color,
                                 lw=1.4, **kw))


def frames_panel(ax):
    ax.set_title("image pixels and the cell frame")
    ax.set_xlim(-0.5, 10.5)
    ax.set_ylim(10.5, -0.8)  # rows grow downward
    ax.set_aspect("equal")
    ax.add_patch(plt.Rectangle((0, 0), 10, 10, fill=False, lw=1, color="0.4"))
    _arrow(ax, (0, 0), (3, 0), "tab:gray")
    _arrow(ax, (0, 0), (0, 3), "tab:gray")
    ax.text(3.1, -0.25, "x_px (column)", color="tab:gray", fontsize=8)
    ax.text(0.15, 3.5, "y_px (row,\ngrows down)", color="tab:gray", fontsize=8)
    c = (5.5, 5.5)
    for rad, lab in ((1.6, "R_i"), (4.0, "R_o")):
        ax.add_patch(Circle(c, rad, fill=False, lw=1.5))
        ax.text(c[0] + rad * 0.72, c[1] + rad * 0.72 + 0.35, lab, fontsize=9)
    _arrow(ax, c, (c[0] + 2.2, c[1]), "tab:blue")
    _arrow(ax, c, (c[0], c[1] - 2.2), "tab:blue")
    ax.text(c[0] + 2.3, c[1] + 0.1, "x", color="tab:blue")
    ax.text(c[0] + 0.1, c[1] - 2.35, "y", color="tab:blue")
    ax.plot(*c, "o", color="tab:blue", ms=3)
    ax.text(c[0] - 0.9, c[1] + 0.55, "(c_x, c_y)", fontsize=8, color="tab:blue")
    th = np.deg2rad(35)
    p = (c[0] + 3.0 * np.cos(th), c[1] - 3.0 * np.sin(th))
    ax.plot([c[0], p[0]], [c[1], p[1]], color="tab:red", lw=1)
    ax.plot(*p, "o", color="tab:red", ms=4)
    ax.text(p[0] + 0.15, p[1] - 0.15, "(r, θ)", color="tab:red", fontsize=9)
    ax.add_patch(Arc(c, 1.6, 1.6, theta1=-35, theta2=0, color="tab:red"))
    ax.text(c[0] + 0.95, c[1] - 0.2, "θ", color="tab:red", fontsize=9)
    q = (c[0] + 1.6 * np.cos(th), c[1] - 1.6 * np.sin(th))
    ax.annotate("", p, q, arrowprops=dict(arrowstyle="<->", color="tab:green"))
    ax.text(p[0] - 0.2, p[1] - 0.9, "Δr = r − R_i",
            color="tab:green", fontsize=8)
    def at(phi_deg, rad):  # cell-frame angle -> plot coordinates (rows grow down)
        phi = np.deg2rad(phi_deg)
        return (c[0] + rad * np.cos(phi), c[1] - rad * np.sin(phi))

    ax.add_patch(FancyArrowPatch(at(200, 2.0), at(280, 2.0), arrowstyle="-|>",
                                 mutation_scale=12, color="tab:purple", lw=1.6,
                                 connectionstyle="arc3,rad=0.35"))
    ax.text(c[0] - 3.9, c[1] + 3.0, "inner wall turns ccw\n(drive sense +, v_θ > 0)",
            color="tab:purple", fontsize=8)
    ax.text(0, 10.45, "x = (x_px − c_x) s,   y = −(y_px − c_y) s,   s = pixel size (m/px)",
            fontsize=8, va="top")
    ax.axis("off")


def contact_panel(ax):
    ax.set_title("a contact on disk i")
    ax.set_xlim(-1.6, 2.2)
    ax.set_ylim(-1.6, 1.8)
    ax.set_aspect("equal")
    ax.add_patch(Circle((0, 0), 1, fill=False, lw=1.5))
    beta = np.deg2rad(40)
    cpt = np.array([np.cos(beta), np.sin(beta)])
    ax.plot([0, cpt[0]], [0, cpt[1]], "k--", lw=0.8)
    ax.add_patch(Arc((0, 0), 0.7, 0.7, theta1=0, theta2=40))
    ax.text(0.42, 0.12, "β", fontsize=10)
    _arrow(ax, (0, 0), (1.4, 0), "tab:blue")
    ax.text(1.45, -0.05, "+x", color="tab:blue")
    inward = -cpt
    alpha = np.deg2rad(25)
    rot = np.array([[np.cos(alpha), -np.sin(alpha)], [np.sin(alpha), np.cos(alpha)]])
    f = rot @ inward
    start = cpt - 0.9 * f
    _arrow(ax, tuple(start), tuple(cpt), "tab:red")
    ax.text(start[0] + 0.05, start[1] + 0.08, "force f ≥ 0", color="tab:red", fontsize=9)
    n0 = cpt - 0.9 * inward
    ax.plot([n0[0], cpt[0]], [n0[1], cpt[1]], color="0.5", lw=0.8, ls=":")
    ax.text(n0[0] - 0.05, n0[1] + 0.1, "inward normal", color="0.4", fontsize=8)
    mid = cpt - 0.6 * (f + inward) / 2
    ax.text(mid[0] + 0.02, mid[1] + 0.02, "α", fontsize=10, color="tab:red")
    ax.text(-1.55, -1.35, "f_n = f cos α (compression +)\nf_t = f sin α\n"
            "j = −1 inner wall, −2 outer wall", fontsize=8)
    ax.axis("off")


def main() -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(10, 5), gridspec_kw={"width_ratios": [1.3, 1]})
    frames_panel(axes[0])
    contact_panel(axes[1])
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return OUT


if __name__ == "__main__":
    print(main())

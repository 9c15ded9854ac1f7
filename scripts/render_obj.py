#!/usr/bin/env python3
"""Render OBJ meshes to a PNG: flat-shaded, painter's algorithm, front and side views.

usage: render_obj.py OUT.png MESH.obj [MESH.obj ...] [--views front,side,back,top]
                     [--box xmin,xmax,ymin,ymax]
       render_obj.py OUT.png MESH.obj@VIEW [MESH.obj@VIEW ...] [--cols N]
Each mesh becomes one row and each view one column; or, with MESH@VIEW arguments, one panel
each, N per row, all at the same scale. Needs numpy and matplotlib.
Faces seen from behind (back-facing after a correct outward orientation) are drawn red, so
inverted faces and holes show.
"""
import sys
import numpy as np
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.collections import PolyCollection


def load_obj(path):
    vs, fs = [], []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                vs.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                fs.append([int(x.split("/")[0]) - 1 for x in line.split()[1:4]])
    return np.array(vs), np.array(fs)


VIEWS = {
    # name: rotation applied to body coords -> (screen x right, screen y up, depth toward viewer)
    "front": np.eye(3),
    "side": np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0]], float),  # looking at the left side
    "back": np.diag([-1.0, 1.0, -1.0]),
    "top": np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float),
}
_a = np.radians(35.0)
VIEWS["three_quarter"] = np.array([[np.cos(_a), 0, np.sin(_a)], [0, 1, 0],
                                   [-np.sin(_a), 0, np.cos(_a)]])  # front, turned to its left


def draw(ax, v, f, view, box=None):
    p = v @ VIEWS[view].T
    tri = p[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-20
    light = np.array([0.3, 0.5, 0.8]); light /= np.linalg.norm(light)
    # Shade with the mean of the three vertex normals (smooth look); the face normal decides
    # front/back facing.
    vn = np.zeros_like(p)
    for c in range(3):
        np.add.at(vn, f[:, c], n)
    vn /= np.linalg.norm(vn, axis=1, keepdims=True) + 1e-20
    fn = vn[f].mean(axis=1)
    fn /= np.linalg.norm(fn, axis=1, keepdims=True) + 1e-20
    shade = np.clip(fn @ light, 0, 1) * 0.75 + 0.25
    front = n[:, 2] > 0
    order = np.argsort(tri[:, :, 2].mean(axis=1))
    # Back faces are dark red: they are hidden on a closed outward-oriented mesh, and show
    # through only at holes or inverted faces.
    cols = np.where(front[:, None], shade[:, None] * np.array([0.85, 0.75, 0.65]),
                    np.array([0.5, 0.05, 0.05]))
    pc = PolyCollection(tri[order][:, :, :2], facecolors=cols[order], edgecolors=cols[order],
                        linewidths=0.4)
    ax.add_collection(pc)
    if box is None:
        box = (p[:, 0].min() - 0.05, p[:, 0].max() + 0.05, p[:, 1].min() - 0.05, p[:, 1].max() + 0.05)
    ax.set_xlim(box[0], box[1])
    ax.set_ylim(box[2], box[3])
    ax.set_aspect("equal")
    ax.axis("off")


def main():
    args = sys.argv[1:]
    views = ["front", "side"]
    opts = {}
    for key in ("--views", "--box", "--cols"):
        if key in args:
            i = args.index(key)
            opts[key] = args[i + 1]
            del args[i:i + 2]
    if "--views" in opts:
        views = opts["--views"].split(",")
    # screen window xmin,xmax,ymin,ymax (metres) for close-ups
    box = [float(x) for x in opts["--box"].split(",")] if "--box" in opts else None
    out, meshes = args[0], args[1:]
    if any("@" in m for m in meshes):
        # Panel mode: each argument is MESH.obj@view, laid out in --cols columns, with a
        # common scale so sizes compare.
        panels = [m.split("@") for m in meshes]
        cols = int(opts.get("--cols", len(panels)))
        rows = (len(panels) + cols - 1) // cols
        fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 4.2 * rows), squeeze=False)
        loaded = {p: load_obj(p) for p, _ in panels}
        ylo = min(v[:, 1].min() for v, _ in loaded.values()) - 0.05
        yhi = max(v[:, 1].max() for v, _ in loaded.values()) + 0.05
        half = 0.55 * (yhi - ylo) * 2.6 / 4.2
        for ax in axes.flat:
            ax.axis("off")
        for i, (path, view) in enumerate(panels):
            v, f = loaded[path]
            ax = axes[i // cols][i % cols]
            p = v @ VIEWS[view].T
            cx = 0.5 * (p[:, 0].min() + p[:, 0].max())
            draw(ax, v, f, view, box or (cx - half, cx + half, ylo, yhi))
            name = path.split("/")[-1].rsplit(".", 1)[0].replace("_", " ")
            ax.set_title(f"{name} ({view})", fontsize=9)
    else:
        fig, axes = plt.subplots(len(meshes), len(views),
                                 figsize=(4 * len(views), 4.5 * len(meshes)), squeeze=False)
        for r, path in enumerate(meshes):
            v, f = load_obj(path)
            for c, view in enumerate(views):
                draw(axes[r][c], v, f, view, box)
                axes[r][c].set_title(f"{path.split('/')[-1]} ({view})", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main()

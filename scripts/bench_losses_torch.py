"""PyTorch peer of the mocap-losses benchmark, and the side-by-side summary.

Usage: bench_losses_torch.py DATA_DIR CRITERION_DIR

DATA_DIR holds what the Rust benchmark exported (MOCAP_BENCH_EXPORT): the same points, masks,
flow and confidences, and the Rust values and gradients. This script times the same losses in
PyTorch on the CPU (2 threads; value + gradient by autograd), checks its values against the Rust
ones, reads the Rust timings from criterion's estimates and prints the table with ratios.
"""

import json
import os
import statistics
import sys
import time

import numpy as np
import torch

torch.set_num_threads(2)


def median_seconds(fn, min_time=2.0, min_reps=5, max_reps=2000):
    for _ in range(2):
        fn()
    times = []
    start = time.perf_counter()
    while len(times) < min_reps or (time.perf_counter() - start < min_time and len(times) < max_reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def criterion_median(crit, *parts):
    path = os.path.join(crit, *parts, "new", "estimates.json")
    with open(path) as f:
        return json.load(f)["median"]["point_estimate"] * 1e-9


def f32(path, cols=2):
    return np.fromfile(path, dtype="<f4").reshape(-1, cols)


def fmt(s):
    return f"{s * 1e3:9.3f} ms"


def segmentation(data, crit, size):
    meta = json.load(open(os.path.join(data, f"rust_{size}.json")))
    pts = torch.from_numpy(f32(os.path.join(data, f"points_{size}.f32")))
    mask = np.fromfile(os.path.join(data, f"mask_{size}.u8"), dtype=np.uint8).reshape(size, size)
    ys, xs = np.nonzero(mask)  # row-major, pixel centres at integers
    fg = torch.from_numpy(np.stack([xs, ys], 1).astype(np.float32))
    wo, wu = meta["over_weight"], meta["under_weight"]
    rust_grad = f32(os.path.join(data, f"grad_{size}.f32"))

    def step(mode):
        p = pts.clone().requires_grad_(True)
        d2 = torch.cdist(p, fg, compute_mode=mode) ** 2
        loss = wo * d2.min(dim=1).values.mean() + wu * d2.min(dim=0).values.mean()
        loss.backward()
        return loss.item(), p.grad

    rows = {}
    for name, mode, threads in [
        ("cdist", "use_mm_for_euclid_dist_if_necessary", 2),
        ("cdist_exact", "donot_use_mm_for_euclid_dist", 2),
        ("cdist_1thread", "use_mm_for_euclid_dist_if_necessary", 1),
    ]:
        torch.set_num_threads(threads)
        value, grad = step(mode)
        rows[name] = (
            median_seconds(lambda: step(mode), min_reps=3),
            abs(value - meta["total"]) / abs(meta["total"]),
            float(np.abs(grad.numpy() - rust_grad).max()),
        )
    torch.set_num_threads(2)

    def forward_only():
        with torch.no_grad():
            d2 = torch.cdist(pts, fg) ** 2
            return (wo * d2.min(dim=1).values.mean() + wu * d2.min(dim=0).values.mean()).item()

    t_forward = median_seconds(forward_only, min_reps=3)
    rust = {k: criterion_median(crit, "segmentation", f"{size}_{k}") for k in ("fast", "fast_1thread", "brute_force")}
    print(f"\nsegmentation loss, value + gradient, {meta['num_points']} points, {size}x{size} mask "
          f"({meta['num_foreground']} foreground pixels), value {meta['total']:.9f}")
    print(f"  rust fast (rayon, 2 threads)           {fmt(rust['fast'])}")
    print(f"  rust fast (1 thread)                   {fmt(rust['fast_1thread'])}")
    print(f"  rust brute force (1 thread)            {fmt(rust['brute_force'])}   identical value and gradient to fast (checked by the bench)")
    labels = {
        "cdist": "torch cdist + min (2 threads)",
        "cdist_exact": "torch cdist exact mode (2 thr)",
        "cdist_1thread": "torch cdist + min (1 thread)",
    }
    for name, (t, rel, gerr) in rows.items():
        label = labels[name]
        print(f"  {label:38s} {fmt(t)}   value rel. diff {rel:.1e}, gradient max abs diff {gerr:.1e}")
    print(f"  {'torch cdist + min, value only (2 thr)':38s} {fmt(t_forward)}   (value only, no gradient)")
    print(f"  ratios: brute / fast = {rust['brute_force'] / rust['fast']:.1f}x "
          f"(1 thread: {rust['brute_force'] / rust['fast_1thread']:.1f}x); "
          f"torch cdist / rust fast = {rows['cdist'][0] / rust['fast']:.1f}x; "
          f"torch exact / rust fast = {rows['cdist_exact'][0] / rust['fast']:.1f}x; "
          f"torch 1 thread / rust fast 1 thread = {rows['cdist_1thread'][0] / rust['fast_1thread']:.1f}x")


def keypoint_and_motion(data, crit):
    x_t = torch.from_numpy(f32(os.path.join(data, "x_t.f32")))
    x_t1 = torch.from_numpy(f32(os.path.join(data, "x_t1.f32")))
    conf = torch.from_numpy(f32(os.path.join(data, "confidence.f32"), 1)[:, 0])
    kp = json.load(open(os.path.join(data, "rust_keypoint.json")))

    def kp_step():
        x = x_t.clone().requires_grad_(True)
        loss = (conf * ((x - x_t1) ** 2).sum(1)).sum() / conf.sum()
        loss.backward()
        return loss.item(), x.grad

    value, grad = kp_step()
    t_kp = median_seconds(kp_step)
    gerr = float(np.abs(grad.numpy() - f32(os.path.join(data, "keypoint_grad.f32"))).max())
    r_kp = criterion_median(crit, "keypoint_6890")
    print(f"\nkeypoint loss, value + gradient, {len(conf)} points: rust {fmt(r_kp)}, torch {fmt(t_kp)}, "
          f"torch / rust = {t_kp / r_kp:.1f}x; value rel. diff {abs(value - kp['value']) / kp['value']:.1e}, "
          f"gradient max abs diff {gerr:.1e}")

    mo = json.load(open(os.path.join(data, "rust_motion.json")))
    size = mo["size"]
    flow = torch.from_numpy(f32(os.path.join(data, "flow.f32")).reshape(size, size, 2)).permute(2, 0, 1)[None]
    vis = torch.from_numpy(np.fromfile(os.path.join(data, "visible.u8"), dtype=np.uint8).astype(bool))

    def mo_step():
        a = x_t.clone().requires_grad_(True)
        b = x_t1.clone().requires_grad_(True)
        with torch.no_grad():
            inside = vis & (a[:, 0] >= -0.5) & (a[:, 0] < size - 0.5) & (a[:, 1] >= -0.5) & (a[:, 1] < size - 0.5)
        grid = (a / (size - 1) * 2 - 1).view(1, 1, -1, 2)
        f = torch.nn.functional.grid_sample(flow, grid, mode="bilinear", padding_mode="border", align_corners=True)
        f = f.view(2, -1).t()
        loss = (b - a - f)[inside].abs().sum() / inside.sum()
        loss.backward()
        return loss.item(), a.grad, b.grad

    value, ga, gb = mo_step()
    t_mo = median_seconds(mo_step)
    ea = float(np.abs(ga.numpy() - f32(os.path.join(data, "motion_grad_t.f32"))).max())
    eb = float(np.abs(gb.numpy() - f32(os.path.join(data, "motion_grad_t1.f32"))).max())
    r_mo = criterion_median(crit, "motion_6890")
    print(f"motion loss, value + gradients, {len(vis)} points ({mo['num_used']} used): rust {fmt(r_mo)}, "
          f"torch grid_sample {fmt(t_mo)}, torch / rust = {t_mo / r_mo:.1f}x; value rel. diff "
          f"{abs(value - mo['value']) / mo['value']:.1e}, gradient max abs diff {max(ea, eb):.1e}")


def main():
    data, crit = sys.argv[1], sys.argv[2]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, CPU")
    for size in (64, 128):
        segmentation(data, crit, size)
    keypoint_and_motion(data, crit)


if __name__ == "__main__":
    main()

"""Speed of ``chainshape.contour.extract_chains`` against skan's skeleton summary.

One synthetic confocal stack, 512 x 512 x 60 voxels of 0.2 x 0.2 x 0.5 um (x, y, z) with about
20 chains of 1.48 um beads (straight, buckled, S-shaped, hairpins; Poisson noise), is processed
by

* ours: the whole ``extract_chains`` step (background, segmentation, sub-voxel centre lines,
  bead location, measures);
* peer A, our segmentation + skan: ``segment`` (the segmentation step of ours, with
  ``keep_residual=False`` as ours: the peers read only its labels), then
  ``skan.summarize(skan.Skeleton(skimage.morphology.skeletonize(labels > 0)))``;
* peer A', the same with ``skeletonize`` run on each candidate's bounding box (+ 1 voxel)
  instead of the whole stack (the same skeleton: thinning is local; scikit-image's 3D
  thinning scans the whole array in every pass, so on boxes it is several times faster), each
  box's labels taken from the segmentation grid (``Segmentation.labels_in``) rather than from
  the whole stack's labels at full resolution;
* peer B, scikit-image throughout + skan: ``filters.gaussian`` (the same 0.12 d smoothing, at full
  resolution), ``filters.apply_hysteresis_threshold`` (given our thresholds plus the stack's
  median, computed before timing), ``measure.label``, then skeletonize + skan as in A;

each ``--repeat`` times, alternating (ours also with one thread, ``numba.set_num_threads(1)``;
best wall-clock and best CPU time of each reported; every step runs once before timing, so
numba compilation and caches are not counted for anyone). Also
printed: the split of ours and of the peers into stages, how well ours found the chains, and
the load average at the start and the end (the machine may be shared: compare ratios from one
run, and prefer runs whose load average stayed below the number of cores).

Run: ``python benchmarks/bench_contour.py --repeat 5`` (``--pairs 30`` adds 30 runs of ours and
of A' in turn, with their spread and the median of the per-pair ratios; ``--quick`` for a
256 x 256 x 30 stack; ``--accuracy`` for the accuracy table of single chains in the issue note;
``--skimage`` for the comparison of our hand-written hysteresis labelling and bead maxima with
scikit-image's ``apply_hysteresis_threshold`` / ``measure.label`` / ``feature.peak_local_max``
on the same smoothed stack: time, ratio, and how many voxels / peaks differ).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy.spatial import cKDTree


def accuracy_table() -> None:
    """The accuracy table of the issue note: one chain per 20 x 128 x 128 stack (seed 11)."""
    from chainshape.contour import extract_chains
    from chainshape.contour import microscopy as m

    vox, shape = (0.5, 0.2, 0.2), (20, 128, 128)

    def rms(res, truth):
        pts = res.contours[["x_um", "y_um", "z_um"]].to_numpy()
        dist, _ = cKDTree(truth.curve_um).query(pts)
        return float(np.sqrt(np.mean(dist**2)))

    cases = [
        (
            "straight 10",
            m.straight_chain(10, center_um=(12.9, 12.7, 4.8), angle_deg=17),
            107,
            "solid",
        ),
        ("rotated 9", m.rotated_chain(9, psi_deg=25, center_um=(12.7, 12.9, 5.1)), 90, "solid"),
        (
            "buckled 14",
            m.buckled_chain(
                14, wavelength_um=8, amplitude_um=0.8, center_um=(12.8, 12.8, 5.0), angle_deg=10
            ),
            90,
            "solid",
        ),
        (
            "hairpin 14",
            m.hairpin_chain(14, bend_radius_um=2.0, center_um=(16.0, 12.8, 5.0), angle_deg=5),
            90,
            "solid",
        ),
        (
            "s-shape 11",
            m.s_shaped_chain(
                11, slope=0.1, cubic_per_um2=1 / 50, center_um=(12.8, 12.8, 5.0), angle_deg=-20
            ),
            90,
            "solid",
        ),
        (
            "straight 10",
            m.straight_chain(10, center_um=(12.8, 12.9, 5.0), angle_deg=-12),
            90,
            "ring",
        ),
        (
            "bent 12",
            m.buckled_chain(12, wavelength_um=10, amplitude_um=0.6, center_um=(12.8, 12.8, 5.0)),
            90,
            "ring",
        ),
    ]
    print("| case | labelling | route | centre-line RMS um | length_um (N d) | n_beads (true) |")
    for name, truth, field, lab in cases:
        st = m.render_stack(
            [truth],
            shape=shape,
            voxel_um=vox,
            seed=11 if lab == "solid" else 4,
            labelling=lab,
            shell_thickness_um=0.2,
        )
        for route in ("auto", "ridge") if lab == "solid" else ("auto",):
            res = extract_chains(
                st, bead_diameter_um=1.48, voxel_um=vox, field_direction=field, route=route
            )
            r = res.chains.iloc[0]
            est = "" if r.n_beads_counted else " est."
            print(
                f"| {name} | {lab} | {r.route} | {rms(res, truth):.4f} | {r.length_um:.3f} "
                f"({truth.length_um:.2f}) | {r.n_beads} ({truth.n_beads}){est} |"
            )


def _best_of(repeat, fn):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def skimage_comparison(stack, vox, d_um: float, repeat: int) -> None:
    """Our hysteresis labelling and bead maxima vs scikit-image's, on the same smoothed stack."""
    from scipy import ndimage as ndi
    from skimage.feature import peak_local_max
    from skimage.filters import apply_hysteresis_threshold
    from skimage.measure import label

    from chainshape.contour.segment import hysteresis_labels, segment

    seg = segment(stack, voxel_um=vox, bead_diameter_um=d_um)
    sm = np.asarray(seg.smoothed)
    low, high = seg.thresholds
    print(f"segmentation grid {sm.shape} (z, y, x), thresholds {low:.3g} / {high:.3g}")

    def ours():
        return hysteresis_labels(sm, low, high)[0]

    def sk_label26():  # skimage's labelling, our 26-connected hysteresis rule
        lab = label(sm > low, connectivity=3)
        keep = np.zeros(lab.max() + 1, dtype=bool)
        keep[np.unique(lab[sm > high])] = True
        keep[0] = False
        return label(keep[lab], connectivity=3)

    def sk_hysteresis():  # skimage's hysteresis (face-connected), then 26-connected labels
        return label(apply_hysteresis_threshold(sm, low, high), connectivity=3)

    t_ours, lab_ours = _best_of(repeat, ours)
    for name, fn in (
        ("measure.label (26-conn.) in our rule", sk_label26),
        ("filters.apply_hysteresis_threshold + measure.label", sk_hysteresis),
    ):
        t, lab = _best_of(repeat, fn)
        diff = int(np.count_nonzero((lab > 0) != (lab_ours > 0)))
        same_ids = bool(np.array_equal(lab, lab_ours))
        print(
            f"hysteresis labelling: ours {t_ours:.3f} s, skimage {name} {t:.3f} s, "
            f"ratio skimage / ours = {t / t_ours:.2f}; {lab_ours.max()} vs {lab.max()} objects, "
            f"{diff} voxels differ, labels identical: {same_ids}"
        )
    # bead maxima: the bead-scale smoothed intensity, maxima within 0.4 d, > 0.3 of the maximum
    g = ndi.gaussian_filter(
        seg.residual, [0.2 * d_um / v for v in vox], mode="constant", truncate=3.0
    ).astype(np.float64)
    mask = seg.labels > 0
    rad = 0.4 * d_um
    f = [int(np.floor(rad / v)) for v in vox]
    zz, yy, xx = np.mgrid[-f[0] : f[0] + 1, -f[1] : f[1] + 1, -f[2] : f[2] + 1]
    fp = ((zz * vox[0]) ** 2 + (yy * vox[1]) ** 2 + (xx * vox[2]) ** 2) <= rad**2
    thr = 0.3 * float(g[mask].max())

    def ours_peaks():  # what chainshape.contour.centerline.locate_beads does per object
        mx = ndi.maximum_filter(g, footprint=fp, mode="constant")
        return np.argwhere((g == mx) & mask & (g > thr))

    def sk_peaks():
        return peak_local_max(
            g, footprint=fp, labels=mask.astype(np.int32), threshold_abs=thr, exclude_border=False
        )

    t_o, p_o = _best_of(repeat, ours_peaks)
    t_s, p_s = _best_of(repeat, sk_peaks)
    so, ss = {tuple(p) for p in p_o}, {tuple(p) for p in p_s}
    print(
        f"bead maxima: ours {t_o:.3f} s ({len(so)} peaks), skimage feature.peak_local_max "
        f"{t_s:.3f} s ({len(ss)} peaks), ratio skimage / ours = {t_s / t_o:.2f}; "
        f"{len(so - ss)} of ours not in skimage's, {len(ss - so)} of skimage's not in ours"
    )


class _Clock:
    """Best (minimum) wall-clock and CPU seconds of named steps over repeats."""

    def __init__(self):
        self.best: dict[str, list[float]] = {}

    def run(self, key, fn):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        w, c = time.perf_counter() - w0, time.process_time() - c0
        b = self.best.setdefault(key, [np.inf, np.inf])
        b[0], b[1] = min(b[0], w), min(b[1], c)
        return out

    def sum(self, keys):
        return [sum(self.best[k][i] for k in keys) for i in range(2)]


def _load() -> str:
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of each (min reported)")
    ap.add_argument("--quick", action="store_true", help="a 256 x 256 x 30 stack, 6 chains")
    ap.add_argument(
        "--skimage",
        action="store_true",
        help="compare our hysteresis labelling and bead maxima with scikit-image's",
    )
    ap.add_argument(
        "--pairs",
        type=int,
        default=0,
        help="then N runs of ours and of A' one after the other (wall): medians, spread and "
        "the median of the per-pair ratios",
    )
    ap.add_argument(
        "--accuracy",
        action="store_true",
        help="print the accuracy table of single synthetic chains instead",
    )
    args = ap.parse_args()
    if args.accuracy:
        accuracy_table()
        return

    import skan
    from skimage.filters import apply_hysteresis_threshold, gaussian
    from skimage.measure import label
    from skimage.morphology import skeletonize

    from chainshape.contour import extract_chains, microscopy
    from chainshape.contour.segment import segment

    load_start = _load()
    d = 1.48
    vox = (0.5, 0.2, 0.2)
    shape = (30, 256, 256) if args.quick else (60, 512, 512)
    n_want = 6 if args.quick else 20
    box = (shape[2] * vox[2], shape[1] * vox[1], shape[0] * vox[0])
    chains = microscopy.random_chain_field(n_want, box_um=box, seed=1)
    t0 = time.perf_counter()
    stack = microscopy.render_stack(chains, shape=shape, voxel_um=vox, seed=2)
    t_render = time.perf_counter() - t0
    try:
        import numba

        n_threads = numba.get_num_threads()
        threads = f"numba threads {n_threads}"
    except ImportError:
        numba, n_threads, threads = None, 1, "no numba"
    print(
        f"stack {shape[::-1]} (x, y, z) voxels, {len(chains)} chains, "
        f"{sum(c.n_beads for c in chains)} beads; rendered in {t_render:.2f} s; "
        f"{os.cpu_count()} CPUs, {threads}"
    )
    if args.skimage:
        skimage_comparison(stack, vox, d, max(args.repeat, 3))
        return

    seg0 = segment(stack, voxel_um=vox, bead_diameter_um=d)
    low_b, high_b = (float(np.median(stack)) + t for t in seg0.thresholds)
    sig_b = [0.12 * d / v for v in vox]
    del seg0

    def ours():
        return extract_chains(stack, bead_diameter_um=d, voxel_um=vox, field_direction=90)

    # the peers at their best: they read only the labels, so the residual is not kept
    seg_kw = dict(voxel_um=vox, bead_diameter_um=d, keep_residual=False)

    def skel_summary(mask, tag):
        sk = clock.run(tag + "_skeletonize", lambda: skeletonize(mask))
        return clock.run(tag + "_skan", lambda: skan.summarize(skan.Skeleton(sk), separator="_"))

    def peer_a():
        seg = clock.run("a_segment", lambda: segment(stack, **seg_kw))
        return skel_summary(seg.labels > 0, "a")

    def peer_a_boxes():
        seg = clock.run("a2_segment", lambda: segment(stack, **seg_kw))

        def skeleton_in_boxes():
            # each box's labels from the segmentation grid (Segmentation.labels_in), without
            # the whole stack's labels at full resolution
            sk = np.zeros(seg.shape, dtype=bool)
            for obj in seg.candidates:
                bb = tuple(
                    slice(max(s.start - 1, 0), min(s.stop + 1, n))
                    for s, n in zip(obj.bbox, sk.shape, strict=True)
                )  # one voxel of background around the object
                sk[bb] |= skeletonize(seg.labels_in(bb) == obj.label)
            return sk

        sk = clock.run("a2_skeletonize", skeleton_in_boxes)
        return clock.run("a2_skan", lambda: skan.summarize(skan.Skeleton(sk), separator="_"))

    def peer_b():
        def threshold():
            sm = gaussian(stack.astype(np.float32), sigma=sig_b, preserve_range=True)
            return label(apply_hysteresis_threshold(sm, low_b, high_b), connectivity=3)

        lab = clock.run("b_threshold", threshold)
        return skel_summary(lab > 0, "b")

    # one untimed round: numba kernels (ours, skan's) compiled or loaded from their caches
    clock = _Clock()
    res, sum_a, sum_a2, sum_b = ours(), peer_a(), peer_a_boxes(), peer_b()
    clock = _Clock()
    best_a, best_a2, best_b = [np.inf, np.inf], [np.inf, np.inf], [np.inf, np.inf]
    for _ in range(args.repeat):
        res = clock.run("ours", ours)
        if n_threads > 1:  # the same with one thread (numba kernels and objects)
            numba.set_num_threads(1)
            clock.run("ours_1", ours)
            numba.set_num_threads(n_threads)
        for peer, fn, best in (
            ("a", peer_a, best_a),
            ("a2", peer_a_boxes, best_a2),
            ("b", peer_b, best_b),
        ):
            w0, c0 = time.perf_counter(), time.process_time()
            out = fn()
            best[0] = min(best[0], time.perf_counter() - w0)
            best[1] = min(best[1], time.process_time() - c0)
            if peer == "a":
                sum_a = out
            elif peer == "a2":
                sum_a2 = out
            else:
                sum_b = out
    load_end = _load()

    # accuracy of ours on this stack: each true chain matched to the nearest found centre
    found = res.chains
    cen = found[["center_x_um", "center_y_um", "center_z_um"]].to_numpy()
    tree = cKDTree(cen)
    rms, dlen, exact = [], [], 0
    for c in chains:
        mid = c.curve_um[len(c.curve_um) // 2]
        _, j = tree.query(mid)
        row = found.iloc[j]
        pts = res.contours.loc[res.contours.chain == row.chain, ["x_um", "y_um", "z_um"]]
        dist, _ = cKDTree(c.curve_um).query(pts.to_numpy())
        rms.append(np.sqrt(np.mean(dist**2)))
        dlen.append(row.length_um / c.length_um - 1)
        exact += int(row.n_beads == c.n_beads)
    print(
        f"ours: {len(found)} chains found ({len(res.rejected)} objects rejected); "
        f"centre-line RMS median {np.median(rms):.4f} um, max {np.max(rms):.4f} um; "
        f"length error median {100 * np.median(np.abs(dlen)):.2f} %, "
        f"max {100 * np.max(np.abs(dlen)):.2f} %; bead count exact for {exact}/{len(chains)}"
    )
    print(
        f"skan: {len(sum_a)} skeleton branches on our mask (A), {len(sum_a2)} with the "
        f"skeleton made in the objects' boxes (A'), {len(sum_b)} on scikit-image's mask (B); "
        "none gives sub-voxel centre lines, tips, bead counts or measures"
    )
    ours_t = clock.best["ours"]
    print(f"\nseconds per stack, best of {args.repeat} (wall / CPU); load average (1, 5, 15 min)")
    print(f"at start {load_start}, at end {load_end}\n")
    print("| pipeline | wall s | CPU s | ours / it (wall) | ours / it (CPU) |")
    print("|---|---|---|---|---|")
    rows = [("ours: extract_chains (segmentation + centre lines + beads + measures)", ours_t)]
    if "ours_1" in clock.best:
        rows.append(("ours, 1 thread", clock.best["ours_1"]))
    rows += [
        ("A: our segment + skeletonize + skan summarize", best_a),
        ("A': our segment + skeletonize per object box + skan summarize", best_a2),
        ("B: skimage gaussian + hysteresis + label + skeletonize + skan", best_b),
    ]
    for name, t in rows:
        print(
            f"| {name} | {t[0]:.3f} | {t[1]:.3f} | {ours_t[0] / t[0]:.2f} | "
            f"{ours_t[1] / t[1]:.2f} |"
        )
    print("\nstages (best of each, wall / CPU s):")
    for k in (
        "a_segment",
        "a_skeletonize",
        "a_skan",
        "a2_skeletonize",
        "a2_skan",
        "b_threshold",
        "b_skeletonize",
        "b_skan",
    ):
        w, c = clock.best[k]
        print(f"  {k:14s} {w:.3f} / {c:.3f}")
    w, c = clock.best["a_segment"]
    sk = clock.sum(["a_skeletonize", "a_skan"])
    sk2 = clock.sum(["a2_skeletonize", "a2_skan"])
    print(
        f"  ours minus our segmentation: {ours_t[0] - w:.3f} / {ours_t[1] - c:.3f} "
        f"(A's skeletonize + skan: {sk[0]:.3f} / {sk[1]:.3f}; boxes (A'): {sk2[0]:.3f} / {sk2[1]:.3f})"
    )
    print("\nspeed-up of ours (peer time / ours, wall / CPU; > 1: ours faster):")
    for name, t in (("A", best_a), ("A'", best_a2), ("B", best_b)):
        line = f"  vs {name:2s} {t[0] / ours_t[0]:.2f}x / {t[1] / ours_t[1]:.2f}x"
        if "ours_1" in clock.best:
            o1 = clock.best["ours_1"]
            line += f"; one thread {t[0] / o1[0]:.2f}x / {t[1] / o1[1]:.2f}x"
        print(line)
    if args.pairs > 0:
        paired_runs(args.pairs, ours, peer_a_boxes)


def paired_runs(n: int, ours, peer) -> None:
    """``n`` runs of ``ours`` and ``peer`` in turn (wall time of each): the best of N hides
    how a run spreads, and the machine's state drifts; each pair sees the same state."""
    t_ours, t_peer = [], []
    load_start = _load()
    for _ in range(n):
        for fn, out in ((ours, t_ours), (peer, t_peer)):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    a, b = np.array(t_ours), np.array(t_peer)
    print(f"\n{n} pairs (ours, then A'), wall s; load average {load_start} -> {_load()}")
    for name, t in (("ours", a), ("A'  ", b)):
        q = np.percentile(t, [10, 50, 90])
        print(f"  {name} min {t.min():.4f}, 10 / 50 / 90 % {q[0]:.4f} / {q[1]:.4f} / {q[2]:.4f}")
    print(
        f"  A' / ours: of the medians {np.median(b) / np.median(a):.3f}x, of the minima "
        f"{b.min() / a.min():.3f}x, median of the per-pair ratios {np.median(b / a):.3f}x "
        f"(pairs with ours faster: {int(np.sum(b > a))} of {n})"
    )


if __name__ == "__main__":
    main()

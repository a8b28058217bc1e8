"""Speed of ``chainshape.contour.extract_chains`` against skan's skeleton summary.

One synthetic confocal stack, 512 x 512 x 60 voxels of 0.2 x 0.2 x 0.5 um (x, y, z) with about
20 chains of 1.48 um beads (straight, buckled, S-shaped, hairpins; Poisson noise), is processed
by

* ours: the whole ``extract_chains`` step (background, segmentation, sub-voxel centre lines,
  bead location, measures);
* peer: ``skan.summarize(skan.Skeleton(skeletonize(mask)))`` on the full-resolution foreground
  mask of the same stack (hysteresis with our segmentation's thresholds; the ratio is printed
  without and with the time of our segmentation step);

each run ``--repeat`` times, alternating (best wall-clock and best CPU time reported; skan's numba
compilation is done before timing). Also printed: how well ours found the chains.

Run: ``python benchmarks/bench_contour.py`` (``--quick`` for a 256 x 256 x 30 stack;
``--accuracy`` for the accuracy table of single chains in the issue note; ``--skimage`` for the
comparison of our hand-written hysteresis labelling and bead maxima with scikit-image's
``apply_hysteresis_threshold`` / ``measure.label`` / ``feature.peak_local_max`` on the same
smoothed stack: time, ratio, and how many voxels / peaks differ).
"""

from __future__ import annotations

import argparse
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="a 256 x 256 x 30 stack, 6 chains")
    ap.add_argument(
        "--skimage",
        action="store_true",
        help="compare our hysteresis labelling and bead maxima with scikit-image's",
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
    from scipy import ndimage as ndi
    from skimage.filters import apply_hysteresis_threshold
    from skimage.morphology import skeletonize

    from chainshape.contour import extract_chains, microscopy
    from chainshape.contour.segment import segment

    vox = (0.5, 0.2, 0.2)
    shape = (30, 256, 256) if args.quick else (60, 512, 512)
    n_want = 6 if args.quick else 20
    box = (shape[2] * vox[2], shape[1] * vox[1], shape[0] * vox[0])
    chains = microscopy.random_chain_field(n_want, box_um=box, seed=1)
    t0 = time.perf_counter()
    stack = microscopy.render_stack(chains, shape=shape, voxel_um=vox, seed=2)
    t_render = time.perf_counter() - t0
    print(
        f"stack {shape[::-1]} (x, y, z) voxels, {len(chains)} chains, "
        f"{sum(c.n_beads for c in chains)} beads; rendered in {t_render:.2f} s"
    )
    if args.skimage:
        skimage_comparison(stack, vox, 1.48, max(args.repeat, 3))
        return

    # skan's input: the foreground at full resolution, hysteresis-thresholded with the
    # thresholds of our segmentation (our own mask is binned 2 x 2 for stacks this fine)
    seg = segment(stack, voxel_um=vox, bead_diameter_um=1.48)
    sm = ndi.gaussian_filter(
        seg.residual,
        (0.12 * 1.48 / vox[0], 0.12 * 1.48 / vox[1], 0.12 * 1.48 / vox[2]),
        truncate=3.0,
    )
    mask = apply_hysteresis_threshold(sm, *seg.thresholds)
    del sm
    # warm-up: skan compiles numba kernels on first use; ours has none (not counted either way)
    warm = np.zeros((5, 20, 20), dtype=bool)
    warm[2, 10, 3:17] = True
    warm[2, 3:17, 10] = True
    skan.summarize(skan.Skeleton(skeletonize(warm)), separator="_")

    best = {k: [np.inf, np.inf] for k in ("ours", "skan", "seg")}  # [wall s, CPU s]
    for _ in range(args.repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        res = extract_chains(stack, bead_diameter_um=1.48, voxel_um=vox, field_direction=90)
        w1, c1 = time.perf_counter(), time.process_time()
        summary = skan.summarize(skan.Skeleton(skeletonize(mask)), separator="_")
        w2, c2 = time.perf_counter(), time.process_time()
        segment(stack, voxel_um=vox, bead_diameter_um=1.48)
        w3, c3 = time.perf_counter(), time.process_time()
        for key, w, c in (
            ("ours", w1 - w0, c1 - c0),
            ("skan", w2 - w1, c2 - c1),
            ("seg", w3 - w2, c3 - c2),
        ):
            best[key][0] = min(best[key][0], w)
            best[key][1] = min(best[key][1], c)
    best_ours, best_skan = best["ours"][0], best["skan"][0]
    seg_wall, seg_cpu = best["seg"]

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
    print(f"skan: {len(summary)} skeleton branches")
    print(
        f"seconds per stack (best of {args.repeat}, wall / CPU): "
        f"ours {best['ours'][0]:.2f} / {best['ours'][1]:.2f} s, "
        f"skan skeleton summary {best['skan'][0]:.2f} / {best['skan'][1]:.2f} s"
    )
    print(
        f"ratio ours / skan = {best_ours / best_skan:.2f} (wall), "
        f"{best['ours'][1] / best['skan'][1]:.2f} (CPU)"
    )
    # skan needs a mask: the same comparison with our segmentation step in front of skan
    print(
        f"ratio ours / (segmentation + skan) = {best_ours / (seg_wall + best_skan):.2f} (wall), "
        f"{best['ours'][1] / (seg_cpu + best['skan'][1]):.2f} (CPU); segmentation alone "
        f"{seg_wall:.2f} / {seg_cpu:.2f} s"
    )


if __name__ == "__main__":
    main()

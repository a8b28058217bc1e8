"""Numba kernels of our Crocker-Grier linker (``microrheo.track``, ``link_engine="fast"``).

Private module; array-only signatures. One call of :func:`link_step` links the features of one
frame (the destinations) to the sources (the previous frame's features and the remembered ones)
by the method of Crocker & Grier (1996, doi:10.1006/jcis.1996.0217) as trackpy 0.7 states it:

1. :func:`candidate_links` - for each destination, in order, its nearest sources (at most
   ``max_neighbors``) with squared distance below the squared search bound;
2. the candidate links split the features into subnetworks (connected components); a
   subnetwork is numbered by its last destination, and subnetworks are solved in that order;
3. a subnetwork of one source and one destination links them; one destination alone starts a
   new trajectory; any other is solved exactly by a depth-first branch-and-bound search for the
   assignment of smallest total cost, a link costing its squared distance and a source left
   unlinked the squared search range (:func:`assign_first_best` for small subnetworks,
   :func:`assign_last_best` for larger ones: trackpy's two linkers, which resolve equal costs
   differently);
4. the destinations no source claimed start new trajectories, in order.

The distances are taken as trackpy takes them from SciPy's k-d tree (squared distance summed
over the axes in order, its square root squared again as the cost), so that the comparisons
come out the same. The pure Python references are in ``tests/microrheo/test_link_kernels.py``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: status codes of :func:`link_step`
OK, OVERSIZE_SUBNET, OVERSIZE_CANDIDATES = 0, 1, 2


@njit(cache=True, nogil=True)
def _cell_of(p, lo, cell, n_cells):
    """Grid cell of one point along the three axes (clamped to the grid)."""
    c = np.empty(3, np.int64)
    for a in range(3):
        k = np.int64(np.floor((p[a] - lo[a]) / cell))
        c[a] = min(max(k, 0), n_cells[a] - 1)
    return c


@njit(cache=True, nogil=True)
def candidate_links(src, dst, bound2, max_neighbors):
    """The candidate links: each destination's nearest sources closer than the search bound.

    Parameters
    ----------
    src : (ns, 3) float64
        Source positions (already scaled to an isotropic search; unused axes 0).
    dst : (nd, 3) float64
        Destination positions, same space.
    bound2 : float
        Squared search bound: a link needs ``d2 < bound2``, ``d2`` the squared distance
        summed over the axes in order.
    max_neighbors : int
        At most this many sources per destination: the first by (distance, source index).

    Returns
    -------
    start : (nd + 1,) int64
        Links of destination ``i`` are ``start[i]:start[i + 1]`` of the next two arrays.
    link_src : (n_links,) int64
        Source index of each link, nearest first within a destination.
    link_dist : (n_links,) float64
        Distance of each link (square root of ``d2``).
    """
    ns = src.shape[0]
    nd = dst.shape[0]
    start = np.zeros(nd + 1, np.int64)
    if ns == 0 or nd == 0:
        return start, np.empty(0, np.int64), np.empty(0, np.float64)
    # a grid of cells at least the search bound wide: the sources within the bound of a point
    # are in its cell or the adjacent ones
    bound = np.sqrt(bound2)
    lo = np.empty(3)
    hi = np.empty(3)
    for a in range(3):
        lo[a] = src[:, a].min()
        hi[a] = src[:, a].max()
    cell = bound
    while True:
        total = 1
        n_cells = np.empty(3, np.int64)
        for a in range(3):
            n_cells[a] = np.int64((hi[a] - lo[a]) / cell) + 1
            total *= n_cells[a]
        if total <= 4 * ns + 64:
            break
        cell *= 2.0  # sparse sources over a large field: fewer, larger cells
    cell_id = np.empty(ns, np.int64)
    count = np.zeros(total + 1, np.int64)
    for j in range(ns):
        c = _cell_of(src[j], lo, cell, n_cells)
        cell_id[j] = (c[0] * n_cells[1] + c[1]) * n_cells[2] + c[2]
        count[cell_id[j] + 1] += 1
    for k in range(total):
        count[k + 1] += count[k]
    order = np.empty(ns, np.int64)
    fill = count[:-1].copy()
    for j in range(ns):
        order[fill[cell_id[j]]] = j
        fill[cell_id[j]] += 1

    best_d2 = np.empty(max_neighbors)
    best_j = np.empty(max_neighbors, np.int64)
    out_src = np.empty(nd * max_neighbors, np.int64)
    out_dist = np.empty(nd * max_neighbors)
    n_out = 0
    for i in range(nd):
        q = dst[i]
        c = np.empty(3, np.int64)
        for a in range(3):
            c[a] = np.int64(np.floor((q[a] - lo[a]) / cell))
        n_best = 0
        for cz in range(max(c[0] - 1, 0), min(c[0] + 2, n_cells[0])):
            for cy in range(max(c[1] - 1, 0), min(c[1] + 2, n_cells[1])):
                for cx in range(max(c[2] - 1, 0), min(c[2] + 2, n_cells[2])):
                    k = (cz * n_cells[1] + cy) * n_cells[2] + cx
                    for m in range(count[k], count[k + 1]):
                        j = order[m]
                        d2 = 0.0
                        for a in range(3):
                            t = src[j, a] - q[a]
                            d2 += t * t
                        if not d2 < bound2:
                            continue
                        if n_best == max_neighbors:
                            w = n_best - 1
                            if not (d2 < best_d2[w] or (d2 == best_d2[w] and j < best_j[w])):
                                continue
                            n_best -= 1  # the farthest kept one gives way
                        # insertion, nearest first (equal distances: lower source index first)
                        p = n_best
                        while p > 0 and (
                            best_d2[p - 1] > d2 or (best_d2[p - 1] == d2 and best_j[p - 1] > j)
                        ):
                            best_d2[p] = best_d2[p - 1]
                            best_j[p] = best_j[p - 1]
                            p -= 1
                        best_d2[p] = d2
                        best_j[p] = j
                        n_best += 1
        for p in range(n_best):
            out_src[n_out] = best_j[p]
            out_dist[n_out] = np.sqrt(best_d2[p])
            n_out += 1
        start[i + 1] = n_out
    return start, out_src[:n_out].copy(), out_dist[:n_out].copy()


@njit(cache=True, nogil=True)
def assign_first_best(n_cand, cand, cost, n_dest, best):
    """Smallest-cost assignment of a subnetwork; of equal costs the first one found is kept.

    A depth-first search over the sources in the given order, each trying its candidates in
    the given order (nearest first, the null link last); a branch is abandoned as soon as its
    running cost exceeds the best complete one. The running cost is kept as one sum that each
    step adds to and subtracts from (trackpy's recursive linker).

    Parameters
    ----------
    n_cand : (n,) int64
        Candidates of each source, the null link included (last).
    cand : (n, m) int64
        Destination (0 .. n_dest - 1) of each candidate; -1 is the null link (unlinked).
    cost : (n, m) float64
        Cost of each candidate: squared distance; the null link the squared search range.
    n_dest : int
        Destinations in the subnetwork.
    best : (n,) int64
        Output: the chosen candidate's destination per source (-1: unlinked).

    Returns
    -------
    float
        The smallest total cost.
    """
    n = n_cand.shape[0]
    k = np.zeros(n, np.int64)
    choice = np.empty(n, np.int64)
    taken = np.zeros(n_dest, np.bool_)
    cur = 0.0
    best_sum = np.inf
    j = 0
    while True:
        up = True
        while k[j] < n_cand[j]:
            c = cand[j, k[j]]
            d2 = cost[j, k[j]]
            tmp = cur + d2
            if tmp > best_sum:
                break  # the rest of this source's candidates cost more
            if c >= 0 and taken[c]:
                k[j] += 1
                continue
            choice[j] = c
            if c >= 0:
                taken[c] = True
            cur = tmp
            if j + 1 == n:
                if cur < best_sum:
                    best_sum = cur
                    best[:] = choice
                cur -= d2
                if c >= 0:
                    taken[c] = False
                k[j] += 1
                continue
            j += 1
            k[j] = 0
            up = False
            break
        if not up:
            continue
        if j == 0:
            return best_sum
        j -= 1
        c = choice[j]
        cur -= cost[j, k[j]]
        if c >= 0:
            taken[c] = False
        k[j] += 1


@njit(cache=True, nogil=True)
def assign_last_best(n_cand, cand, cost, n_dest, best):
    """Smallest-cost assignment of a subnetwork; of equal costs the last one found is kept.

    The same search as :func:`assign_first_best` with trackpy's numba linker's bookkeeping:
    the running cost of each depth is stored (not added and subtracted), a complete assignment
    replaces the best one when it costs no more, and the search then backs up a level at once.
    Arguments and result as :func:`assign_first_best`.
    """
    n = n_cand.shape[0]
    k = np.zeros(n, np.int64)
    choice = np.empty(n, np.int64)
    sums = np.zeros(n)
    taken = np.zeros(n_dest, np.bool_)  # destinations chosen by the sources above depth j
    best_sum = 1.0e23
    j = 0
    while True:
        down = False
        while k[j] < n_cand[j]:
            tmp = sums[j] + cost[j, k[j]]
            if tmp > best_sum:
                break
            c = cand[j, k[j]]
            if c >= 0 and taken[c]:
                k[j] += 1
                continue
            choice[j] = c
            if j + 1 == n:
                best_sum = tmp
                best[:] = choice
                break
            if c >= 0:
                taken[c] = True
            j += 1
            sums[j] = tmp
            k[j] = 0
            down = True
            break
        if down:
            continue
        if j == 0:
            return best_sum
        j -= 1
        if choice[j] >= 0:
            taken[choice[j]] = False
        k[j] += 1


@njit(cache=True, nogil=True)
def _solve_subnet(srcs, dsts, local, start, link_src, link_dist, null_cost, max_size, max_cands,
                  dst_src):  # fmt: skip
    """Solve one subnetwork (sources ``srcs``, destinations ``dsts``, both ascending).

    ``local`` is a work array over all sources. Writes the linked source of each destination
    into ``dst_src`` (left -1 where unclaimed).
    Returns (status, detail): OK, or OVERSIZE_SUBNET (detail: sources) or OVERSIZE_CANDIDATES
    (detail: candidates of one source, the null link included).
    """
    n = srcs.shape[0]
    nd = dsts.shape[0]
    for a in range(n):
        local[srcs[a]] = a
    n_real = np.zeros(n, np.int64)
    for b in range(nd):
        i = dsts[b]
        for m in range(start[i], start[i + 1]):
            n_real[local[link_src[m]]] += 1
    width = n_real.max() + 1
    cand = np.full((n, width), -1, np.int64)
    dist = np.empty((n, width))
    n_cand = np.zeros(n, np.int64)
    for b in range(nd):  # destinations in order: equal distances keep destination order
        i = dsts[b]
        for m in range(start[i], start[i + 1]):
            a = local[link_src[m]]
            d = link_dist[m]
            p = n_cand[a]
            while p > 0 and dist[a, p - 1] > d:
                cand[a, p] = cand[a, p - 1]
                dist[a, p] = dist[a, p - 1]
                p -= 1
            cand[a, p] = b
            dist[a, p] = d
            n_cand[a] += 1
    cost = np.empty((n, width))
    for a in range(n):
        for p in range(n_cand[a]):
            cost[a, p] = dist[a, p] * dist[a, p]
        cand[a, n_cand[a]] = -1  # the null link, last
        cost[a, n_cand[a]] = null_cost
        n_cand[a] += 1
    choice = np.full(n, -1, np.int64)
    if nd == 1 or n == 1 or (nd <= 3 and n <= 3):
        # small subnetworks: sources by number of candidates (stable)
        order = np.argsort(n_cand, kind="mergesort")
        assign_first_best(n_cand[order], cand[order], cost[order], nd, choice)
        for a in range(n):
            if choice[a] >= 0:
                dst_src[dsts[choice[a]]] = srcs[order[a]]
        return OK, 0
    if n > max_size:
        return OVERSIZE_SUBNET, n
    for a in range(n):
        if n_cand[a] > max_cands:
            return OVERSIZE_CANDIDATES, n_cand[a]
    assign_last_best(n_cand, cand, cost, nd, choice)
    for a in range(n):
        if choice[a] >= 0:
            dst_src[dsts[choice[a]]] = srcs[a]
    return OK, 0


@njit(cache=True, nogil=True)
def _find(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@njit(cache=True, nogil=True)
def link_step(src, src_ids, dst, bound2, null_cost, next_id, max_neighbors, max_size, max_cands):
    """Link one frame: the trajectory id of every destination.

    Parameters
    ----------
    src : (ns, 3) float64
        Source positions (scaled to an isotropic search; unused axes 0).
    src_ids : (ns,) int64
        Trajectory id of each source.
    dst : (nd, 3) float64
        Positions of this frame's features, same space.
    bound2 : float
        Squared search bound of a candidate link (see :func:`candidate_links`).
    null_cost : float
        Cost of leaving a source unlinked (the squared search range).
    next_id : int
        Id of the next new trajectory.
    max_neighbors : int
        Candidate sources kept per destination.
    max_size, max_cands : int
        Largest subnetwork (sources) and most candidates of one source (null link included)
        solved by the search for larger subnetworks; beyond them the status says which.

    Returns
    -------
    dst_ids : (nd,) int64
        Trajectory id of each destination (new ids from ``next_id`` on, in order).
    src_linked : (ns,) bool
        Whether each source was linked.
    next_id : int
        Id of the next new trajectory after this frame.
    status, detail : int
        OK (0), or OVERSIZE_SUBNET / OVERSIZE_CANDIDATES with the offending size.
    """
    ns = src.shape[0]
    nd = dst.shape[0]
    dst_ids = np.full(nd, -1, np.int64)
    src_linked = np.zeros(ns, np.bool_)
    start, link_src, link_dist = candidate_links(src, dst, bound2, max_neighbors)
    # connected components over sources (0 .. ns-1) and destinations (ns .. ns+nd-1)
    parent = np.arange(ns + nd)
    for i in range(nd):
        for m in range(start[i], start[i + 1]):
            r1 = _find(parent, ns + i)
            r2 = _find(parent, link_src[m])
            if r1 != r2:
                parent[r1] = r2
    root = np.empty(ns + nd, np.int64)
    for x in range(ns + nd):
        root[x] = _find(parent, x)
    # a component is numbered by its last destination: solved when that one comes
    last = np.full(ns + nd, -1, np.int64)
    for i in range(nd):
        last[root[ns + i]] = i
    # members of each component, ascending (counting sort by root)
    n_src = np.zeros(ns + nd + 1, np.int64)
    n_dst = np.zeros(ns + nd + 1, np.int64)
    for j in range(ns):
        n_src[root[j] + 1] += 1
    for i in range(nd):
        n_dst[root[ns + i] + 1] += 1
    for x in range(ns + nd):
        n_src[x + 1] += n_src[x]
        n_dst[x + 1] += n_dst[x]
    srcs_by = np.empty(ns, np.int64)
    dsts_by = np.empty(nd, np.int64)
    f_src = n_src[:-1].copy()
    f_dst = n_dst[:-1].copy()
    for j in range(ns):
        srcs_by[f_src[root[j]]] = j
        f_src[root[j]] += 1
    for i in range(nd):
        dsts_by[f_dst[root[ns + i]]] = i
        f_dst[root[ns + i]] += 1
    dst_src = np.full(nd, -1, np.int64)
    local = np.empty(ns, np.int64)
    for i in range(nd):
        r = root[ns + i]
        if last[r] != i:
            continue
        srcs = srcs_by[n_src[r] : n_src[r + 1]]
        dsts = dsts_by[n_dst[r] : n_dst[r + 1]]
        if srcs.shape[0] == 1 and dsts.shape[0] == 1:
            dst_src[i] = srcs[0]
        elif srcs.shape[0] > 0:
            status, detail = _solve_subnet(
                srcs, dsts, local, start, link_src, link_dist, null_cost, max_size, max_cands,
                dst_src,
            )  # fmt: skip
            if status != OK:
                return dst_ids, src_linked, next_id, status, detail
        for b in range(dsts.shape[0]):
            d = dsts[b]
            if dst_src[d] >= 0:
                dst_ids[d] = src_ids[dst_src[d]]
                src_linked[dst_src[d]] = True
            else:
                dst_ids[d] = next_id
                next_id += 1
    return dst_ids, src_linked, next_id, OK, 0

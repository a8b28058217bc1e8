"""Each numba kernel of our linker against a brute-force Python reference written here.

The references enumerate: every source-destination pair for the candidate links, every
assignment of a subnetwork for the optimum, every memory entry for the remembered sources.
Ties are made on purpose (integer coordinates and costs, where every sum is exact), so the tie
rules the kernels document are checked, not only the optimum. Outputs are integers (indices,
ids) or distances computed by the same operations: they must agree exactly.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from microrheo import _link_kernels as K
from microrheo._link_fast import MAX_CANDIDATES, MAX_NEIGHBORS, MAX_SUBNET_SIZE, FastLinker

# --------------------------------------------------------------------------- references


def ref_candidates(src, dst, bound2, max_neighbors):
    """Per destination: [(source, distance)] of the nearest sources with d2 < bound2."""
    out = []
    for q in dst:
        found = []
        for j, p in enumerate(src):
            d2 = 0.0
            for a in range(3):
                d2 += (p[a] - q[a]) * (p[a] - q[a])
            if d2 < bound2:
                found.append((d2, j))
        found.sort()
        out.append([(j, float(np.sqrt(d2))) for d2, j in found[:max_neighbors]])
    return out


def ref_assign(cands, n_dest, last_wins):
    """Brute-force optimum of one subnetwork; ``cands[a]`` = [(dest or -1, cost)] in order.

    ``last_wins`` False: the first assignment (in the search's lexicographic order) of least
    cost; True: as trackpy's numba linker, for each choice of all sources but the last, the
    last source's first feasible candidate, and the last such assignment of least cost.
    """
    best, best_sum = None, np.inf

    def choices(sources):
        """(destinations, cost summed left to right) of every feasible choice, in order."""
        for ks in itertools.product(*[range(len(c)) for c in sources]):
            choice = [sources[a][k][0] for a, k in enumerate(ks)]
            used = [c for c in choice if c >= 0]
            if len(used) == len(set(used)):
                s = 0.0
                for a, k in enumerate(ks):
                    s += sources[a][k][1]
                yield choice, s

    if not last_wins:
        for choice, s in choices(cands):
            if s < best_sum:
                best, best_sum = choice, s
        return best, best_sum
    for prefix, s in choices(cands[:-1]):
        for c, cost in cands[-1]:
            if c < 0 or c not in prefix:
                if s + cost <= best_sum:
                    best, best_sum = [*prefix, c], s + cost
                break
    return best, best_sum


def ref_link_step(src, src_ids, dst, bound2, null_cost, next_id):
    """One frame linked by the method the kernels implement, written plainly."""
    ns, nd = len(src), len(dst)
    links = ref_candidates(src, dst, bound2, MAX_NEIGHBORS)
    # components by breadth-first search over the candidate links
    adj = {("d", i): [("s", j) for j, _ in links[i]] for i in range(nd)}
    for i in range(nd):
        for j, _ in links[i]:
            adj.setdefault(("s", j), []).append(("d", i))
    comp = {}
    for i in range(nd):
        if ("d", i) in comp:
            continue
        todo, seen = [("d", i)], {("d", i)}
        while todo:
            x = todo.pop()
            for y in adj.get(x, []):
                if y not in seen:
                    seen.add(y)
                    todo.append(y)
        for x in seen:
            comp[x] = i
    groups = {}
    for (kind, idx), c in comp.items():
        groups.setdefault(c, ([], []))[0 if kind == "s" else 1].append(idx)
    ids = np.full(nd, -1, np.int64)
    linked = np.zeros(ns, bool)
    for key in sorted(groups, key=lambda c: max(groups[c][1])):  # by last destination
        srcs, dsts = sorted(groups[key][0]), sorted(groups[key][1])
        claim = {}
        if len(srcs) == 1 and len(dsts) == 1:
            claim[dsts[0]] = srcs[0]
        elif srcs:
            cands = []
            for j in srcs:
                c = [(b, d) for b, i in enumerate(dsts) for jj, d in links[i] if jj == j]
                c.sort(key=lambda t: t[1])  # stable: destination order for equal distances
                cands.append([(b, d * d) for b, d in c] + [(-1, null_cost)])
            small = len(dsts) == 1 or len(srcs) == 1 or (len(dsts) <= 3 and len(srcs) <= 3)
            if not small and (len(srcs) > MAX_SUBNET_SIZE or max(map(len, cands)) > MAX_CANDIDATES):
                raise OverflowError
            order = sorted(range(len(srcs)), key=lambda a: len(cands[a])) if small else None
            if small:
                choice, _ = ref_assign([cands[a] for a in order], len(dsts), False)
                choice = dict(zip(order, choice, strict=True))
            else:
                choice = dict(enumerate(ref_assign(cands, len(dsts), True)[0]))
            for a, b in choice.items():
                if b >= 0:
                    claim[dsts[b]] = srcs[a]
        for i in dsts:
            if i in claim:
                ids[i] = src_ids[claim[i]]
                linked[claim[i]] = True
            else:
                ids[i] = next_id
                next_id += 1
    return ids, linked, next_id


class RefLinker:
    """trackpy's memory bookkeeping, written as its documentation states it, on sets."""

    def __init__(self, search_range, memory):
        self.r = float(search_range)
        self.memory = memory
        self.prev = None
        self.mem = []  # [position, id, steps left]

    def link(self, pos):
        x = np.zeros((len(pos), 3))
        x[:, 3 - pos.shape[1] :] = pos
        if self.prev is None:
            self.next_id = len(x)
            self.prev = (x, np.arange(len(x)))
            return self.prev[1]
        src = np.concatenate([self.prev[0], np.array([m[0] for m in self.mem]).reshape(-1, 3)])
        src_ids = np.concatenate([self.prev[1], np.array([m[1] for m in self.mem], np.int64)])
        bound = self.r + 1e-7
        ids, linked, self.next_id = ref_link_step(
            src, src_ids, x, bound * bound, self.r * self.r, self.next_id
        )
        n_prev = len(self.prev[0])
        kept = [
            [m[0], m[1], m[2] - 1]
            for m, ok in zip(self.mem, linked[n_prev:], strict=True)
            if not ok and m[2] > 1
        ]
        new = [[src[j], src_ids[j], self.memory] for j in range(n_prev) if not linked[j]]
        self.mem = kept + (new if self.memory else [])
        self.prev = (x, ids)
        return ids


# --------------------------------------------------------------------------- kernels


@pytest.mark.parametrize("ndim", [2, 3])
def test_candidate_links_equal_brute_force(ndim):
    rng = np.random.default_rng(20 + ndim)
    for case in range(30):
        ns, nd = rng.integers(0, 60, 2)
        box = [5.0, 40.0, 1e4][case % 3]  # dense (the nearest-10 cut), ordinary, sparse grid
        src = np.zeros((ns, 3))
        dst = np.zeros((nd, 3))
        src[:, 3 - ndim :] = rng.uniform(0, box, (ns, ndim))
        dst[:, 3 - ndim :] = rng.uniform(-2, box + 2, (nd, ndim))
        if case % 5 == 0 and ns:  # integer positions: equal distances
            src, dst = np.round(src), np.round(dst)
        bound2 = (2.5 + 1e-7) ** 2
        start, link_src, link_dist = K.candidate_links(src, dst, bound2, MAX_NEIGHBORS)
        ref = ref_candidates(src, dst, bound2, MAX_NEIGHBORS)
        assert start[-1] == sum(map(len, ref))
        for i in range(nd):
            sl = slice(start[i], start[i + 1])
            got = list(zip(link_src[sl], link_dist[sl], strict=True))
            assert got == ref[i], (case, i)


def _random_subnet(rng, n, n_dest, integer):
    """Candidate lists (nearest first, null last) of ``n`` sources over ``n_dest`` dests."""
    null = 9.0 if integer else 1.0
    cands = []
    for _ in range(n):
        k = int(rng.integers(0, n_dest + 1))
        dests = rng.choice(n_dest, size=k, replace=False)
        costs = rng.integers(0, 9, k).astype(float) if integer else rng.uniform(0, 1, k)
        order = np.argsort(costs, kind="stable")
        cands.append([(int(dests[o]), float(costs[o])) for o in order] + [(-1, null)])
    return cands


def _arrays(cands):
    width = max(map(len, cands))
    cand = np.full((len(cands), width), -1, np.int64)
    cost = np.zeros((len(cands), width))
    for a, c in enumerate(cands):
        cand[a, : len(c)] = [d for d, _ in c]
        cost[a, : len(c)] = [x for _, x in c]
    return np.array([len(c) for c in cands], np.int64), cand, cost


@pytest.mark.parametrize("last_wins", [False, True])
def test_assignment_search_equals_brute_force_with_ties(last_wins):
    kernel = K.assign_last_best if last_wins else K.assign_first_best
    rng = np.random.default_rng(31 + last_wins)
    n_tied = 0
    for case in range(300):
        n = int(rng.integers(1, 6))
        n_dest = int(rng.integers(1, 6))
        integer = case % 2 == 0  # integer costs: exact sums, many equal-cost assignments
        cands = _random_subnet(rng, n, n_dest, integer)
        want, want_sum = ref_assign(cands, n_dest, last_wins)
        best = np.full(n, -7, np.int64)
        got_sum = kernel(*_arrays(cands), n_dest, best)
        if integer:
            assert got_sum == want_sum, case
        else:  # the running sum is added to and subtracted from at every step of the search
            # (trackpy's arithmetic): rounding of a few thousand operations on values <= 5
            assert got_sum == pytest.approx(want_sum, rel=1e-12, abs=1e-12), case
        assert best.tolist() == want, case
        firsts = ref_assign(cands, n_dest, not last_wins)[0]
        n_tied += firsts != want
    assert n_tied > 10  # the two tie rules were told apart in some cases


def test_link_step_equals_reference():
    rng = np.random.default_rng(41)
    for case in range(150):
        ndim = 2 + case % 2
        ns, nd = rng.integers(0, 25, 2)
        src = np.zeros((ns, 3))
        src[:, 3 - ndim :] = rng.uniform(0, 12, (ns, ndim))
        dst = np.zeros((nd, 3))
        dst[:, 3 - ndim :] = rng.uniform(0, 12, (nd, ndim))
        if case % 3 == 0:
            src, dst = np.round(src), np.round(dst)  # equal distances and costs
        src_ids = rng.permutation(1000)[:ns].astype(np.int64)
        r = 2.0
        args = (src, src_ids, dst, (r + 1e-7) ** 2, r * r, 1000)
        try:
            want = ref_link_step(*args)
        except OverflowError:
            status = K.link_step(*args, MAX_NEIGHBORS, MAX_SUBNET_SIZE, MAX_CANDIDATES)[3]
            assert status != K.OK
            continue
        ids, linked, next_id, status, _ = K.link_step(
            *args, MAX_NEIGHBORS, MAX_SUBNET_SIZE, MAX_CANDIDATES
        )
        assert status == K.OK
        assert_array_equal(ids, want[0])
        assert_array_equal(linked, want[1])
        assert next_id == want[2]


def test_oversize_subnetworks_are_refused():
    rng = np.random.default_rng(43)
    # 40 sources and 40 destinations within 1 px: one subnetwork of 40 > 30 sources
    src = np.zeros((40, 3))
    src[:, 1:] = rng.uniform(0, 1, (40, 2))
    dst = src + rng.normal(0, 0.05, src.shape) * [0, 1, 1]
    out = K.link_step(src, np.arange(40), dst, 4.0, 4.0, 40, MAX_NEIGHBORS, 30, 9)
    assert out[3] == K.OVERSIZE_SUBNET
    assert out[4] > 30
    # 10 sources, 10 destinations all within range: each source has 10 > 8 candidates
    out = K.link_step(src[:10], np.arange(10), dst[:10], 4.0, 4.0, 10, MAX_NEIGHBORS, 30, 9)
    assert out[3] == K.OVERSIZE_CANDIDATES
    assert out[4] == 11
    # three of them: a small subnetwork, solved whatever its candidates
    out = K.link_step(src[:3], np.arange(3), dst[:3], 4.0, 4.0, 3, MAX_NEIGHBORS, 30, 9)
    assert out[3] == K.OK
    assert sorted(out[0]) == [0, 1, 2]


@pytest.mark.parametrize("memory", [0, 1, 3])
def test_fast_linker_memory_equals_reference(memory):
    rng = np.random.default_rng(50 + memory)
    base = rng.uniform(0, 30, (40, 2))
    frames = []
    for _ in range(25):
        base = base + rng.normal(0, 0.4, base.shape)
        seen = base[rng.random(len(base)) > 0.3]  # features missing for 1-3 frames often
        frames.append(np.concatenate([seen, rng.uniform(0, 30, (3, 2))]))
    frames[7] = np.empty((0, 2))  # an empty frame counts as a frame of memory
    ours, ref = FastLinker(1.5, 2, memory), RefLinker(1.5, memory)
    n_remembered = 0
    for f in frames:
        assert_array_equal(ours.link(f), ref.link(f))
        n_remembered += len(ours.mem)
    assert (n_remembered > 0) == (memory > 0)


def test_kernels_release_the_gil():
    # the locate threads keep running while the calling thread links a frame
    for kernel in (K.link_step, K.candidate_links, K.assign_first_best, K.assign_last_best):
        assert kernel.targetoptions.get("nogil") is True

"""Our Crocker-Grier linker: trackpy's ``link_iter`` trajectories, one numba call per frame.

:class:`FastLinker` takes the positions of one frame at a time (as ``trackpy.link_iter`` does)
and returns the trajectory id of each feature. For a search range (one per axis allowed),
``memory`` and no adaptive search it gives the ids trackpy's linker gives with its defaults
(k-d tree neighbours, the hybrid subnetwork linker, no predictor): the same candidate links
(distance below the search range + 1e-7, at most 10 per feature), the same subnetworks, the same
optimal assignments and new ids in the same order (tests/microrheo/test_link_fast.py checks it
on bulk_water and synthetic videos). The kernels are in :mod:`microrheo._link_kernels`; they
run without the GIL, so the locate threads keep running while a frame is linked.
"""

from __future__ import annotations

import numpy as np

from labframe.kernel_cache import announce_compilation
from microrheo import _link_kernels as K

#: trackpy's ``Linker.MAX_SUB_NET_SIZE``: the most sources of a subnetwork it solves
MAX_SUBNET_SIZE = 30
#: trackpy's ``Linker.MAX_NEIGHBORS``: candidate sources kept per feature
MAX_NEIGHBORS = 10
#: trackpy's numba subnetwork linker takes at most this many candidates per source (the
#: "lost" candidate included)
MAX_CANDIDATES = 9
#: trackpy queries its k-d tree for neighbours closer than the search range plus this
SEARCH_SLACK = 1e-7


class SubnetOversize(Exception):
    """A subnetwork beyond what trackpy's linker solves (trackpy raises its
    ``SubnetOversizeException`` there)."""


class FastLinker:
    """Link frames one at a time into trajectories (trackpy's ``link_iter`` semantics).

    Parameters
    ----------
    search_range : float or sequence of float
        Largest displacement between frames, px, or one value per axis (in the order of the
        position columns); per-axis ranges scale the axes so that the search is a unit sphere,
        as trackpy does.
    ndim : {2, 3}
        Spatial dimensions of the positions.
    memory : int
        Frames a feature may vanish and keep its trajectory.
    """

    def __init__(self, search_range, ndim: int, memory: int = 0):
        announce_compilation(K, "linking")
        sr = np.atleast_1d(np.asarray(search_range, dtype=np.float64))
        if ndim not in (2, 3):
            raise ValueError(f"ndim {ndim}: positions must be 2D or 3D")
        if sr.size not in (1, ndim):
            raise ValueError(f"{sr.size} search ranges for {ndim}D positions")
        if np.all(sr == sr[0]):
            self.scale = None
            r = float(sr[0])
        else:  # a unit sphere in positions divided by the range per axis
            self.scale = sr.reshape(1, ndim)
            r = 1.0
        bound = r + SEARCH_SLACK
        self.bound2 = bound * bound
        self.null_cost = r * r
        self.ndim = int(ndim)
        self.memory = int(memory)
        self.step = -1
        self.next_id = 0
        empty = np.empty((0, 3))
        self.prev, self.prev_ids = empty, np.empty(0, np.int64)
        self.mem, self.mem_ids = empty, np.empty(0, np.int64)
        self.mem_last = np.empty(0, np.int64)  # last step at which a remembered one is a source

    def _space(self, pos) -> np.ndarray:
        pos = np.asarray(pos, dtype=np.float64).reshape(-1, self.ndim)
        if self.scale is not None:
            pos = pos / self.scale
        out = np.zeros((len(pos), 3))
        out[:, 3 - self.ndim :] = pos
        return out

    def link(self, pos) -> np.ndarray:
        """Trajectory ids (int64) of the features of the next frame.

        Parameters
        ----------
        pos : (n, ndim) array
            Positions, px, in the order of the search ranges; an empty frame is ``(0, ndim)``.

        Raises
        ------
        SubnetOversize
            A subnetwork larger than trackpy's linker solves.
        """
        x = self._space(pos)
        self.step += 1
        if self.step == 0:
            ids = np.arange(len(x), dtype=np.int64)
            self.next_id = len(x)
            self.prev, self.prev_ids = x, ids
            return ids
        keep = self.mem_last >= self.step
        mem, mem_ids, mem_last = self.mem[keep], self.mem_ids[keep], self.mem_last[keep]
        n_prev = len(self.prev)
        if len(mem):
            src = np.concatenate([self.prev, mem])
            src_ids = np.concatenate([self.prev_ids, mem_ids])
        else:
            src, src_ids = self.prev, self.prev_ids
        ids, linked, self.next_id, status, detail = K.link_step(
            src,
            src_ids,
            x,
            self.bound2,
            self.null_cost,
            self.next_id,
            MAX_NEIGHBORS,
            MAX_SUBNET_SIZE,
            MAX_CANDIDATES,
        )
        if status == K.OVERSIZE_SUBNET:
            raise SubnetOversize(f"a subnetwork of {detail} features (at most {MAX_SUBNET_SIZE})")
        if status == K.OVERSIZE_CANDIDATES:
            raise SubnetOversize(
                f"a feature with {detail - 1} candidate links (at most {MAX_CANDIDATES - 1})"
            )
        if self.memory > 0:
            lost = ~linked[:n_prev]
            still = ~linked[n_prev:]
            self.mem = np.concatenate([mem[still], self.prev[lost]])
            self.mem_ids = np.concatenate([mem_ids[still], self.prev_ids[lost]])
            self.mem_last = np.concatenate(
                [mem_last[still], np.full(int(lost.sum()), self.step + self.memory, np.int64)]
            )
        self.prev, self.prev_ids = x, ids
        return ids

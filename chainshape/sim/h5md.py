"""Trajectories and states in H5MD 1.1 (HDF5 via h5py).

Layout written by :class:`H5MDWriter`::

    /h5md                      attrs version = [1, 1]
      author                   attrs name
      creator                  attrs name = "softgel-toolkit chainshape.sim", version
    /particles/mesh            all mesh sites (free, fixed and virtual)
      box                      attrs dimension = 2, boundary = ["none", "none"]; edges (2,) L
      position/{step, time, value}       value (n_frames, n_sites, 2) float64, L
      velocity/{step, time, value}       (final state only) half-step velocities, L/tau
      species                  (n_sites,) int8: 0 free, 1 fixed, 2 virtual
    /particles/beads           the magnetic particles (rigid bodies)
      box, position/..., orientation/{step, time, value} (n_frames, n_bodies) rad
      chain, bead              (n_bodies,) int64
    /observables/field_angle/{step, time, value}   rad
    /parameters                attrs config (JSON), unit_system (JSON)

Lengths are in the simulation length unit L (``/parameters`` attribute ``length_unit_um``).
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from labframe.records import json_dumps, toolkit_version

__all__ = ["H5MDWriter", "read_h5md_positions"]


def _timeseries(group, name, shape, dtype, unit):
    g = group.require_group(name)
    if "value" not in g:
        g.create_dataset("step", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(256,))
        g.create_dataset("time", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(256,))
        g.create_dataset(
            "value",
            shape=(0, *shape),
            maxshape=(None, *shape),
            dtype=dtype,
            chunks=(1, *shape) if shape else (256,),
        )
        g["value"].attrs["unit"] = unit
        g["time"].attrs["unit"] = "tau"
    return g


def _append(g, step, time, value):
    n = g["step"].shape[0]
    for name in ("step", "time", "value"):
        g[name].resize(n + 1, axis=0)
    g["step"][n] = step
    g["time"][n] = time
    g["value"][n] = value


def _truncate(g, max_step):
    keep = int(np.searchsorted(g["step"][...], max_step, side="right"))
    for name in ("step", "time", "value"):
        g[name].resize(keep, axis=0)


class H5MDWriter:
    """Append frames of a :class:`~chainshape.sim.system.System` to an H5MD file.

    Parameters
    ----------
    path : Path
    system : System
        Fixes the sizes and the static data (species, chain ids).
    config_dict : dict
        Written as JSON into ``/parameters``.
    unit_system : dict
    truncate_after_step : int, optional
        On reopening an existing file (resume), drop frames after this step.
    """

    def __init__(self, path, system, config_dict, unit_system, *, truncate_after_step=None):
        self.path = Path(path)
        mode = "a" if truncate_after_step is not None and self.path.exists() else "w"
        self.f = h5py.File(self.path, mode)
        f = self.f
        if "h5md" not in f:
            h = f.create_group("h5md")
            h.attrs["version"] = np.array([1, 1], dtype=np.int32)
            h.create_group("author").attrs["name"] = "chainshape sim user"
            c = h.create_group("creator")
            c.attrs["name"] = "softgel-toolkit chainshape.sim"
            c.attrs["version"] = toolkit_version()
            p = f.create_group("parameters")
            p.attrs["config"] = json_dumps(config_dict)
            p.attrs["unit_system"] = json_dumps(unit_system)
            p.attrs["length_unit_um"] = float(system.length_unit_um)
        ns, nb = system.n_sites, system.n_bodies
        lo = system.positions.min(axis=0)
        hi = system.positions.max(axis=0)
        for name, n in (("mesh", ns), ("beads", nb)):
            g = f.require_group(f"particles/{name}")
            if "box" not in g:
                box = g.create_group("box")
                box.attrs["dimension"] = 2
                box.attrs["boundary"] = np.array([b"none", b"none"])
                box.create_dataset("edges", data=hi - lo)
                box.create_dataset("offset", data=lo)
            _timeseries(g, "position", (n, 2), np.float64, "L")
        if "species" not in f["particles/mesh"]:
            f["particles/mesh"].create_dataset("species", data=system.site_type)
            f["particles/beads"].create_dataset("chain", data=system.body_chain)
            f["particles/beads"].create_dataset("bead", data=system.body_bead)
        _timeseries(f["particles/beads"], "orientation", (nb,), np.float64, "rad")
        _timeseries(f.require_group("observables"), "field_angle", (), np.float64, "rad")
        if truncate_after_step is not None:
            for g in (
                f["particles/mesh/position"],
                f["particles/beads/position"],
                f["particles/beads/orientation"],
                f["observables/field_angle"],
            ):
                _truncate(g, truncate_after_step)

    def append(self, system, *, velocities=False):
        f, st, t = self.f, system.step, system.time
        _append(f["particles/mesh/position"], st, t, system.positions)
        _append(f["particles/beads/position"], st, t, system.body_positions)
        _append(f["particles/beads/orientation"], st, t, system.body_orientations)
        _append(f["observables/field_angle"], st, t, system.field_angle_rad)
        if velocities:
            _append(
                _timeseries(
                    f["particles/mesh"], "velocity", (system.n_sites, 2), np.float64, "L/tau"
                ),
                st,
                t,
                system.velocities,
            )
            _append(
                _timeseries(
                    f["particles/beads"], "velocity", (system.n_bodies, 2), np.float64, "L/tau"
                ),
                st,
                t,
                system.body_velocities,
            )
        f.flush()

    def close(self):
        self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_h5md_positions(path, group="mesh"):
    """(step, time, value) arrays of ``/particles/<group>/position``."""
    with h5py.File(path, "r") as f:
        g = f[f"particles/{group}/position"]
        return g["step"][...], g["time"][...], g["value"][...]


def read_parameters(path) -> dict:
    with h5py.File(path, "r") as f:
        return json.loads(f["parameters"].attrs["config"])

"""Trajectories and states in H5MD 1.1 (HDF5 via h5py), readable by MDAnalysis and pyh5md.

Layout written by :class:`H5MDWriter`::

    /h5md                      attrs version = [1, 1]
      author                   attrs name (the login name unless given), fixed-length strings
      creator                  attrs name = "softgel-toolkit chainshape.sim", version
      modules/units            attrs version = [1, 0], system = "SI" (H5MD units module)
    /particles/beads           the magnetic particles (rigid bodies); first group, so the one
                               MDAnalysis reads
      box                      attrs dimension = 3, boundary = ["none"] * 3
        edges/{step, time, value}        value (n_frames, 3) nm: the mesh's extent in x and y,
                                         0 along z (a flat system: the third axis is ignored)
      position/{step, time, value}       value (n_frames, n_bodies, 3) float64, nm (z = 0)
      orientation/{step, time, value}    (n_frames, n_bodies) rad, counter-clockwise from +x
      velocity/{step, time, value}       (final state only) half-step velocities, nm/tau: no
                                         unit attribute (tau has no lab value)
      chain, bead              (n_bodies,) int64
    /particles/mesh            all mesh sites (free, fixed and virtual): box, position, velocity
      species                  (n_sites,) int8: 0 free, 1 fixed, 2 virtual
    /observables/field_angle/{step, time, value}   rad
    /parameters                attrs config (JSON), unit_system (JSON), length_unit_um,
                               unit_note (how the units are stated)

Strings are fixed-length as H5MD 1.1 asks, except the ``unit`` attributes, which are
variable-length ASCII (see :func:`_unit`). Lengths are in nm (H5MD unit string ``nm``: the one
that both the H5MD units module and MDAnalysis read); the simulation's own length unit L is ``length_unit_um`` um, so
``x_nm = x_L * 1000 * length_unit_um``. Times are in the reduced unit tau, which has no lab value
(:mod:`chainshape.sim.units`): the ``time`` datasets carry no unit attribute, and the unit
system is stated in ``/parameters``. MDAnalysis therefore opens the files with
``convert_units=False`` (it asks for a time unit otherwise).
"""

from __future__ import annotations

import getpass
import json
from pathlib import Path

import h5py
import numpy as np

from labframe.records import json_dumps, toolkit_version

__all__ = ["H5MDWriter", "default_author", "read_h5md_positions"]

CREATOR = "softgel-toolkit chainshape.sim"
UNIT_NOTE = (
    "lengths in nm (1 L = 1000 * length_unit_um nm); time in tau = L sqrt(M / E), the reduced "
    "unit of chainshape.sim with no lab value (no unit attribute); energies in kT at "
    "temperature_K; see unit_system"
)


def default_author() -> str:
    """The login name of the user running the simulation ("unknown" where there is none)."""
    try:
        return getpass.getuser() or "unknown"
    except Exception:  # noqa: BLE001 - getuser raises OSError, KeyError, ... without a login
        return "unknown"


def _fixed_string(obj, name: str, text: str) -> None:
    """Attribute ``name`` as a scalar fixed-length string (H5MD asks for fixed length)."""
    data = str(text).encode("utf-8")
    ascii_only = all(b < 128 for b in data)
    dtype = h5py.string_dtype("ascii" if ascii_only else "utf-8", length=max(len(data), 1))
    obj.attrs.create(name, data=np.array(data, dtype=dtype), dtype=dtype)


def _unit(obj, unit: str) -> None:
    """The ``unit`` attribute: an ASCII string, variable-length. The units module asks for
    fixed length, but h5py returns fixed-length strings as bytes and MDAnalysis (2.11, whose
    own H5MD writer stores variable-length units) then rejects b'nm'; so this one deviates."""
    obj.attrs.create("unit", data=unit, dtype=h5py.string_dtype("ascii"))


def _timeseries(group, name, shape, dtype, unit):
    """A time-dependent H5MD element ``name`` (step, time, value); ``unit`` None: no unit."""
    g = group.require_group(name)
    if "value" not in g:
        g.create_dataset("step", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(256,))
        g.create_dataset("time", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(256,))
        g.create_dataset(
            "value",
            shape=(0, *shape),
            maxshape=(None, *shape),
            dtype=dtype,
            chunks=(1, *shape) if shape and all(shape) else None,
        )
        if unit is not None:
            _unit(g["value"], unit)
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


def _xyz(xy, scale: float) -> np.ndarray:
    """(n, 2) positions in L -> (n, 3) in nm with z = 0."""
    out = np.zeros((len(xy), 3))
    out[:, :2] = np.asarray(xy, dtype=np.float64) * scale
    return out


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
        :func:`chainshape.sim.units.unit_system` of the run, written into ``/parameters``.
    truncate_after_step : int, optional
        On reopening an existing file (resume), drop frames after this step.
    author : str, optional
        ``/h5md/author`` name (default :func:`default_author`, the login name).
    """

    GROUPS = ("beads", "mesh")

    def __init__(
        self, path, system, config_dict, unit_system, *, truncate_after_step=None, author=None
    ):
        self.path = Path(path)
        self.scale_nm = 1000.0 * float(system.length_unit_um)
        mode = "a" if truncate_after_step is not None and self.path.exists() else "w"
        self.f = h5py.File(self.path, mode)
        f = self.f
        if "h5md" not in f:
            h = f.create_group("h5md")
            h.attrs["version"] = np.array([1, 1], dtype=np.int32)
            _fixed_string(h.create_group("author"), "name", author or default_author())
            c = h.create_group("creator")
            _fixed_string(c, "name", CREATOR)
            _fixed_string(c, "version", toolkit_version())
            units = h.create_group("modules/units")
            units.attrs["version"] = np.array([1, 0], dtype=np.int32)
            _fixed_string(units, "system", "SI")
            p = f.create_group("parameters")
            # the config can exceed HDF5's 64 KiB limit for a fixed-length attribute
            p.attrs["config"] = json_dumps(config_dict)
            p.attrs["unit_system"] = json_dumps(unit_system)
            _fixed_string(p, "unit_note", UNIT_NOTE)
            p.attrs["length_unit_um"] = float(system.length_unit_um)
        ns, nb = system.n_sites, system.n_bodies
        lo = system.positions.min(axis=0)
        hi = system.positions.max(axis=0)
        self._edges = np.array([*(hi - lo) * self.scale_nm, 0.0])
        for name, n in (("beads", nb), ("mesh", ns)):
            g = f.require_group(f"particles/{name}")
            if "box" not in g:
                box = g.create_group("box")
                box.attrs["dimension"] = np.int32(3)
                box.attrs["boundary"] = np.array([b"none"] * 3, dtype="S4")
            _timeseries(g["box"], "edges", (3,), np.float64, "nm")
            _timeseries(g, "position", (n, 3), np.float64, "nm")
        if "species" not in f["particles/mesh"]:
            f["particles/mesh"].create_dataset("species", data=system.site_type)
            f["particles/beads"].create_dataset("chain", data=system.body_chain)
            f["particles/beads"].create_dataset("bead", data=system.body_bead)
        _timeseries(f["particles/beads"], "orientation", (nb,), np.float64, "rad")
        _timeseries(f.require_group("observables"), "field_angle", (), np.float64, "rad")
        if truncate_after_step is not None:
            for g in self._series():
                _truncate(g, truncate_after_step)

    def _series(self):
        f = self.f
        for name in self.GROUPS:
            yield f[f"particles/{name}/box/edges"]
            yield f[f"particles/{name}/position"]
        yield f["particles/beads/orientation"]
        yield f["observables/field_angle"]

    def append(self, system, *, velocities=False):
        f, st, t = self.f, system.step, system.time
        for name, xy in (("beads", system.body_positions), ("mesh", system.positions)):
            _append(f[f"particles/{name}/box/edges"], st, t, self._edges)
            _append(f[f"particles/{name}/position"], st, t, _xyz(xy, self.scale_nm))
        _append(f["particles/beads/orientation"], st, t, system.body_orientations)
        _append(f["observables/field_angle"], st, t, system.field_angle_rad)
        if velocities:
            for name, v, n in (
                ("beads", system.body_velocities, system.n_bodies),
                ("mesh", system.velocities, system.n_sites),
            ):
                # reduced velocities L/tau: tau has no lab value, so no unit attribute; the
                # lengths are still scaled to nm so that velocity and position agree
                g = _timeseries(f[f"particles/{name}"], "velocity", (n, 3), np.float64, None)
                _append(g, st, t, _xyz(v, self.scale_nm))
        f.flush()

    def close(self):
        self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_h5md_positions(path, group="mesh"):
    """(step, time, value) of ``/particles/<group>/position``; value (n_frames, n, 2) in L."""
    with h5py.File(path, "r") as f:
        g = f[f"particles/{group}/position"]
        scale = 1000.0 * float(f["parameters"].attrs["length_unit_um"])
        return g["step"][...], g["time"][...], g["value"][..., :2] / scale


def read_parameters(path) -> dict:
    with h5py.File(path, "r") as f:
        raw = f["parameters"].attrs["config"]
        return json.loads(raw.decode() if isinstance(raw, bytes) else raw)

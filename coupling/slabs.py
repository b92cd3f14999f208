"""Lagrangian slabs: the tube's beads tagged by depth once, followed by identity (SPEC §4.10).

The J closure a = J (c_max − c)(g − ∂p/∂z/(ρc)) needs a deficit c_max − c of ≈ 1e-3 and a
material acceleration a. On fixed bins both are buried: a bin's static packing differs from
its neighbours' by more than the deficit a release opens, and a = ∂v/∂t + v ∂v/∂z mixes two
noisy derivatives. DEM knows what the experiment did not — which bead is which — so when the
hook starts (the plugged bed at rest) the beads in the tube are cut into slabs of
``thickness_m`` by depth, and each slab keeps its own beads from then on:

- its centroid depth z_k and mean velocity v_k (volume-weighted, so v_k = dz_k/dt exactly):
  dv_k/dt is the material acceleration itself;
- the spacing of its neighbours' centroids, against the same spacing at rest, gives its own
  dilation — every slab carries its own static reference (validation/slabs.py);
- the total air force on its beads, exactly as LIGGGHTS applies it (Σ a_i − b_i v_z,i), and
  ∂p/∂z of the air at its centroid.

A bead leaves its slab for good once it enters the outlet cone or crosses the periodic
boundary (the recycling feed re-inserts it at the top); ``slab_count`` records how many beads
each slab still has, so the analysis uses a slab only while it is whole.

Written as ``slabs.npz`` (SPEC convention: depth down from the section top, downward
positive), keys in :meth:`SlabRecorder.write`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from continuum.files import atomic_save_npz

__all__ = ["SlabRecorder", "SLABS_FILE"]

SLABS_FILE = "slabs.npz"


class SlabRecorder:
    """Tags the tube's beads into slabs and records their centroids, velocities and air forces.

    Parameters
    ----------
    z_top_m : float
        LIGGGHTS height of the section top (depth 0), m.
    tube_depth_m : float
        Depth of the top of the outlet cone (the tube's bottom), m.
    thickness_m : float
        Slab thickness at tagging, m.
    """

    def __init__(self, z_top_m: float, tube_depth_m: float, thickness_m: float):
        self.z_top_m = float(z_top_m)
        self.tube_depth_m = float(tube_depth_m)
        self.n_slabs = max(1, int(round(self.tube_depth_m / float(thickness_m))))
        self.thickness_m = self.tube_depth_m / self.n_slabs
        self.slab_of_id = None
        self.image_of_id = None
        self.rows = {k: [] for k in ("time_s", "depth", "velocity", "force", "gradient",
                                     "count", "outlet_p")}

    def tag(self, engine, time_s: float, bin_depth_m, bin_fraction) -> None:
        """Cut the beads now in the tube into slabs by depth (the reference state)."""
        ids = np.asarray(engine.ids(), dtype=np.int64)
        depth = self.z_top_m - engine.positions()[:, 2]
        slab = np.floor(depth / self.thickness_m).astype(np.int64)
        slab[(depth < 0.0) | (depth >= self.tube_depth_m)] = -1
        n_id = int(ids.max()) + 1 if ids.size else 1
        if engine.comm is not None:
            n_id = _allreduce_max(engine, n_id)
        # id-indexed tables (every rank holds all ids: beads migrate between ranks)
        slab_plus_one = np.zeros(n_id)
        slab_plus_one[ids] = slab + 1
        image = np.zeros(n_id)
        image[ids] = engine.images()[:, 2]
        if engine.comm is not None:
            slab_plus_one = np.asarray(engine.allreduce_sum(slab_plus_one))
            image = np.asarray(engine.allreduce_sum(image))
        self.slab_of_id = np.rint(slab_plus_one).astype(np.int64) - 1
        self.image_of_id = np.rint(image).astype(np.int64)
        bead_volume = (4.0 / 3.0) * np.pi * engine.radii() ** 3
        volume = self._sums(engine, bead_volume, slab)
        mass = self._sums(engine, engine.masses(), slab)
        self.tag_time_s = float(time_s)
        self.volume_m3 = volume
        self.mass_kg = mass
        self.count_at_tag = np.rint(self._sums(engine, np.ones(slab.size), slab)).astype(np.int64)
        depth_sum = self._sums(engine, bead_volume * depth, slab)
        self.reference_depth_m = depth_sum / np.where(volume > 0, volume, 1.0)
        self.reference_fraction = np.interp(self.reference_depth_m, np.asarray(bin_depth_m),
                                            np.asarray(bin_fraction))

    def _sums(self, engine, weights, slab):
        keep = slab >= 0
        out = np.bincount(slab[keep], weights=np.asarray(weights, dtype=float)[keep],
                          minlength=self.n_slabs)[:self.n_slabs]
        if engine.comm is not None:
            out = np.asarray(engine.allreduce_sum(out), dtype=float)
        return out

    def sample(self, time_s, engine, bin_depth_m, gradient_pa_m, force_up_n,
               outlet_pressure_pa) -> None:
        """Record one sample.

        Parameters
        ----------
        bin_depth_m, gradient_pa_m : (nz,) arrays
            Bin centres (m) and ∂p/∂z there (Pa/m, z down): interpolated at each centroid.
        force_up_n : (nlocal,) array or None
            The air force LIGGGHTS applies to each local bead now, N, z up (None: not known).
        outlet_pressure_pa : float
            The imposed outlet pressure, Pa.
        """
        ids = np.asarray(engine.ids(), dtype=np.int64)
        x = engine.positions()
        depth = self.z_top_m - x[:, 2]
        # beads that entered the cone or wrapped through the periodic feed leave for good
        gone = (depth >= self.tube_depth_m) | (engine.images()[:, 2] != self.image_of_id[ids])
        if np.any(gone):
            self.slab_of_id[ids[gone]] = -1
        slab = self.slab_of_id[ids]
        vol = (4.0 / 3.0) * np.pi * engine.radii() ** 3
        keep = slab >= 0
        s = slab[keep]
        w = vol[keep]
        n = self.n_slabs
        parts = [np.bincount(s, weights=w, minlength=n),
                 np.bincount(s, weights=w * depth[keep], minlength=n),
                 np.bincount(s, weights=-w * engine.velocities()[keep, 2], minlength=n),
                 np.bincount(s, minlength=n).astype(float)]
        if force_up_n is not None:
            parts.append(np.bincount(s, weights=-np.asarray(force_up_n)[keep], minlength=n))
        stacked = np.concatenate([p[:n] for p in parts])
        if engine.comm is not None:
            stacked = np.asarray(engine.allreduce_sum(stacked), dtype=float)
        v_sum, zv, vv, count = (stacked[i * n:(i + 1) * n] for i in range(4))
        safe = np.where(v_sum > 0, v_sum, 1.0)
        centroid = np.where(v_sum > 0, zv / safe, np.nan)
        r = self.rows
        r["time_s"].append(float(time_s))
        r["depth"].append(centroid)
        r["velocity"].append(np.where(v_sum > 0, vv / safe, np.nan))
        r["count"].append(np.rint(count).astype(np.int64))
        r["force"].append(stacked[4 * n:5 * n] if force_up_n is not None else np.full(n, np.nan))
        r["gradient"].append(np.interp(np.nan_to_num(centroid), np.asarray(bin_depth_m),
                                       np.asarray(gradient_pa_m)))
        r["outlet_p"].append(float(outlet_pressure_pa))

    def write(self, run_dir, scalars) -> Path:
        """Write ``slabs.npz`` atomically; ``scalars`` adds scalar entries (p0_pa, …) and
        1-D ones (the times of every opening and closing)."""
        r = self.rows
        nt, n = len(r["time_s"]), self.n_slabs

        def stack(key, dtype=float):
            return np.array(r[key], dtype=dtype).reshape(nt, n)

        def held(key, start):
            """An emptied slab's entries hold its last value (``slab_count`` says it is no
            longer whole), so every array stays finite."""
            a = stack(key)
            for k in np.flatnonzero(~np.isfinite(a).all(axis=0)):
                col = a[:, k]
                good = np.isfinite(col)
                last = np.maximum.accumulate(np.where(good, np.arange(nt), -1))
                a[:, k] = np.where(last >= 0, col[np.maximum(last, 0)], start[k])
            return a

        arrays = {
            "time_s": np.array(r["time_s"], dtype=float),
            "tag_time_s": np.float64(self.tag_time_s),
            "slab_depth_m": held("depth", self.reference_depth_m),
            "slab_velocity_m_s": held("velocity", np.zeros(n)),
            "slab_air_force_n": stack("force"),
            "slab_pressure_gradient_pa_m": stack("gradient"),
            "slab_count": stack("count", np.int64),
            "slab_count_at_tag": self.count_at_tag,
            "slab_mass_kg": self.mass_kg, "slab_volume_m3": self.volume_m3,
            "slab_reference_depth_m": self.reference_depth_m,
            "slab_reference_fraction": self.reference_fraction,
            "slab_thickness_m": np.float64(self.thickness_m),
            "outlet_pressure_pa": np.array(r["outlet_p"], dtype=float),
        }
        for key, value in scalars.items():       # scalars, or 1-D lists (every reopening)
            arrays[key] = np.asarray(value, dtype=float) if np.ndim(value) else np.float64(value)
        return atomic_save_npz(Path(run_dir) / SLABS_FILE, **arrays)


def _allreduce_max(engine, value: int) -> int:
    """Largest ``value`` over the ranks, through the engine's sum (one-hot over the ranks)."""
    comm = engine.comm
    size, rank = comm.Get_size(), comm.Get_rank()
    slots = np.zeros(size)
    slots[rank] = value
    return int(np.max(engine.allreduce_sum(slots)))

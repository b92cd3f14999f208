"""Virtual instruments of a coupled run (SPEC §1, §6) and the fields file (team contract).

What the experiment measured, on the air bins:
- pressure probes at given depths: linear interpolation of the bin pressures, with the end
  pressures at depth 0 and L (a wall hole sees the local air pressure);
- particle-fraction slice probe (the capacitance probe averaging a 2 mm slice): the
  overlap-weighted mean of the bins' c over [z_s − w/2, z_s + w/2] (c taken uniform within a
  bin, so its resolution is the bin width);
- air volume flow through the top, Q_a/(π R²) (m/s, superficial, downward = into the column);
- grain flow at the outlet: q = c v̄ of the deepest bin (superficial grain velocity entering the
  cone, m/s) and F_m = ρ π R² q (kg/s).
Fluxes are time averages over each sample interval (integrated every air step, so they do not
alias the step-to-step noise); c, v, p are instantaneous snapshots at the sample times.

Files (written atomically: temp file in the same directory, then os.replace):
``fields.npz`` with, in SPEC convention (z down from the section top, downward positive):
    time_s (nt,), outlet_open_time_s (), z_m (nz,), bin_width_m (), particle_fraction (nt, nz),
    grain_velocity_m_s (nt, nz), pressure_pa (nt, nz), air_flux_m_s (nt, nz+1), p0_pa (),
    tube_radius_m (), grain_density_kg_m3 (), section_length_m (), outlet_z_m (), probe_z_m (np,),
    slice_z_m (ns,), slice_thickness_m (), permeability_scale (), regime_number ()
``probes.csv`` columns: time_s, p_<name>_pa …, c_slice_<name> …, q_air_top_m_s,
    outlet_mass_flow_kg_s, q_m_s.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from continuum.files import atomic_save_npz, atomic_write_text

__all__ = ["probe_pressures", "slice_average", "Recorder", "atomic_save_npz",
           "atomic_write_text"]


def probe_pressures(z_centres_m, pressure_pa, p_top_end_pa, p_bot_end_pa, length_m, probe_z_m):
    """Pressures at the probe depths, Pa: linear interpolation through the bin centres and the
    end pressures at depths 0 and ``length_m``."""
    z = np.concatenate([[0.0], z_centres_m, [length_m]])
    p = np.concatenate([[p_top_end_pa], pressure_pa, [p_bot_end_pa]])
    return np.interp(np.asarray(probe_z_m, dtype=float), z, p)


def slice_weights(n_bins, bin_width_m, centre_m, thickness_m):
    """Weights (n_bins,) summing to 1: overlap of each bin with the slice, normalised."""
    lo = centre_m - 0.5 * thickness_m
    hi = centre_m + 0.5 * thickness_m
    edges = np.arange(n_bins + 1) * bin_width_m
    overlap = np.clip(np.minimum(edges[1:], hi) - np.maximum(edges[:-1], lo), 0.0, None)
    total = overlap.sum()
    if total <= 0.0:
        raise ValueError(f"slice at depth {centre_m} m lies outside the air column")
    return overlap / total


def slice_average(particle_fraction, bin_width_m, centre_m, thickness_m):
    """Mean c over the slice [centre − thickness/2, centre + thickness/2] (bins uniform)."""
    w = slice_weights(len(particle_fraction), bin_width_m, centre_m, thickness_m)
    return float(np.dot(w, particle_fraction))


class Recorder:
    """Accumulates samples of the fields and probes; writes fields.npz and probes.csv.

    Parameters
    ----------
    n_bins, bin_width_m : int, float
        Air column bins.
    probe_z_m, slice_z_m : sequences of float
        Probe depths (m below the section top).
    slice_thickness_m : float
    sample_interval_s : float
    tube_radius_m, grain_density_kg_m3 : float
    """

    def __init__(self, n_bins, bin_width_m, probe_z_m, slice_z_m, slice_thickness_m,
                 sample_interval_s, tube_radius_m, grain_density_kg_m3):
        self.n_bins = int(n_bins)
        self.h = float(bin_width_m)
        self.length_m = self.n_bins * self.h
        self.z_m = (np.arange(self.n_bins) + 0.5) * self.h
        self.probe_z_m = np.asarray(probe_z_m, dtype=float)
        self.slice_z_m = np.asarray(slice_z_m, dtype=float)
        self.slice_thickness_m = float(slice_thickness_m)
        self._slice_w = np.array([slice_weights(self.n_bins, self.h, z, slice_thickness_m)
                                  for z in self.slice_z_m]).reshape(len(self.slice_z_m), self.n_bins)
        self.sample_interval_s = float(sample_interval_s)
        self.area_m2 = np.pi * tube_radius_m ** 2
        self.rho = float(grain_density_kg_m3)
        self.next_sample_s = None
        self._acc_time = 0.0
        self._acc_q_air = 0.0
        self._acc_q = 0.0
        self.rows = {k: [] for k in ("time_s", "c", "v", "p", "qa", "probes", "slices",
                                     "q_air_top", "q")}

    @property
    def probe_names(self):
        return [f"P{i + 1}" for i in range(len(self.probe_z_m))]

    @property
    def slice_names(self):
        return [f"S{i + 1}" for i in range(len(self.slice_z_m))]

    def accumulate(self, dt_s, q_air_top_m_s, q_grain_m_s):
        """Add one air step's fluxes to the running interval averages."""
        self._acc_time += dt_s
        self._acc_q_air += dt_s * q_air_top_m_s
        self._acc_q += dt_s * q_grain_m_s

    def due(self, time_s) -> bool:
        if self.next_sample_s is None:
            return True
        return time_s >= self.next_sample_s - 1e-12

    def sample(self, time_s, c, v, p, p_top_end, p_bot_end, air_flux_faces):
        """Record a snapshot at ``time_s`` (and the flux averages since the last sample)."""
        rows = self.rows
        rows["time_s"].append(float(time_s))
        rows["c"].append(np.array(c, dtype=np.float32))
        rows["v"].append(np.array(v, dtype=np.float32))
        rows["p"].append(np.array(p, dtype=float))
        rows["qa"].append(np.array(air_flux_faces, dtype=np.float32))
        rows["probes"].append(probe_pressures(self.z_m, p, p_top_end, p_bot_end, self.length_m,
                                              self.probe_z_m))
        rows["slices"].append(self._slice_w @ np.asarray(c, dtype=float))
        if self._acc_time > 0.0:
            rows["q_air_top"].append(self._acc_q_air / self._acc_time)
            rows["q"].append(self._acc_q / self._acc_time)
        else:
            rows["q_air_top"].append(np.nan)
            rows["q"].append(np.nan)
        self._acc_time = self._acc_q_air = self._acc_q = 0.0
        base = float(time_s) if self.next_sample_s is None else self.next_sample_s
        self.next_sample_s = base + self.sample_interval_s
        while self.next_sample_s <= time_s:
            self.next_sample_s += self.sample_interval_s

    def arrays(self):
        """The recorded samples as arrays (nt first)."""
        r = self.rows
        nt = len(r["time_s"])
        def stack(key, width):
            return np.array(r[key]).reshape(nt, width) if nt else np.zeros((0, width))
        return {
            "time_s": np.array(r["time_s"], dtype=float),
            "particle_fraction": stack("c", self.n_bins).astype(float),
            "grain_velocity_m_s": stack("v", self.n_bins).astype(float),
            "pressure_pa": stack("p", self.n_bins),
            "air_flux_m_s": stack("qa", self.n_bins + 1).astype(float),
            "probes": stack("probes", len(self.probe_z_m)),
            "slices": stack("slices", len(self.slice_z_m)),
            "q_air_top_m_s": np.array(r["q_air_top"], dtype=float),
            "q_m_s": np.array(r["q"], dtype=float),
        }

    def write(self, run_dir, scalars):
        """Write fields.npz and probes.csv into ``run_dir`` atomically; returns their paths.

        ``scalars`` supplies p0_pa, tube_radius_m, grain_density_kg_m3, section_length_m,
        outlet_z_m, outlet_open_time_s, and any extra scalar entries.
        """
        run_dir = Path(run_dir)
        a = self.arrays()
        fields = {
            "time_s": a["time_s"], "z_m": self.z_m, "bin_width_m": np.float64(self.h),
            "particle_fraction": a["particle_fraction"],
            "grain_velocity_m_s": a["grain_velocity_m_s"],
            "pressure_pa": a["pressure_pa"], "air_flux_m_s": a["air_flux_m_s"],
            "probe_z_m": self.probe_z_m, "slice_z_m": self.slice_z_m,
            "slice_thickness_m": np.float64(self.slice_thickness_m),
        }
        for key, value in scalars.items():
            fields[key] = np.float64(value)
        npz = atomic_save_npz(run_dir / "fields.npz", **fields)
        table = {"time_s": a["time_s"]}
        for i, name in enumerate(self.probe_names):
            table[f"p_{name}_pa"] = a["probes"][:, i]
        for i, name in enumerate(self.slice_names):
            table[f"c_slice_{name}"] = a["slices"][:, i]
        table["q_air_top_m_s"] = a["q_air_top_m_s"]
        table["outlet_mass_flow_kg_s"] = self.rho * self.area_m2 * a["q_m_s"]
        table["q_m_s"] = a["q_m_s"]
        csv = atomic_write_text(run_dir / "probes.csv", csv_text(table))
        return npz, csv


def csv_text(table) -> str:
    """CSV of equal-length float columns (header, ``%.9g``, NaN as an empty cell): the text
    ``pandas.DataFrame(table).to_csv(index=False, float_format="%.9g")`` writes, without
    importing pandas in the DEM worker (its resident memory, for one small table; README)."""
    names = list(table)
    cells = np.stack([np.char.mod("%.9g", np.asarray(table[k], dtype=float)) for k in names], axis=1)
    cells[cells == "nan"] = ""
    return "\n".join([",".join(names)] + [",".join(row) for row in cells]) + "\n"

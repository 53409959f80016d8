"""Particle pairing: particles that have closed up on a neighbour, counted at every output time.

SPH particles in ice under strong compression can pair up (the pairing or clumping
instability; Dehnen and Aly 2012, MNRAS 425, 1068): the kernel's repulsion between two
particles weakens as they approach once they are well inside a smoothing length (the
Gaussian's gradient vanishes at zero separation), so a pair that has come close stays close.
Mass, momentum and the gridded volume are unaffected, but a pair samples the ice as one
particle of double mass, so where pairs gather the particles no longer resolve the ice at
the scene's spacing, and a pack can pile up further than its plastic strength would let it
(docs/bench/stability.md, "Particle pairing"). The run reports the share of alive particles
whose nearest neighbour is closer than ``PAIR_FRACTION`` of their smoothing length, and
warns above ``WARN_SHARE``.
"""
from __future__ import annotations

import netCDF4
import numpy as np
from scipy.spatial import cKDTree

from forecast.writers.geojson import iso_times

#: a particle is paired when its nearest neighbour is closer than this many smoothing lengths.
#: A lattice at the seeding spacing has its nearest neighbour at 1 l0, and one compressed
#: evenly keeps it at about 1 l while l follows the density (l / l0 stays within [0.5, 4]);
#: even compressed evenly 100-fold in area, past that bound, it would be at 0.1 l. Ten times
#: closer than the local spacing is therefore no even compression but a pair.
PAIR_FRACTION = 0.1
#: share of paired particles above which the run warns (1 %: one particle in a hundred no longer
#: samples the ice on its own)
WARN_SHARE = 0.01


def paired_share(x, y, smoothing_length) -> tuple[float, float]:
    """(share of the particles whose nearest neighbour is closer than PAIR_FRACTION l, the
    smallest nearest-neighbour distance in m) for one time; (0, inf) with fewer than two."""
    n = len(x)
    if n < 2:
        return 0.0, float("inf")
    points = np.column_stack([x, y])
    distance, _ = cKDTree(points).query(points, k=2)
    nearest = distance[:, 1]
    return float(np.mean(nearest < PAIR_FRACTION * np.asarray(smoothing_length))), float(nearest.min())


def pairing_record(particles_nc, projection) -> dict:
    """run.json's ``particle_pairing``: the share of paired particles at each output time's
    worst and at the end, and the closest pair's distance (m), from particles.nc."""
    with netCDF4.Dataset(particles_nc) as nc:
        times = iso_times(nc["time"])
        lon = np.ma.filled(nc["lon"][:].astype(float), np.nan)
        lat = np.ma.filled(nc["lat"][:].astype(float), np.nan)
        length = np.ma.filled(nc["smoothing_length"][:].astype(float), np.nan)
    active = np.isfinite(lon) & np.isfinite(lat) & np.isfinite(length)
    x, y = projection.forward(np.where(active, lon, 0.0), np.where(active, lat, 0.0))
    x, y = np.asarray(x).reshape(lon.shape), np.asarray(y).reshape(lon.shape)
    shares, closest = [], float("inf")
    for k in range(len(times)):
        a = active[:, k]
        share, near = paired_share(x[a, k], y[a, k], length[a, k])
        shares.append(share)
        closest = min(closest, near)
    worst = int(np.argmax(shares)) if shares else 0
    return {
        "definition": f"alive particles whose nearest neighbour is closer than {PAIR_FRACTION:g} of their "
                      "smoothing length, at each output time",
        "pair_fraction_of_smoothing_length": PAIR_FRACTION,
        "largest_share": shares[worst] if shares else 0.0,
        "largest_share_time": times[worst] if shares and shares[worst] > 0 else None,
        "final_share": shares[-1] if shares else 0.0,
        "closest_pair_m": closest if np.isfinite(closest) else None,
        "warn_above_share": WARN_SHARE,
    }


def pairing_warning(record: dict) -> str | None:
    """The run's warning when the largest share is above WARN_SHARE, else None."""
    share = record["largest_share"]
    if not share > record["warn_above_share"]:
        return None
    return (f"{share:.1%} of the particles had a neighbour closer than {record['pair_fraction_of_smoothing_length']:g} "
            f"smoothing lengths at {record['largest_share_time']} ({record['final_share']:.1%} at the end): SPH "
            "pairing in ice under compression; there the particles no longer resolve the ice at the scene's "
            "spacing (run.json particle_pairing)")

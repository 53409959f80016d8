"""Particle seeding: from an initial ice grid to SPH particles (shared PHYSICS.md section 1).

Particles sit on a regular lattice: ``spacing_m`` in the scene's local projection, or
``spacing_deg`` in longitude and latitude (the seed's 0.02-degree grid, seed section 3:
7 x 7 = 49 particles over the 0.14 x 0.14 degree Liaodong Bay patch). Each lattice node
owns the cell around it. A node becomes a particle when it is inside the box, on water
and the interpolated concentration there is at least ``min_concentration``.

Mass is the ice in the particle's cell, by an n x n sub-sample quadrature of the grid
fields taken piecewise constant (each sub-sample takes the value of the grid cell that
holds it, so the quadrature converges to the grid's own cell sum: conservative):

    m_k = rho_i * sum_s A_s h_s a_s          (a_s = cell area / n^2, s in the cell,
                                              inside the box, on water, A_s >= A_min)

so for uniform fields ``m_k = A h rho_i * cell area``. Ice in sub-samples of cells whose
node did not become a particle (on land, outside the box, below the threshold) is folded
into the nearest particle within 1.5 spacings, so the seeded volume equals the
quadrature of ``integral of A h dA`` over water, inside the box, above the threshold.
The report also gives the same integral as the sum over the ice grid's own cells, and
their difference.

Floe thickness is the concentration-weighted mean ``h_k = sum A_s h_s / sum A_s`` of
the cell; the initial smoothing length is the lattice spacing (seed: l0 = spacing =
0.02 degrees, eq. 10), ``sqrt(dx dy)`` for a degree lattice.

Modules: ``seed`` (seed_particles), ``sampler`` (grid sampling), ``lattice`` (the
lattice and sub-samples), ``gridcheck`` (input checks and the grid's cell-sum volume),
``report`` (SeedingReport).
"""
from .report import SeedingReport
from .seed import FOLD_RADIUS_SPACINGS, MAX_SUBSAMPLES, seed_particles

__all__ = ["FOLD_RADIUS_SPACINGS", "MAX_SUBSAMPLES", "SeedingReport", "seed_particles"]

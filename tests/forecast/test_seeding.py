"""Particle seeding: ice volume, on-water placement, the seed lattice and bad input."""
from __future__ import annotations

import numpy as np
import pytest
import shapely
from pyproj import Geod

from forecast import coast
from forecast.errors import InputError, SceneError
from forecast.projection import LocalProjection, box_ring
from forecast.seeding import seed_particles

OPEN_SEA = (119.0, 38.3, 120.0, 39.1)       # central Bohai: no land
LIAODONG = (120.9, 39.9, 122.5, 41.0)


def _grid(bbox, step=0.05, margin=0.3):
    """Cell centres whose cells tile the box (box edges on cell edges: the box sides and
    the margin are whole numbers of steps)."""
    margin = round(margin / step) * step
    lon = np.arange(bbox[0] - margin + step / 2, bbox[2] + margin, step)
    lat = np.arange(bbox[1] - margin + step / 2, bbox[3] + margin, step)
    return np.meshgrid(lon, lat)


def _box_area_m2(bbox, n=2000):
    """Ellipsoidal area of a lon/lat box (pyproj Geod, edges densified along parallels)."""
    area, _ = Geod(ellps="WGS84").polygon_area_perimeter(*box_ring(bbox, n))
    return abs(area)


@pytest.fixture(scope="module")
def open_sea():
    projection = LocalProjection.for_bbox(OPEN_SEA)
    land = coast.land_raster(OPEN_SEA, projection)
    assert land.land.sum() == 0 or not coast.is_land(land, *projection.forward(119.5, 38.7))
    return projection, land


@pytest.fixture(scope="module")
def liaodong():
    projection = LocalProjection.for_bbox(LIAODONG)
    return projection, coast.land_raster(LIAODONG, projection)


@pytest.mark.parametrize("spacing", [{"spacing_m": 2000.0, "subsamples": 8}, {"spacing_m": None, "spacing_deg": 0.02}])
def test_uniform_ice_volume_matches_the_box_area(open_sea, spacing):
    projection, land = open_sea
    lon2d, lat2d = _grid(OPEN_SEA)
    concentration = np.full(lon2d.shape, 0.8)
    thickness = np.full(lon2d.shape, 0.3)
    state, report = seed_particles(lon2d, lat2d, concentration, thickness, OPEN_SEA, min_concentration=0.15,
                                   land=land, projection=projection, **spacing)
    expected = 0.8 * 0.3 * _box_area_m2(OPEN_SEA)
    # degree lattice: cells tile the box exactly, only the local projection's area scale
    # (< 1e-4 at 60 km from the centre) separates them; metre lattice: box edges cut
    # cells at 250 m sub-samples, at most 125 m x 370 km perimeter = 0.5 % of 7,900 km2
    tolerance = 1e-3 if "spacing_deg" in spacing else 5e-3
    assert report.seeded_volume_m3 == pytest.approx(expected, rel=tolerance)
    assert state.mass.sum() == pytest.approx(900.0 * report.seeded_volume_m3, rel=1e-12)
    np.testing.assert_allclose(state.floe_thickness, 0.3, rtol=1e-12)
    # interior particles: m = A h rho_i * cell area (ellipsoidal area for a degree cell;
    # 1e-4: the local projection's area scale)
    if "spacing_deg" in spacing:
        lon, lat = projection.inverse(state.x, state.y)
        cell_area = np.array([_box_area_m2((a - 0.01, b - 0.01, a + 0.01, b + 0.01), n=20) for a, b in zip(lon, lat)])
    else:
        cell_area = np.full(state.n, 2000.0**2)
    # 1e-4: the local projection's area scale, as said above
    interior = np.isclose(state.mass, 900.0 * 0.8 * 0.3 * cell_area, rtol=1e-4)
    assert interior.mean() > 0.9
    # the grid's cells tile the box here, so the cell sum agrees too
    assert abs(report.volume_relative_difference) < 0.01


def test_smooth_field_volume_matches_the_grid_integral(open_sea):
    projection, land = open_sea
    lon2d, lat2d = _grid(OPEN_SEA, step=0.04)
    concentration = np.clip(0.6 + 0.3 * np.sin(3.0 * lon2d) * np.cos(4.0 * lat2d), 0, 1)
    thickness = 0.2 + 0.1 * (lat2d - 38.3)
    state, report = seed_particles(lon2d, lat2d, concentration, thickness, OPEN_SEA, 1500.0, 0.15, land, projection)
    # the grid's integral as an independent cell sum: cells whose centre is in the box,
    # area from the ellipsoid (cells are 0.04 x 0.04 degrees)
    inside = ((lon2d >= OPEN_SEA[0]) & (lon2d <= OPEN_SEA[2]) & (lat2d >= OPEN_SEA[1]) & (lat2d <= OPEN_SEA[3]))
    areas = np.array([_box_area_m2((lo - 0.02, la - 0.02, lo + 0.02, la + 0.02), n=50)
                      for lo, la in zip(lon2d[inside], lat2d[inside])])
    grid_integral = float(np.sum(concentration[inside] * thickness[inside] * areas))
    # the box edges fall in the middle of the edge cells: half-cell slivers on the 4
    # edges partly cancel; the requirement is 1 %
    assert report.seeded_volume_m3 == pytest.approx(grid_integral, rel=0.01)
    assert report.grid_volume_m3 == pytest.approx(grid_integral, rel=1e-3)   # same sum, projected areas
    # floe thickness is a concentration-weighted mean of the cells a particle covers
    assert thickness[inside].min() - 1e-12 <= state.floe_thickness.min()
    assert state.floe_thickness.max() <= thickness[inside].max() + 1e-12
    lon, lat = projection.inverse(state.x, state.y)
    # within one grid cell (0.04 degrees of latitude = 4 mm of the 0.1 m/degree gradient)
    np.testing.assert_allclose(state.floe_thickness, 0.2 + 0.1 * (lat - 38.3), atol=0.1 * 0.04 + 1e-9)


def test_particles_only_on_water_inside_the_box_and_volume_matches_water_area(liaodong):
    projection, land = liaodong
    lon2d, lat2d = _grid(LIAODONG, step=0.02)
    concentration = np.full(lon2d.shape, 0.9)
    thickness = np.full(lon2d.shape, 0.25)
    state, report = seed_particles(lon2d, lat2d, concentration, thickness, LIAODONG, 2000.0, 0.15, land, projection)
    assert not coast.is_land(land, state.x, state.y).any()
    lon, lat = projection.inverse(state.x, state.y)
    assert np.all((lon >= LIAODONG[0]) & (lon <= LIAODONG[2]) & (lat >= LIAODONG[1]) & (lat <= LIAODONG[3]))
    water = coast.water_geometry(LIAODONG)
    water_xy = shapely.transform(water, lambda c: np.column_stack(projection.forward(c[:, 0], c[:, 1])))
    # the exact GSHHS water area; the raster resolves the coast at 250 m (error of
    # +-125 m along ~700 km of coast, random in sign: well under 1 % of 8,000 km2)
    assert report.seeded_volume_m3 == pytest.approx(0.9 * 0.25 * water_xy.area, rel=0.01)
    assert report.folded_volume_m3 > 0.0        # coastal slivers went to neighbouring particles
    # water pockets (inlets, river mouths) beyond 1.5 spacings of any particle
    assert report.lost_volume_m3 < 1e-3 * report.seeded_volume_m3


def test_seed_lattice_gives_the_49_patch_particles(liaodong):
    projection, land = liaodong
    lon = np.round(np.arange(120.6, 122.8 + 1e-9, 0.02), 2)
    lat = np.round(np.arange(39.6, 41.2 + 1e-9, 0.02), 2)
    lon2d, lat2d = np.meshgrid(lon, lat)
    patch = (lon2d > 121.75) & (lon2d < 121.89) & (lat2d > 40.55) & (lat2d < 40.69)
    concentration = np.where(patch, 0.6, 0.1)
    thickness = np.where(patch, 0.35, 0.06)
    state, report = seed_particles(lon2d, lat2d, concentration, thickness, LIAODONG, None, 0.15, land, projection,
                                   spacing_deg=0.02)
    assert state.n == 49
    plon, plat = projection.inverse(state.x, state.y)
    np.testing.assert_allclose(np.unique(np.round(plon, 6)), np.round(np.arange(121.76, 121.8801, 0.02), 6))
    np.testing.assert_allclose(np.unique(np.round(plat, 6)), np.round(np.arange(40.56, 40.6801, 0.02), 6))
    # the patch's 49 cells of 0.02 degrees: 1.69 km x 2.22 km each
    assert report.ice_area_m2 == pytest.approx(0.6 * _box_area_m2((121.75, 40.55, 121.89, 40.69)), rel=1e-3)
    assert abs(report.volume_relative_difference) < 1e-3
    # smoothing length: the lattice spacing, sqrt(dx dy) for a degree lattice
    np.testing.assert_allclose(state.smoothing_length, np.sqrt(report.spacing_x_m * report.spacing_y_m))


def test_descending_latitude_and_0_360_longitude_seed_the_same(open_sea):
    projection, land = open_sea
    lon2d, lat2d = _grid(OPEN_SEA)
    concentration = np.clip(0.5 + 0.4 * np.sin(2 * lon2d + lat2d), 0, 1)
    thickness = 0.1 + 0.05 * lat2d - 1.9
    a, ra = seed_particles(lon2d, lat2d, concentration, thickness, OPEN_SEA, 3000.0, 0.15, land, projection)
    b, rb = seed_particles((lon2d + 360.0)[::-1], lat2d[::-1], concentration[::-1], thickness[::-1], OPEN_SEA,
                           3000.0, 0.15, land, projection)
    # the sampler re-orients the flipped grid and wraps 0-360 back: equal (measured); 1e-12 spares the wrap's ulps
    np.testing.assert_allclose(b.mass, a.mass, rtol=1e-12)
    assert rb.seeded_volume_m3 == pytest.approx(ra.seeded_volume_m3, rel=1e-12)


def test_initial_velocity_is_rotated_to_the_projection(open_sea):
    projection, land = open_sea
    lon2d, lat2d = _grid(OPEN_SEA)
    ones = np.ones(lon2d.shape)
    state, _ = seed_particles(lon2d, lat2d, 0.8 * ones, 0.3 * ones, OPEN_SEA, 5000.0, 0.15, land, projection,
                              u_east=0.1 * ones, v_north=np.zeros(lon2d.shape))
    lon, lat = projection.inverse(state.x, state.y)
    angle = projection.vector_rotation(lon, lat)
    # a rotation keeps |u| to a few ulp (measured 2e-16): 1e-9 is loose; anything but a rotation errs far more
    np.testing.assert_allclose(np.hypot(state.u, state.v), 0.1, rtol=1e-9)
    # vector_rotation is a chord of 1e-4 deg (9 m): pyproj's ~1e-9 m rounding gives ~1e-10 rad (measured 2e-10)
    np.testing.assert_allclose(np.arctan2(state.v, state.u), angle, atol=1e-9)


def test_default_thickness_only_where_none_is_given(open_sea):
    projection, land = open_sea
    lon2d, lat2d = _grid(OPEN_SEA)
    concentration = np.full(lon2d.shape, 0.8)
    thickness = np.full(lon2d.shape, 0.3)
    thickness[lon2d > 119.5] = np.nan
    state, report = seed_particles(lon2d, lat2d, concentration, thickness, OPEN_SEA, 4000.0, 0.15, land, projection,
                                   default_thickness_m=0.5)
    lon, _ = projection.inverse(state.x, state.y)
    assert report.default_thickness_m == 0.5 and report.default_thickness_particles > 0
    np.testing.assert_allclose(state.floe_thickness[lon < 119.45], 0.3)
    np.testing.assert_allclose(state.floe_thickness[lon > 119.55], 0.5)
    state, report = seed_particles(lon2d, lat2d, concentration, None, OPEN_SEA, 4000.0, 0.15, land, projection,
                                   default_thickness_m=0.4)
    np.testing.assert_allclose(state.floe_thickness, 0.4)
    with pytest.raises(InputError, match="default_thickness_m"):
        seed_particles(lon2d, lat2d, concentration, None, OPEN_SEA, 4000.0, 0.15, land, projection)


def test_box_that_is_all_land():
    box = (123.2, 41.5, 123.6, 41.8)    # around Shenyang, 150 km from the sea
    projection = LocalProjection.for_bbox(box)
    land = coast.land_raster(box, projection)
    lon2d, lat2d = _grid(box)
    with pytest.raises(SceneError, match="all land"):
        seed_particles(lon2d, lat2d, np.full(lon2d.shape, 0.9), np.full(lon2d.shape, 0.3), box, 1000.0, 0.15,
                       land, projection)


def test_no_ice_above_the_threshold(open_sea):
    projection, land = open_sea
    lon2d, lat2d = _grid(OPEN_SEA)
    with pytest.raises(InputError) as info:
        seed_particles(lon2d, lat2d, np.full(lon2d.shape, 0.1), np.full(lon2d.shape, 0.3), OPEN_SEA, 2000.0, 0.15,
                       land, projection, source="ice.nc")
    message = str(info.value)
    assert "ice.nc" in message and "sea_ice_area_fraction" in message and "0.15" in message and "0.100" in message


def test_nan_inside_the_ice_area(open_sea):
    projection, land = open_sea
    lon2d, lat2d = _grid(OPEN_SEA)
    concentration = np.full(lon2d.shape, 0.8)
    concentration[20:23, 20:23] = np.nan          # a hole in mid-sea, far from any coast
    with pytest.raises(InputError, match="NaN inside the ice area") as info:
        seed_particles(lon2d, lat2d, concentration, np.full(lon2d.shape, 0.3), OPEN_SEA, 2000.0, 0.15,
                       land, projection, source="ice.nc")
    assert "sea_ice_area_fraction" in str(info.value) and "ice.nc" in str(info.value)
    thickness = np.full(lon2d.shape, 0.3)
    thickness[20, 20] = np.nan
    with pytest.raises(InputError, match="NaN inside the ice area") as info:
        seed_particles(lon2d, lat2d, np.full(lon2d.shape, 0.8), thickness, OPEN_SEA, 2000.0, 0.15, land, projection)
    assert "sea_ice_thickness" in str(info.value)


def test_land_masked_product_cells_at_the_coast_are_not_holes(liaodong):
    """A product whose land mask is coarser than the coastline: NaN cells next to the
    coast take the nearest sea value instead of failing."""
    projection, land = liaodong
    lon2d, lat2d = _grid(LIAODONG, step=0.05)
    x, y = projection.forward(lon2d, lat2d)
    coarse_land = coast.is_land(land, x, y)
    # widen the product's land mask by one cell, as a coarse product would
    widened = coarse_land.copy()
    widened[1:, :] |= coarse_land[:-1, :]
    widened[:, 1:] |= coarse_land[:, :-1]
    concentration = np.where(widened, np.nan, 0.9)
    state, report = seed_particles(lon2d, lat2d, concentration, np.full(lon2d.shape, 0.3), LIAODONG, 2000.0, 0.15,
                                   land, projection)
    assert state.n > 1000
    assert any("nearest valid" in w for w in report.warnings)


def test_bad_shapes_and_ranges(open_sea):
    projection, land = open_sea
    lon2d, lat2d = _grid(OPEN_SEA)
    with pytest.raises(InputError, match="fraction 0..1"):
        seed_particles(lon2d, lat2d, np.full(lon2d.shape, 80.0), np.full(lon2d.shape, 0.3), OPEN_SEA, 2000.0, 0.15,
                       land, projection)
    with pytest.raises(InputError, match="2-D of one shape"):
        seed_particles(lon2d, lat2d, np.full((3, 3), 0.8), None, OPEN_SEA, 2000.0, 0.15, land, projection,
                       default_thickness_m=0.3)
    with pytest.raises(InputError, match="positive"):
        seed_particles(lon2d, lat2d, np.full(lon2d.shape, 0.8), np.zeros(lon2d.shape), OPEN_SEA, 2000.0, 0.15,
                       land, projection)


def test_box_given_in_0_360_longitudes():
    """A Bering Sea box (175-176W) given as 184-185E, over a grid in -180..180."""
    west = (-176.0, 57.5, -175.0, 58.3)
    east = (184.0, 57.5, 185.0, 58.3)
    lon2d, lat2d = _grid(west)
    ones = np.ones(lon2d.shape)
    results = []
    for box in (west, east):
        projection = LocalProjection.for_bbox(box)
        land = coast.land_raster(box, projection, cell_m=1000.0)
        results.append(seed_particles(lon2d, lat2d, 0.8 * ones, 0.3 * ones, box, 5000.0, 0.15, land, projection))
    (a, ra), (b, rb) = results
    assert a.n == b.n > 0
    # the same meridian either way: equal (measured 0); 1e-9 spares the rounding of longitudes shifted by 360
    assert rb.seeded_volume_m3 == pytest.approx(ra.seeded_volume_m3, rel=1e-9)
    # box edges cut 5 km cells at 1 km sub-samples: up to 0.5 km x 300 km of 5,300 km2 (3 %), measured 0.6 %
    assert ra.seeded_volume_m3 == pytest.approx(0.8 * 0.3 * _box_area_m2(west), rel=0.01)


@pytest.mark.parametrize("curvilinear", [False, True])
def test_an_ice_grid_that_ends_inside_the_box_is_said_to(open_sea, curvilinear):
    """No data is taken as no ice, but the run says how much of the box's water the ice
    grid leaves out (an OSI SAF northern grid ends near 37.4 N, south of parts of Bohai)."""
    projection, land = open_sea
    lon2d, lat2d = _grid(OPEN_SEA)
    south_half = lat2d[:, 0] < 38.7
    lon2d, lat2d = lon2d[~south_half], lat2d[~south_half]      # the grid starts at 38.7 N
    if curvilinear:   # a 1e-6-degree shear per row: no longer separable, so the k-d tree path
        lon2d = lon2d + 1e-6 * np.arange(lon2d.shape[0])[:, None]
    ones = np.ones(lon2d.shape)
    _, report = seed_particles(lon2d, lat2d, 0.8 * ones, 0.3 * ones, OPEN_SEA, 4000.0, 0.15, land, projection,
                               source="north.nc")
    said = [w for w in report.warnings if "outside the ice grid" in w]
    assert len(said) == 1 and "north.nc" in said[0] and "taken as ice-free" in said[0]
    share = float(said[0].split(" %")[0])
    # the first kept row is centred at 38.725 N, so the grid's outer edge is at 38.7 N: half of
    # the box's 0.8 degrees (a curvilinear grid reaches 1.5 steps past its last nodes, 38.65 N:
    # 44 %); one 4-km lattice row is 4.5 % of the box's 89 km height
    expected = (38.65 if curvilinear else 38.7) - 38.3
    assert share == pytest.approx(100 * expected / 0.8, abs=4.5)
    lon2d, lat2d = _grid(OPEN_SEA)
    ones = np.ones(lon2d.shape)
    _, whole = seed_particles(lon2d, lat2d, 0.8 * ones, 0.3 * ones, OPEN_SEA, 4000.0, 0.15, land, projection)
    assert not [w for w in whole.warnings if "outside the ice grid" in w]

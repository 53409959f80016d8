"""The real coastline (GSHHS full resolution), the land raster and its distance field."""
from __future__ import annotations

import netCDF4
import numpy as np
import pytest
import shapely

from forecast import coast
from forecast.errors import InputError, SceneError
from forecast.projection import LocalProjection

LIAODONG = (120.9, 39.9, 122.5, 41.0)
DALIAN = (121.0, 38.6, 122.0, 39.2)


@pytest.fixture(scope="module")
def liaodong():
    projection = LocalProjection.for_bbox(LIAODONG)
    return projection, coast.land_raster(LIAODONG, projection)


def _value(raster, projection, lon, lat, field="land"):
    x, y = projection.forward(lon, lat)
    i = int((x - raster.x0) // raster.dx)
    j = int((y - raster.y0) // raster.dy)
    assert 0 <= i < raster.shape[1] and 0 <= j < raster.shape[0], "point outside the raster"
    return getattr(raster, field)[j, i]


def test_gshhs_files_found_without_download():
    folder = coast.gshhs_data_dir()
    assert (folder / "gshhs_f.dat").stat().st_size > 80e6   # the full-resolution set, not a low-resolution one
    assert (folder / "gshhsmeta_f.dat").is_file()


@pytest.mark.parametrize("name, lon, lat, is_land", [
    ("Liaodong Bay centre", 121.0, 40.3, 0),
    ("the seed's thick-ice patch", 121.82, 40.62, 0),
    ("JZ20-2 area", 121.81, 40.52, 0),
    ("Yingkou hinterland", 122.40, 40.60, 1),
    ("Jinzhou hinterland", 121.15, 40.98, 1),
])
def test_liaodong_known_points(liaodong, name, lon, lat, is_land):
    projection, raster = liaodong
    assert _value(raster, projection, lon, lat) == is_land, name


def test_dalian_is_land_and_the_sea_around_it_is_water():
    projection = LocalProjection.for_bbox(DALIAN)
    raster = coast.land_raster(DALIAN, projection)
    assert _value(raster, projection, 121.62, 38.92) == 1          # Dalian city centre
    assert _value(raster, projection, 121.30, 38.75) == 0          # Bohai Strait, west of Lushun
    assert _value(raster, projection, 121.90, 38.70) == 0          # Yellow Sea, south-east of Dalian
    # Dalian centre is within 10 km of the sea; the distance is positive on land too
    assert 0.0 < _value(raster, projection, 121.62, 38.92, "distance") < 10e3


def test_distance_field_is_one_lipschitz_and_matches_geometry(liaodong):
    projection, raster = liaodong
    d = raster.distance
    # a distance function changes by at most one cell between neighbouring cells; the
    # land/water switch at the coast adds at most one cell (EDT to coastal land centres
    # +-c/2), hence 2 dx
    assert np.abs(np.diff(d, axis=1)).max() <= 2 * raster.dx + 1e-6
    assert np.abs(np.diff(d, axis=0)).max() <= 2 * raster.dy + 1e-6
    assert d.min() >= 0.0 and np.all(np.isfinite(d))
    # against the exact distance from the point to the projected GSHHS land inside the
    # raster (land beyond the raster does not exist for the solver)
    land_xy = shapely.transform(coast.land_geometry(LIAODONG, margin_deg=0.5),
                                lambda c: np.column_stack(projection.forward(c[:, 0], c[:, 1])))
    land_xy = shapely.clip_by_rect(land_xy, raster.x0, raster.y0, raster.x0 + raster.shape[1] * raster.dx,
                                   raster.y0 + raster.shape[0] * raster.dy)
    for lon, lat in [(121.0, 40.3), (121.82, 40.62), (121.5, 40.0), (122.0, 40.7)]:
        x, y = projection.forward(lon, lat)
        exact = shapely.distance(land_xy, shapely.Point(float(x), float(y)))
        # raster quantisation: half a cell diagonal at each end of the segment
        assert abs(_value(raster, projection, lon, lat, "distance") - exact) <= np.hypot(raster.dx, raster.dy)


def test_clamped_rings_rasterise_like_the_clipped_polygons(liaodong):
    """The clamp shortcut for long rings (Eurasia has 1.16 million points) must not change
    a single cell against rasterising the GEOS-clipped full-resolution polygons."""
    projection, raster = liaodong
    geometry = coast.land_geometry((119.5, 38.5, 124.0, 42.5))
    land_xy = shapely.transform(geometry, lambda c: np.column_stack(projection.forward(c[:, 0], c[:, 1])))
    reference = coast.rasterise(land_xy, raster.x0, raster.y0, raster.dx, raster.dy, *raster.shape)
    assert np.array_equal(reference, raster.land)


def test_clamp_ring_keeps_the_inside():
    box = (0.0, 0.0, 1.0, 1.0)
    theta = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    ring = np.column_stack([0.5 + 3.0 * np.cos(theta), 0.5 + 0.8 * np.sin(theta)])   # wider than the box
    clamped = coast.clamp_ring(ring, box)
    assert len(clamped) < len(ring) / 2
    inside = shapely.clip_by_rect(shapely.Polygon(ring), *box)
    a = coast.rasterise([clamped], 0.0, 0.0, 0.01, 0.01, 100, 100)
    b = coast.rasterise(inside, 0.0, 0.0, 0.01, 0.01, 100, 100)
    assert np.array_equal(a, b)


def test_rasterise_disc_with_hole_matches_its_area():
    disc = shapely.Point(0, 0).buffer(10e3, 256).difference(shapely.Point(0, 0).buffer(4e3, 256))
    cell = 100.0
    land = coast.rasterise(disc, -12e3, -12e3, cell, cell, 240, 240)
    # even-odd fill of centres: the error is a boundary effect, well under one cell
    # times the perimeter (2 pi 14 km * 100 m = 8.8 km2 of 264 km2, 3 %); 1 % holds
    assert land.sum() * cell**2 == pytest.approx(disc.area, rel=0.01)
    assert land[120, 120] == 0 and land[120, 120 + 70] == 1


def test_land_none_is_all_water():
    projection = LocalProjection.for_bbox(LIAODONG)
    raster = coast.land_raster(LIAODONG, projection, source="none")
    assert raster.land.sum() == 0
    assert np.all(raster.distance >= 1e9)
    assert coast.land_geometry(LIAODONG, "none").is_empty
    # the bbox's sides 122.5 - 120.9 and 41.0 - 39.9 round to ~1e-14 relative: approx's default rel 1e-6 absorbs it
    assert coast.water_geometry(LIAODONG, "none").area == pytest.approx(1.6 * 1.1)


def test_water_geometry_is_box_minus_land():
    water = coast.water_geometry(LIAODONG)
    land = coast.land_geometry(LIAODONG, margin_deg=0.0)
    # float64 rounding of GEOS's overlay vertices and shoelace areas over the coastline's many vertices: 1e-9 is ample
    assert water.area + land.area == pytest.approx(1.6 * 1.1, rel=1e-9)
    assert water.contains(shapely.Point(121.82, 40.62))
    assert not water.contains(shapely.Point(122.40, 40.60))


def _write_mask(path, lon, lat, mask, name="land_binary_mask", standard_name="land_binary_mask", time=False):
    with netCDF4.Dataset(path, "w") as ds:
        ds.createDimension("latitude", len(lat))
        ds.createDimension("longitude", len(lon))
        dims = ("latitude", "longitude")
        if time:
            ds.createDimension("valid_time", 1)
            dims = ("valid_time",) + dims
        ds.createVariable("latitude", "f8", ("latitude",))[:] = lat
        ds.createVariable("longitude", "f8", ("longitude",))[:] = lon
        var = ds.createVariable(name, "f4", dims)
        if standard_name:
            var.standard_name = standard_name
        var[:] = mask[None] if time else mask


def test_user_mask_file(tmp_path):
    lon = np.arange(120.5, 123.01, 0.05)
    lat = np.arange(41.5, 39.49, -0.05)             # north to south, as ERA5 writes it
    lon2d, _ = np.meshgrid(lon, lat)
    mask = (lon2d > 121.7).astype(float) * 0.9      # fractional like ERA5 lsm: >= 0.5 is land
    path = tmp_path / "lsm.nc"
    _write_mask(path, lon, lat, mask, name="lsm", time=True)
    projection = LocalProjection.for_bbox(LIAODONG)
    raster = coast.land_raster(LIAODONG, projection, source=path, cache_dir=tmp_path / "cache")
    assert _value(raster, projection, 121.2, 40.5) == 0
    assert _value(raster, projection, 122.2, 40.5) == 1
    # the coast is the cell edge at 121.725E: 40 km east of 121.25E at 40.5N, within a cell
    x_coast, _ = projection.forward(121.725, 40.5)
    x_west, _ = projection.forward(121.25, 40.5)
    d = _value(raster, projection, 121.25, 40.5, "distance")
    assert abs(d - (x_coast - x_west)) <= np.hypot(raster.dx, raster.dy) + 0.003 * (x_coast - x_west)
    geometry = coast.land_geometry(LIAODONG, path)
    assert geometry.contains(shapely.Point(122.2, 40.5)) and not geometry.contains(shapely.Point(121.2, 40.5))


def test_mask_file_without_the_variable_names_it(tmp_path):
    path = tmp_path / "wrong.nc"
    lon, lat = np.arange(120.0, 123.0, 0.1), np.arange(39.0, 42.0, 0.1)
    _write_mask(path, lon, lat, np.zeros((lat.size, lon.size)), name="topography", standard_name=None)
    with pytest.raises(InputError) as info:
        coast.land_raster(LIAODONG, LocalProjection.for_bbox(LIAODONG), source=path, cache_dir=tmp_path)
    assert "wrong.nc" in str(info.value) and "land_binary_mask" in str(info.value) and "topography" in str(info.value)


def test_mask_file_problems(tmp_path):
    projection = LocalProjection.for_bbox(LIAODONG)
    corrupt = tmp_path / "corrupt.nc"
    corrupt.write_bytes(b"CDF\x01 truncated")
    with pytest.raises(InputError, match="corrupt.nc"):
        coast.land_raster(LIAODONG, projection, source=corrupt, cache_dir=tmp_path)
    with pytest.raises(InputError, match="does not exist"):
        coast.land_raster(LIAODONG, projection, source=tmp_path / "absent.nc", cache_dir=tmp_path)
    small = tmp_path / "small.nc"
    _write_mask(small, np.arange(121.0, 121.5, 0.1), np.arange(40.0, 40.5, 0.1), np.zeros((5, 5)))
    with pytest.raises(InputError, match="not the scene box"):
        coast.land_raster(LIAODONG, projection, source=small, cache_dir=tmp_path)
    odd = tmp_path / "odd.nc"
    lon, lat = np.arange(120.0, 123.0, 0.1), np.arange(39.0, 42.0, 0.1)
    _write_mask(odd, lon, lat, np.full((lat.size, lon.size), 3.0))
    with pytest.raises(InputError, match="0..1"):
        coast.land_raster(LIAODONG, projection, source=odd, cache_dir=tmp_path)


def test_bad_source_and_bbox():
    projection = LocalProjection.for_bbox(LIAODONG)
    with pytest.raises(SceneError, match="domain.bbox"):
        coast.land_raster((122.0, 40.0, 121.0, 41.0), projection)
    with pytest.raises(SceneError, match="domain.land"):
        coast.land_raster(LIAODONG, projection, source=42)


def test_caches_in_memory_and_on_disk(tmp_path):
    box = (121.5, 40.4, 121.9, 40.7)
    projection = LocalProjection.for_bbox(box)
    first = coast.land_raster(box, projection, cell_m=500.0, cache_dir=tmp_path)
    assert coast.land_raster(box, projection, cell_m=500.0, cache_dir=tmp_path) is first
    files = list(tmp_path.glob("land_*.npz"))
    assert len(files) == 1
    coast.cache._MEMORY_CACHE.clear()
    again = coast.land_raster(box, projection, cell_m=500.0, cache_dir=tmp_path)
    assert again is not first and np.array_equal(again.land, first.land)
    # the disk cache keeps distances as float32: 1e-7 relative of a few tens of km
    np.testing.assert_allclose(again.distance, first.distance, rtol=1e-6)
    # a damaged cache file is rebuilt, not trusted
    coast.cache._MEMORY_CACHE.clear()
    files[0].write_bytes(b"not an npz")
    rebuilt = coast.land_raster(box, projection, cell_m=500.0, cache_dir=tmp_path)
    assert np.array_equal(rebuilt.land, first.land)
    # another cell size is another raster
    assert coast.land_raster(box, projection, cell_m=1000.0, cache_dir=tmp_path).shape != first.shape


def test_is_land_outside_raster_is_water(liaodong):
    projection, raster = liaodong
    x, y = projection.forward(np.array([122.40, 125.0]), np.array([40.60, 45.0]))
    assert coast.is_land(raster, x, y).tolist() == [True, False]


def test_geometry_is_cached_in_memory_and_on_disk(tmp_path, monkeypatch):
    monkeypatch.setenv("ICEDRIFT_CACHE_DIR", str(tmp_path))
    box = (121.5, 40.4, 121.9, 40.7)
    first = coast.land_geometry(box)
    assert coast.land_geometry(box) is first
    files = list(tmp_path.glob("land_geometry-*.wkb"))
    assert len(files) == 1
    coast.cache._MEMORY_CACHE.clear()
    again = coast.land_geometry(box)
    assert again is not first and shapely.equals_exact(again, first, tolerance=0.0)
    coast.cache._MEMORY_CACHE.clear()
    files[0].write_bytes(b"damaged")
    assert shapely.equals_exact(coast.land_geometry(box), first, tolerance=0.0)


@pytest.mark.parametrize("box", [(117.5, 37.0, 122.5, 41.0), (120.85, 39.85, 122.55, 41.05),
                                 (123.2, 41.5, 123.6, 41.8), (-10.0, 50.0, 5.0, 60.0)])
def test_long_ring_clipping_equals_the_whole_polygon_clip(box):
    """Eurasia is clipped from its clamped line work (no 1.16-million-vertex GEOS
    polygon); the result must be the GEOS clip of the whole polygon."""
    fast = coast.gshhs._gshhs_land(box)
    reference = coast.gshhs._gshhs_land(box, long_ring=10**9)
    assert fast.is_valid
    # both are exact polygon algebra on the same vertices: only rounding differs
    assert shapely.symmetric_difference(fast, reference).area <= 1e-9 * max(reference.area, 1.0)
    assert fast.area == pytest.approx(reference.area, rel=1e-12, abs=1e-12)

"""The prior map: default table (paper fig. 9), TOML override, layers, raster I/O and orientation, CLI."""

from __future__ import annotations

import importlib.util
import math
import tempfile
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import rasterio
from hypothesis import given, settings
from hypothesis import strategies as st
from rasterio.transform import Affine
from scipy import stats

from landsite.belief.beta import exceedance
from landsite.cli import main
from landsite.config import load_config
from landsite.errors import ConfigError, FileFormatError, InputError
from landsite.files import OUTPUT_MARK
from landsite.grid import Grid
from landsite.labels import COLOURS, LABELS, NUM_CLASSES, label_id
from landsite.prior import (
    default_prior_table,
    label_exceedance,
    prior_layers,
    prior_table,
    read_raster,
    write_geotiff,
)
from landsite.report.plots import plot_exceedance, plot_label_map, plot_prior_curves, save_figure

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "src" / "landsite" / "data"
PAVEMENT = {"sidewalk", "plaza"}
BUILDING, GRASS = label_id("building"), label_id("grass")


# --------------------------------------------------------------------------------------------
# The default table (paper figs 7 and 9)
# --------------------------------------------------------------------------------------------


def test_default_table_has_one_positive_prior_per_label():
    table = default_prior_table()
    assert set(table) == {lab.name for lab in LABELS}
    assert all(a > 0 and b > 0 and math.isfinite(a + b) for a, b in table.values())


def test_figure9_only_pavement_is_somewhat_appropriate_at_kappa_half():
    # GIVEN the default table WHEN Pr(K > 0.5) is computed (two independent ways)
    table = default_prior_table()
    ours = label_exceedance(0.5)
    for name, (a, b) in table.items():
        assert ours[name] == pytest.approx(stats.beta.sf(0.5, a, b), abs=1e-12)
    # THEN only sidewalk and plaza exceed 0.5, everything else stays at or below it
    assert {name for name, p in ours.items() if p > 0.5} == PAVEMENT
    assert all(p <= 0.5 for name, p in ours.items() if name not in PAVEMENT)


def test_default_priors_leave_room_for_observations_to_change_them():
    # The paper: "sufficient uncertainty in the prior's belief ... to change the values".
    for name, (a, b) in default_prior_table().items():
        assert a + b <= 8, name  # worth no more than a handful of trials
        before = stats.beta.sf(0.5, a, b)
        assert stats.beta.sf(0.5, a + 3, b) - before >= 0.2, name  # three successes lift it
        if name in PAVEMENT:
            assert stats.beta.sf(0.5, a, b + 2) < 0.5, name  # two failures drop pavement below


def test_default_table_is_a_fresh_copy():
    default_prior_table()["sidewalk"] = (100.0, 1.0)
    assert default_prior_table()["sidewalk"] == (3.0, 2.0)


# --------------------------------------------------------------------------------------------
# Config override and layers
# --------------------------------------------------------------------------------------------


def test_toml_override_replaces_only_the_named_labels(tmp_path):
    cfg_file = tmp_path / "landsite.toml"
    cfg_file.write_text("[prior.table]\nsidewalk = [1, 9]\ngrass = [4.5, 1.5]\n")
    cfg = load_config(cfg_file)
    labels = np.array([[label_id("sidewalk"), GRASS, label_id("road")]])
    alpha, beta, _ = prior_layers(labels, table=cfg.prior.table)
    road = default_prior_table()["road"]
    np.testing.assert_array_equal(alpha, [[1.0, 4.5, road[0]]])
    np.testing.assert_array_equal(beta, [[9.0, 1.5, road[1]]])
    assert {n for n, p in label_exceedance(0.5, cfg.prior.table).items() if p > 0.5} == {"plaza", "grass"}


@pytest.mark.parametrize("text, names", [
    ("[prior.table]\nsidewlk = [3, 2]\n", ["sidewlk"]),
    ("[prior.table]\nroad = [0, 2]\n", ["road", "0.0"]),
    ("[prior.table]\nwater = [1, -2]\n", ["water", "-2.0"]),
    ("[prior.table]\nwater = [1, nan]\n", ["water", "nan"]),
])
def test_bad_toml_override_names_the_label_and_value(tmp_path, text, names):
    cfg_file = tmp_path / "bad.toml"
    cfg_file.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(cfg_file)
    assert all(n in str(exc.value) for n in names)


def test_bad_table_argument_is_an_input_error():
    with pytest.raises(InputError, match="'lawn'"):
        prior_table({"lawn": (1.0, 1.0)})
    with pytest.raises(InputError, match="beta of label 'road'"):
        prior_layers(np.zeros((2, 2), int), table={"road": (1.0, 0.0)})


def test_prior_layers_look_up_each_cell_and_pass_heights_through():
    labels = np.array([[1, 3], [5, 7]])
    heights = np.array([[20.0, 0.0], [0.5, 0.0]])
    alpha, beta, obstacles = prior_layers(labels, heights)
    table = default_prior_table()
    for (i, j), lab in np.ndenumerate(labels):
        assert (alpha[i, j], beta[i, j]) == table[LABELS[lab].name]
    assert alpha.dtype == beta.dtype == obstacles.dtype == np.float64
    np.testing.assert_array_equal(obstacles, heights)
    assert not prior_layers(labels)[2].any()  # no DSM: flat


@pytest.mark.parametrize("value, where", [(np.nan, "nan"), (-3.0, "-3.0"), (np.inf, "inf")])
def test_bad_heights_are_named(value, where):
    heights = np.zeros((3, 4))
    heights[2, 1] = value
    with pytest.raises(InputError, match=rf"{where}.*index \(2, 1\)"):
        prior_layers(np.ones((3, 4), int), heights)


def test_heights_of_another_shape_are_refused():
    with pytest.raises(InputError, match=r"\(4, 3\)"):
        prior_layers(np.ones((3, 4), int), np.zeros((4, 3)))


@pytest.mark.parametrize("bad", [NUM_CLASSES, 42, -1])
def test_unknown_label_id_in_a_raster_is_named_with_its_index(tmp_path, bad):
    labels = np.full((5, 6), GRASS, dtype=np.int16)
    labels[3, 4] = bad
    np.save(tmp_path / "labels.npy", labels)
    arr, _ = read_raster(tmp_path / "labels.npy")
    with pytest.raises(InputError, match=rf"label id {bad} at index \(3, 4\)"):
        prior_layers(arr)


# --------------------------------------------------------------------------------------------
# Raster I/O and orientation
# --------------------------------------------------------------------------------------------


def _l_shape() -> tuple[np.ndarray, Grid]:
    """Grass with a building L in the north-east corner: a 12-cell arm along the north edge, an
    8-cell arm down the east edge (both 3 cells thick). Grid order, rows grow northward."""
    grid = Grid(1000.0, 2000.0, 2.0, 20, 30, "EPSG:32633")
    labels = np.full(grid.shape, GRASS, dtype=np.uint8)
    labels[17:20, 18:30] = BUILDING
    labels[12:20, 27:30] = BUILDING
    return labels, grid


def test_l_shape_survives_geotiff_write_read_and_plot_north_up(tmp_path):
    labels, grid = _l_shape()
    tif = write_geotiff(tmp_path / "labels.tif", labels, grid)

    # On disk, read by rasterio alone: north-up, georeferenced, the L at the top right.
    with rasterio.open(tif) as src:
        raw = src.read(1)
        assert src.crs.to_epsg() == 32633
        assert src.transform == Affine(2.0, 0.0, 1000.0, 0.0, -2.0, 2040.0)
        assert tuple(src.bounds) == (1000.0, 2000.0, 1060.0, 2040.0)
        assert raw[0, -1] == BUILDING and raw[0, 18] == BUILDING and raw[7, -1] == BUILDING
        assert raw[0, 17] == GRASS and raw[8, -1] == GRASS and raw[-1, 0] == GRASS
        assert src.read(1)[src.index(1059.0, 2039.0)] == BUILDING  # NE world corner
        assert src.read(1)[src.index(1001.0, 2001.0)] == GRASS     # SW world corner
        assert src.read(1)[src.index(1050.0, 2030.0)] == GRASS     # inside the angle of the L

    # Back into grid order with the same Grid.
    arr, grid2 = read_raster(tif)
    assert grid2 == grid
    np.testing.assert_array_equal(arr, labels)

    # Into a PNG: north up, east right.
    fig = plot_label_map(arr, grid2)
    png = save_figure(fig, tmp_path / "labels.png")
    img = iio.imread(png)[..., :3]
    ax = fig.axes[0]
    height = img.shape[0]

    def colour_at(x, y):
        u, v = ax.transData.transform((x, y))
        return tuple(img[int(height - v), int(u)])

    building, grass = tuple(COLOURS[BUILDING]), tuple(COLOURS[GRASS])
    for x, y in ((1059.0, 2039.0), (1038.0, 2037.0), (1057.0, 2026.0)):  # the two arms
        assert colour_at(x, y) == building, (x, y)
    for x, y in ((1001.0, 2001.0), (1001.0, 2039.0), (1059.0, 2001.0), (1040.0, 2020.0)):
        assert colour_at(x, y) == grass, (x, y)

    # Layout-free check: inside the map's axes, the building pixels sit top right, wider than tall.
    bb = ax.get_window_extent()
    rows = slice(int(height - bb.y1) + 2, int(height - bb.y0) - 2)
    cols = slice(int(bb.x0) + 2, int(bb.x1) - 2)
    box = img[rows, cols]
    vv, uu = np.nonzero(np.all(box == COLOURS[BUILDING], axis=-1))
    assert vv.size > 0
    assert vv.mean() < 0.25 * box.shape[0] and uu.mean() > 0.7 * box.shape[1]
    assert uu.min() > 0.55 * box.shape[1] and vv.max() < 0.45 * box.shape[0]
    top_row = vv == vv.min()
    assert uu[top_row].min() < uu.max() - 0.35 * box.shape[1]  # the north arm runs far west


@settings(max_examples=15, deadline=None)
@given(
    rows=st.integers(1, 9), cols=st.integers(1, 9),
    x0=st.floats(-1e5, 1e5, allow_nan=False), y0=st.floats(-1e5, 1e5, allow_nan=False),
    cell=st.sampled_from([0.5, 1.0, 2.0, 2.5, 10.0]),
    crs=st.sampled_from([None, "EPSG:32633", "EPSG:3857"]),
    seed=st.integers(0, 2**32 - 1),
)
def test_geotiff_round_trip_keeps_array_and_grid(rows, cols, x0, y0, cell, crs, seed):
    grid = Grid(x0, y0, cell, rows, cols, crs)
    layer = np.random.default_rng(seed).random(grid.shape)
    with tempfile.TemporaryDirectory() as tmp:
        arr, grid2 = read_raster(write_geotiff(Path(tmp) / "layer.tif", layer, grid))
    np.testing.assert_array_equal(arr, layer)
    assert (grid2.rows, grid2.cols, grid2.cell_size, grid2.crs) == (rows, cols, cell, crs)
    assert grid2.x0 == pytest.approx(x0, abs=1e-9) and grid2.y0 == pytest.approx(y0, abs=1e-6)


def test_south_up_geotiff_is_read_in_grid_order(tmp_path):
    layer = np.arange(12, dtype=np.float32).reshape(3, 4)  # row 0 south
    path = tmp_path / "south_up.tif"
    with rasterio.open(path, "w", driver="GTiff", height=3, width=4, count=1, dtype="float32",
                       transform=Affine(2.0, 0.0, 10.0, 0.0, 2.0, 20.0)) as dst:
        dst.write(layer, 1)
    arr, grid = read_raster(path)
    np.testing.assert_array_equal(arr, layer)
    assert (grid.x0, grid.y0, grid.cell_size) == (10.0, 20.0, 2.0)


def test_npy_input_is_grid_ordered_with_given_georeferencing(tmp_path):
    labels, _ = _l_shape()
    np.save(tmp_path / "labels.npy", labels)
    arr, grid = read_raster(tmp_path / "labels.npy")
    np.testing.assert_array_equal(arr, labels)
    assert grid == Grid(0.0, 0.0, 2.0, 20, 30)
    _, grid = read_raster(tmp_path / "labels.npy", cell_size=5.0, x0=100.0, y0=-50.0, crs="EPSG:32633")
    assert grid == Grid(100.0, -50.0, 5.0, 20, 30, "EPSG:32633")


def test_bad_raster_files_are_named(tmp_path):
    with pytest.raises(InputError, match="missing.npy"):
        read_raster(tmp_path / "missing.npy")
    (tmp_path / "map.png").write_bytes(b"x")
    with pytest.raises(InputError, match="'.png'"):
        read_raster(tmp_path / "map.png")
    np.save(tmp_path / "cube.npy", np.zeros((2, 2, 2)))
    with pytest.raises(FileFormatError, match=r"\(2, 2, 2\)"):
        read_raster(tmp_path / "cube.npy")
    (tmp_path / "junk.tif").write_bytes(b"not a tiff")
    with pytest.raises(FileFormatError, match="junk.tif"):
        read_raster(tmp_path / "junk.tif")
    with rasterio.open(tmp_path / "rot.tif", "w", driver="GTiff", height=2, width=2, count=1,
                       dtype="uint8", transform=Affine(2.0, 0.5, 0.0, 0.5, -2.0, 4.0)) as dst:
        dst.write(np.zeros((2, 2), np.uint8), 1)
    with pytest.raises(FileFormatError, match="rotated"):
        read_raster(tmp_path / "rot.tif")


def test_write_geotiff_refuses_a_layer_of_another_shape_and_keeps_the_old_file(tmp_path):
    labels, grid = _l_shape()
    tif = write_geotiff(tmp_path / "labels.tif", labels, grid)
    before = tif.read_bytes()
    with pytest.raises(InputError, match=r"\(30, 20\)"):
        write_geotiff(tif, labels.T, grid)
    assert tif.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["labels.tif"]


# --------------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------------


def test_plots_draw_on_a_given_axis_and_refuse_bad_data():
    fig = plot_prior_curves(default_prior_table(), kappa=0.5)
    texts = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any("sidewalk" in t and "α=3" in t for t in texts)
    assert any(t.startswith("building, vehicle") for t in texts)  # shared (1, 4) drawn once
    grid = Grid(0.0, 0.0, 2.0, 2, 3)
    assert plot_exceedance(np.full((2, 3), 0.3), grid, 0.5, ax=fig.axes[0]) is fig
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        plot_exceedance(np.full((2, 3), 1.5), grid, 0.5)
    with pytest.raises(InputError, match="shape"):
        plot_label_map(np.zeros((3, 2), int), grid)


# --------------------------------------------------------------------------------------------
# The bundled example and the CLI
# --------------------------------------------------------------------------------------------


def _example_builder():
    spec = importlib.util.spec_from_file_location(
        "make_example_raster", ROOT / "tests" / "fixtures" / "make_example_raster.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.build_example


def test_bundled_example_matches_its_script_and_is_small():
    labels, heights = _example_builder()()
    np.testing.assert_array_equal(np.load(DATA / "example_labels.npy"), labels)
    np.testing.assert_array_equal(np.load(DATA / "example_heights.npy"), heights)
    assert all((DATA / n).stat().st_size < 60_000 for n in ("example_labels.npy", "example_heights.npy"))
    present = {LABELS[i].name for i in np.unique(labels)}
    assert PAVEMENT | {"building", "road", "grass", "tree", "water"} <= present


def test_cli_prior_on_the_example_raster(tmp_path, capsys):
    out = tmp_path / "fly"
    rc = main(["prior", "--labels", str(DATA / "example_labels.npy"),
               "--heights", str(DATA / "example_heights.npy"), "--out", str(out)])
    assert rc == 0
    names = ["alpha.tif", "beta.tif", "exceedance.tif", "obstacles.tif",
             "alpha_beta.png", "exceedance.png", "prior_curves.png", "labels.png"]
    assert sorted(p.name for p in out.iterdir()) == sorted([OUTPUT_MARK, *names])
    labels = np.load(DATA / "example_labels.npy")
    grid = Grid(0.0, 0.0, 2.0, *labels.shape)
    layers = {}
    for name in ("alpha", "beta", "exceedance", "obstacles"):
        with rasterio.open(out / f"{name}.tif") as src:
            assert src.transform == Affine.from_gdal(*grid.geotransform())
            assert (src.height, src.width) == grid.shape
        layers[name], g = read_raster(out / f"{name}.tif")
        assert g == grid
    # the layers are those of the configuration's prior table: by default the shipped calibration's
    table = prior_table(load_config().prior.table)
    assert table["sidewalk"] != default_prior_table()["sidewalk"]
    alpha, beta, obstacles = prior_layers(labels, np.load(DATA / "example_heights.npy"), table)
    sidewalk = labels == label_id("sidewalk")
    assert sidewalk.any() and np.all(layers["alpha"][sidewalk] == table["sidewalk"][0])
    np.testing.assert_array_equal(layers["alpha"], alpha)
    np.testing.assert_array_equal(layers["beta"], beta)
    np.testing.assert_array_equal(layers["obstacles"], obstacles)
    np.testing.assert_allclose(layers["exceedance"], exceedance(alpha, beta, 0.5), rtol=0, atol=1e-15)
    for name in names[4:]:
        img = iio.imread(out / name)
        assert img.ndim == 3 and min(img.shape[:2]) > 200
    text = capsys.readouterr().out
    share = np.mean(exceedance(alpha, beta, 0.5) > 0.5)
    assert f"{share:.1%}" in text
    n_sidewalk = int(np.sum(labels == label_id("sidewalk")))
    assert any(line.split()[:2] == ["sidewalk", str(n_sidewalk)] for line in text.splitlines())
    # one column each for label, cells, share, alpha, beta and Pr(K > kappa), however small alpha is
    rows = {line.split()[0]: line.split() for line in text.splitlines() if line.split()}
    for name in ("sidewalk", "building"):
        a, b = table[name]
        assert len(rows[name]) == 6 and [float(v) for v in rows[name][3:5]] == pytest.approx([a, b], rel=1e-5)


def test_cli_prior_with_config_override_and_geotiff_input(tmp_path):
    labels, grid = _l_shape()
    write_geotiff(tmp_path / "labels.tif", labels, grid)
    (tmp_path / "c.toml").write_text("[prior.table]\ngrass = [7, 1]\n\n[mission]\nkappa = 0.8\n")
    rc = main(["prior", "--labels", str(tmp_path / "labels.tif"), "--out", str(tmp_path / "o"),
               "--config", str(tmp_path / "c.toml")])  # kappa from mission.kappa
    assert rc == 0
    p, g = read_raster(tmp_path / "o" / "exceedance.tif")
    assert g == grid
    np.testing.assert_allclose(p[labels == GRASS], stats.beta.sf(0.8, 7, 1), rtol=1e-12)
    assert not (tmp_path / "o" / "obstacles.tif").exists()


@pytest.mark.parametrize("kappa", ["0", "1", "1.5", "-0.2", "nan"])
def test_cli_prior_refuses_kappa_outside_the_open_unit_interval(tmp_path, capsys, kappa):
    out = tmp_path / "o"
    rc = main(["prior", "--labels", str(DATA / "example_labels.npy"), "--out", str(out),
               "--kappa", kappa])
    assert rc == 2
    err = capsys.readouterr().err
    assert "kappa" in err and "(0, 1)" in err
    assert not out.exists()


def test_cli_prior_refuses_an_unwritable_out_before_any_work(tmp_path, capsys):
    (tmp_path / "file").write_text("in the way")
    rc = main(["prior", "--labels", str(tmp_path / "missing.npy"), "--out", str(tmp_path / "file" / "o")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--out" in err and "cannot be created or written to" in err and "file/o" in err


def test_cli_prior_names_an_unknown_label_id(tmp_path, capsys):
    labels = np.full((4, 4), GRASS, dtype=np.uint8)
    labels[1, 2] = 99
    np.save(tmp_path / "l.npy", labels)
    rc = main(["prior", "--labels", str(tmp_path / "l.npy"), "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "unknown label id 99 at index (1, 2)" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # the folder the failed command created is gone again


def test_cli_prior_refuses_heights_on_another_grid(tmp_path, capsys):
    np.save(tmp_path / "l.npy", np.full((4, 4), GRASS, dtype=np.uint8))
    np.save(tmp_path / "h.npy", np.zeros((4, 5)))
    rc = main(["prior", "--labels", str(tmp_path / "l.npy"), "--heights", str(tmp_path / "h.npy"),
               "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "h.npy' declares the shape (4, 5), expected (4, 4)" in capsys.readouterr().err

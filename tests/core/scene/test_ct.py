"""CT scenes: a HU volume with a label map, imaged by the voxel renderers; line integrals and masks known
analytically."""

import numpy as np
import pytest
from _renderers import renderer
from _scene_helpers import box_chords, sphere_mesh
from scipy import ndimage

from probscap.core.scene import Scene
from probscap.core.scene.ct import label_surface, labels_on_grid, remove_label, surrounding_hu
from probscap.core.scene.materials import Material, kvp_spectrum, mass_attenuation, mu_water
from probscap.core.scene.repair import is_closed
from probscap.core.scene.settings import SceneSettings
from probscap.core.scene.volume import Volume
from probscap.core.scene.volume_io import read_ct, read_dicom_series, write_volume
from probscap.errors import ConfigError, InputError
from probscap.params import build

N, SP = 60, 1.0
ORIGIN = np.full(3, -29.5)
WATER = ((-20.0, -20.0, -20.0), (20.0, 20.0, 20.0))
BONE = ((-5.0, -8.0, -10.0), (7.0, 6.0, 12.0))  # faces on voxel boundaries: the label's voxels are exactly the box
BONE_HU = 800.0


def frac_box(lo, hi, n=N, origin=ORIGIN, sp=SP, shape=None):
    """Exact partial-volume fractions of an axis-aligned box on the grid."""
    f = []
    shape = shape or (n, n, n)
    for a in range(3):
        c = origin[a] + np.arange(shape[a]) * sp
        f.append(np.clip((np.minimum(c + sp / 2, hi[a]) - np.maximum(c - sp / 2, lo[a])) / sp, 0, 1))
    return f[0][:, None, None] * f[1][None, :, None] * f[2][None, None, :]


@pytest.fixture(scope="module")
def ct_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("ct")
    hu = -1000.0 + 1000.0 * frac_box(*WATER) + BONE_HU * frac_box(*BONE)
    labels = 3.0 * (frac_box(*BONE) > 0.5) + 1.0 * ((frac_box(*WATER) > 0.5) & (frac_box(*BONE) < 0.5))
    write_volume(Volume(hu.astype(np.float32), np.full(3, SP), ORIGIN, unit="HU"), d / "ct.nii.gz")
    write_volume(
        Volume(labels.astype(np.float32), np.full(3, SP), ORIGIN, unit="label"), d / "labels.nii.gz", dtype=np.int16
    )
    return d


def ct_scene(ct_files, *, effects=(), views=None, **extra):
    views = views or [
        {"name": "AP", "angle_deg": 0.0, "image_shape": [70, 70], "isocenter": [0.3, 0.2, 0.1]},
        {
            "name": "OBL",
            "angle_deg": 33.0,
            "kind": "perspective",
            "image_shape": [70, 70],
            "isocenter": [0.3, 0.2, 0.1],
        },
    ]
    st = build(
        SceneSettings,
        {
            "ct": str(ct_files / "ct.nii.gz"),
            "labels": str(ct_files / "labels.nii.gz"),
            "target_label": 3,
            "effects": list(effects),
            "objects": [],
            "views": views,
            **extra,
        },
    )
    return Scene.from_settings(st)


def interior(view, *boxes, margin=2):
    """Pixels at least ``margin`` px from where any box's projection begins or ends (the voxel interpolant is exact
    there)."""
    edge = np.zeros(view.image_shape, dtype=bool)
    for lo, hi in boxes:
        sup = box_chords(view, lo, hi) > 0
        edge |= ndimage.binary_dilation(sup, iterations=margin) & ~ndimage.binary_erosion(sup, iterations=margin)
    return ~edge


@pytest.mark.parametrize("renderer", ["numpy", "opencl"])
def test_ct_line_integrals_and_exact_target_mask(ct_files, renderer):
    from probscap.plugins import registry

    scene = ct_scene(ct_files)
    out = scene.render(registry.select("renderers", renderer))
    mw = float(mu_water(60.0))
    for name, rv in out.items():
        v = rv.view
        cw, cb = box_chords(v, *WATER), box_chords(v, *BONE)
        # HU -> mu = mu_w (1 + HU / 1000) at 60 keV: water box plus the bone box's excess
        exact = mw * cw + BONE_HU / 1000.0 * mw * cb
        ok = interior(v, WATER, BONE) & (exact > 0.1)
        rel = np.abs(rv.image - exact)[ok] / exact[ok]
        if name == "AP":
            # parallel along a volume axis: the integral of the trilinear interpolant is the column sum, exactly
            assert rel.max() < 1e-5
        else:
            # perspective, oblique: each box face crossed obliquely is smeared over one voxel (1 mm) by the interpolant;
            # bounded by a voxel per crossing over the shortest chord counted (~30 mm): a few per cent
            assert rel.max() < 2 * SP / 30.0
        # the mask is the union of the labelled voxels along the same rays: exactly where the box's chord is > 0
        assert np.array_equal(rv.masks["scapula"], cb > 0)


def test_ct_polyenergetic_is_the_spectrum_through_the_same_materials(ct_files):
    scene = ct_scene(
        ct_files,
        effects=["polyenergetic"],
        views=[{"name": "AP", "angle_deg": 0.0, "image_shape": [70, 70], "isocenter": [0.3, 0.2, 0.1]}],
    )
    rv = scene.render(renderer("numpy"))["AP"]
    v = rv.view
    cw, cb = box_chords(v, *WATER), box_chords(v, *BONE)
    spec = kvp_spectrum(80.0, filtration_mm_al=2.5, bin_kev=2.0)
    bone = Material.from_hu(BONE_HU)  # the same two-material split as the CT's voxels
    B = {
        "water": cw - cb + bone.composition.get("water", 0.0) * cb,
        "bone_cortical": bone.composition.get("bone_cortical", 0.0) * cb,
    }
    I = sum(
        w * np.exp(-sum(mass_attenuation(b, E) / 10.0 * x for b, x in B.items()))
        for E, w in zip(spec.energies_kev, spec.weights)
    )
    ok = interior(v, WATER, BONE)
    assert np.max(np.abs(rv.image - (-np.log(I)))[ok]) < 1e-5


def test_label_surface_is_closed_and_bounds_the_voxels():
    lab = np.zeros((10, 12, 8), dtype=np.float32)
    lab[2:5, 3:9, 1:4] = 7
    lab[5, 8, 3] = 7  # a voxel touching the block along an edge only
    vol = Volume(lab, (0.7, 0.8, 2.5), (1.0, -2.0, 3.0), unit="label")
    m = label_surface(vol, 7)
    assert is_closed(m)
    assert m.volume() == pytest.approx(55 * 0.7 * 0.8 * 2.5, rel=1e-12)  # 3*6*3 + 1 voxels
    lo = vol.index_to_world(np.array([[2, 3, 1]]) - 0.5)[0]
    assert np.allclose(m.bounds()[0], lo)
    with pytest.raises(InputError, match="holds 0, 7"):
        label_surface(vol, 5)


def test_label_surface_of_a_turned_grid_lies_where_its_voxels_are():
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    lab = np.zeros((6, 6, 6), dtype=np.float32)
    lab[1:3, 2:5, 2:4] = 1
    vol = Volume(lab, (1.0, 2.0, 1.5), (5.0, 0.0, 0.0), R, unit="label")
    m = label_surface(vol, 1)
    corners = vol.index_to_world(np.array([[i, j, k] for i in (0.5, 2.5) for j in (1.5, 4.5) for k in (1.5, 3.5)]))
    assert np.allclose(m.bounds(), [corners.min(axis=0), corners.max(axis=0)])


def test_labels_on_another_grid_are_resampled_by_nearest_neighbour():
    ct = Volume(np.zeros((8, 8, 8), dtype=np.float32), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), unit="HU")
    fine = np.zeros((16, 16, 16), dtype=np.float32)
    fine[4:8, 4:8, 4:8] = 2
    lab = Volume(fine, (0.5, 0.5, 0.5), (-0.25, -0.25, -0.25), unit="label")
    out = labels_on_grid(lab, ct)
    want = np.zeros((8, 8, 8))
    want[2:4, 2:4, 2:4] = 2  # ct voxel centre i lies at fine index 2i + 0.5 -> rounds to the block for i = 2, 3
    assert out.shape == ct.shape and np.array_equal(out.data, want)
    assert labels_on_grid(ct.with_data(np.ones((8, 8, 8))), ct).data is not None


def test_removing_the_target_fills_it_with_the_tissue_around_it():
    hu = np.full((20, 20, 20), 40.0, dtype=np.float32)
    hu[:3] = -1000.0  # air far away
    hu[8:12, 8:12, 8:12] = 900.0
    hu[7, 8:12, 8:12] = 300.0  # a partial-volume rim, also taken out
    ct = Volume(hu, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), unit="HU")
    lab = ct.with_data((hu == 900.0).astype(np.float32) * 4, unit="label")
    assert surrounding_hu(ct, hu == 900.0) == 40.0
    out, used = remove_label(ct, lab, 4)
    assert used == 40.0 and out.data.max() == 40.0 and out.data[7, 9, 9] == 40.0 and out.data[0, 0, 0] == -1000.0


def _write_series(folder, hu, *, spacing=(0.7, 0.8, 2.5), origin=(-10.0, 20.0, -40.0), shuffle=True):
    """A synthetic CT series, one file per slice (int16 stored values, intercept -1024), slices written in random
    order."""
    import pydicom
    from pydicom.dataset import FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

    series = generate_uid()
    cols, rows, n = hu.shape
    order = np.random.default_rng(3).permutation(n) if shuffle else np.arange(n)
    for k in order:
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = pydicom.Dataset()
        ds.file_meta = meta
        ds.SOPClassUID, ds.SOPInstanceUID, ds.SeriesInstanceUID, ds.Modality = (
            CTImageStorage,
            meta.MediaStorageSOPInstanceUID,
            series,
            "CT",
        )
        ds.Rows, ds.Columns = rows, cols
        ds.PixelSpacing = [spacing[1], spacing[0]]
        ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
        ds.ImagePositionPatient = [origin[0], origin[1], origin[2] + k * spacing[2]]
        ds.SliceThickness = spacing[2]
        ds.RescaleSlope, ds.RescaleIntercept = 1, -1024
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
        ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
        ds.PixelData = np.ascontiguousarray((hu[:, :, k].T + 1024).astype(np.int16)).tobytes()
        ds.save_as(folder / f"slice{k:03d}.dcm", enforce_file_format=True)
    (folder / "notes.txt").write_text("not a DICOM file")


def test_a_dicom_series_reads_as_the_volume_it_was_written_from(tmp_path):
    rng = np.random.default_rng(0)
    hu = rng.integers(-1000, 2000, size=(12, 9, 7)).astype(np.float32)
    _write_series(tmp_path, hu)
    vol = read_dicom_series(tmp_path)
    assert vol.unit == "HU" and vol.shape == (12, 9, 7)
    assert np.array_equal(vol.data, hu)
    assert np.allclose(vol.spacing, (0.7, 0.8, 2.5)) and np.allclose(vol.origin, (-10.0, 20.0, -40.0))
    assert np.allclose(vol.direction, np.eye(3))
    # the same CT as NIfTI reads to the same voxels at the same places
    write_volume(vol, tmp_path / "same.nii.gz")
    nii = read_ct(tmp_path / "same.nii.gz")
    assert np.array_equal(nii.data, vol.data) and np.allclose(nii.affine, vol.affine, atol=1e-5)
    assert np.array_equal(read_ct(tmp_path).data, hu)


@pytest.mark.filterwarnings("ignore:Expected explicit VR")  # the file's own header, as pydicom ships it
def test_a_real_ct_slice_reads_in_hounsfield_units():
    import pydicom
    from pydicom.data import get_testdata_file
    from pydicom.pixels import apply_modality_lut

    f = get_testdata_file("CT_small.dcm")  # a real 128 x 128 CT slice shipped with pydicom
    ds = pydicom.dcmread(f)
    vol = read_dicom_series(f)
    assert vol.shape == (128, 128, 1)
    assert np.array_equal(vol.data[:, :, 0], apply_modality_lut(ds.pixel_array, ds).T.astype(np.float32))
    assert np.allclose(vol.origin, [float(x) for x in ds.ImagePositionPatient])
    assert np.allclose(vol.spacing[:2], [float(x) for x in ds.PixelSpacing][::-1])


def test_uneven_or_mixed_series_are_refused(tmp_path):
    hu = np.zeros((4, 4, 3), dtype=np.float32)
    _write_series(tmp_path, hu, shuffle=False)
    import pydicom

    ds = pydicom.dcmread(tmp_path / "slice002.dcm")
    ds.ImagePositionPatient = [-10.0, 20.0, -40.0 + 9.0]
    ds.save_as(tmp_path / "slice002.dcm")
    with pytest.raises(InputError, match="not evenly spaced"):
        read_dicom_series(tmp_path)
    other = tmp_path / "two"
    other.mkdir()
    _write_series(other, hu)
    (other / "b").mkdir()
    _write_series(other / "b", hu)
    with pytest.raises(InputError, match="2 DICOM series"):
        read_dicom_series(other)


def test_ct_config_errors_name_what_to_do(ct_files, tmp_path):
    from probscap.core.mesh import write_mesh

    write_mesh(sphere_mesh((0, 0, 0), 5.0, 2), tmp_path / "x.ply")
    with pytest.raises(ConfigError, match="belong to a CT"):
        Scene.from_settings(build(SceneSettings, {"labels": "x.nii.gz", "objects": []}))
    with pytest.raises(ConfigError, match="both `labels` and `target_label`"):
        Scene.from_settings(build(SceneSettings, {"ct": str(ct_files / "ct.nii.gz"), "target_label": 3, "objects": []}))
    with pytest.raises(ConfigError, match="objects = \\[\\] to image the CT alone"):
        Scene.from_settings(
            build(
                SceneSettings,
                {
                    "ct": str(ct_files / "ct.nii.gz"),
                    "labels": str(ct_files / "labels.nii.gz"),
                    "target_label": 3,
                    "objects": [{"name": "scapula", "source": "mesh", "path": str(tmp_path / "x.ply")}],
                },
            )
        )


def test_a_ct_needs_a_voxel_renderer(ct_files):
    with pytest.raises(InputError, match="use a renderer whose `accepts` lists 'volume'"):
        ct_scene(ct_files).render(renderer("mesh"))


def test_the_ct_is_rendered_once_per_view_and_renderer(ct_files, monkeypatch):
    from probscap.backends.numpy_backend import NumpyRenderer

    scene = ct_scene(ct_files)
    r = NumpyRenderer()
    calls = []
    real = NumpyRenderer._render_volume
    monkeypatch.setattr(
        NumpyRenderer, "_render_volume", lambda self, vol, view: calls.append(view.name) or real(self, vol, view)
    )
    a = scene.render(r)
    # the mask object's mesh: the CT is not rendered again
    again = scene.with_mesh("scapula", sphere_mesh((0, 0, 0), 3.0, 2)).render(r)
    assert calls == ["AP", "OBL"]  # monoenergetic: one water-equivalent volume, once per view
    assert np.array_equal(a["AP"].image, again["AP"].image)


def _ct_config(tmp_path, ct_files, text):
    from _scene_helpers import tiny_model

    tiny_model(tmp_path / "tiny.h5")
    views = "".join(
        f'[[scene.views]]\nname = "{n}"\nangle_deg = {a}\nimage_shape = [150, 110]\nisocenter = [0.0, 0.0, 0.0]\n\n'
        for n, a in (("AP", 0.0), ("LAT", 90.0))
    )
    p = tmp_path / "sim.toml"
    p.write_text(
        f'[model]\nname = "{tmp_path / "tiny.h5"}"\n\n[renderer]\nmethod = "numpy"\n\n{views}[scene]\nct = '
        f'"{ct_files / "ct.nii.gz"}"\n'
        f'labels = "{ct_files / "labels.nii.gz"}"\ntarget_label = 3\neffects = []\n{text}'
    )
    return p


def test_simulate_images_a_ct_and_its_labelled_target(tmp_path, ct_files):
    from probscap.core.dataset import open_dataset
    from probscap.workflows.simulate import simulate

    cfg = _ct_config(tmp_path, ct_files, "objects = []\n")
    s = simulate(cfg, tmp_path / "out", 2, workers=1, progress=False)
    assert s.statuses == {"ok": 2}
    sample = open_dataset(tmp_path / "out")[0]
    for name, view in sample.views().items():
        assert np.array_equal(sample.mask(name), box_chords(view, *BONE) > 0)
    assert sample.mesh().volume() == pytest.approx(np.prod(np.subtract(BONE[1], BONE[0])))  # the label's voxels


def test_simulate_hybrid_pairs_put_a_model_bone_where_the_target_was(tmp_path):
    from probscap.core.dataset import open_dataset, sample_dir
    from probscap.plugins import registry
    from probscap.workflows.simulate import make_sample, simulate

    # a CT big enough for the test model (an ellipsoid of semi-axes 40, 12, 60 mm): water in [-48, 48] x [-20, 20] x
    # [-70, 70]
    shape, origin = (100, 44, 146), np.array([-49.5, -21.5, -72.5])
    water = frac_box((-48.0, -20.0, -70.0), (48.0, 20.0, 70.0), n=None, origin=origin, shape=shape)
    bone = frac_box(*BONE, n=None, origin=origin, shape=shape)
    hu = -1000.0 + 1000.0 * water + BONE_HU * bone
    d = tmp_path / "big"
    d.mkdir()
    write_volume(Volume(hu.astype(np.float32), np.ones(3), origin, unit="HU"), d / "ct.nii.gz")
    write_volume(
        Volume((3.0 * (bone > 0.5)).astype(np.float32), np.ones(3), origin, unit="label"),
        d / "labels.nii.gz",
        dtype=np.int16,
    )
    ct_files = d
    cfg = _ct_config(
        tmp_path,
        ct_files,
        'remove_target = true\nbone_model = "layered"\ninsert_rotation_deg = '
        '5.0\ninsert_shift_mm = 1.0\n'
        '[[scene.objects]]\nname = "scapula"\nsource = "model"\n\n[simulate]\ncoefficient_sd = 0.5\n',
    )
    s = simulate(cfg, tmp_path / "out", 2, workers=1, progress=False)
    assert s.statuses == {"ok": 2}
    ds = open_dataset(tmp_path / "out")
    centre = np.add(*BONE) / 2
    exact = registry.select("renderers", "mesh")
    for sample in ds:
        mesh = sample.mesh()
        # placed at the removed box's centre, give or take the random shift (SD 1 mm per axis) and the model's own
        # shape change (coefficients at 0.5 SD, 5 % of the 12-60 mm semi-axes each)
        assert np.linalg.norm(mesh.vertices.mean(axis=0) - centre) < 5.0
        for name, view in sample.views().items():
            assert np.array_equal(sample.mask(name), exact.chords([mesh], view)[0] > 0)
            # the box's +800 HU is gone: away from the bone (beyond the voxel of partial volume around its
            # silhouette) the image is the water column alone
            img = sample.image(name)
            water_only = float(mu_water(60.0)) * box_chords(view, (-48.0, -20.0, -70.0), (48.0, 20.0, 70.0))
            away = ~ndimage.binary_dilation(sample.mask(name), iterations=2) & interior(
                view, ((-48.0, -20.0, -70.0), (48.0, 20.0, 70.0))
            )
            assert np.allclose(img[away], water_only[away], rtol=1e-5)
    assert not np.array_equal(ds[0].image("AP"), ds[1].image("AP"))
    from probscap.workflows.config import load_config

    make_sample(load_config(cfg).to_mapping(), str(tmp_path), str(tmp_path / "again"), 1)
    assert (sample_dir(tmp_path / "again", 1) / "AP.npy").read_bytes() == (
        sample_dir(tmp_path / "out", 1) / "AP.npy"
    ).read_bytes()

"""NIfTI I/O: round trip, the RAS <-> LPS conversion, atomic writes, bad files."""

import numpy as np
import pytest

from probscap.core.scene.volume import Volume, check_volume_memory
from probscap.core.scene.volume_io import read_volume, write_volume
from probscap.errors import InputError


def _volume():
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    data = np.random.default_rng(0).random((4, 5, 6)).astype(np.float32)
    return Volume(data, [0.5, 1.0, 2.0], [1.0, 2.0, 3.0], R, unit="1/mm")


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
def test_round_trip_keeps_data_geometry_and_unit(tmp_path, suffix):
    v = _volume()
    w = read_volume(write_volume(v, tmp_path / f"v{suffix}"))
    assert np.array_equal(w.data, v.data) and np.allclose(w.affine, v.affine) and w.unit == "1/mm"
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]


def test_nifti_ras_affine_becomes_lps(tmp_path):
    import nibabel as nib

    affine = np.diag([2.0, 3.0, 4.0, 1.0])
    affine[:3, 3] = [10.0, 20.0, 30.0]
    nib.save(nib.Nifti1Image(np.zeros((2, 2, 2), np.int16), affine), str(tmp_path / "ct.nii"))
    v = read_volume(tmp_path / "ct.nii")
    assert v.unit == "HU"
    # voxel (1, 0, 0) lies 2 mm to the patient's right in RAS: x_LPS decreases
    assert np.allclose(v.index_to_world([[0, 0, 0], [1, 0, 0]]), [[-10.0, -20.0, 30.0], [-12.0, -20.0, 30.0]])


def test_int16_hu_volumes_and_errors(tmp_path):
    hu = Volume(np.array([[[-1000.0, 0.0], [400.0, 2000.0]]] * 2, np.float32), unit="HU")
    assert np.array_equal(read_volume(write_volume(hu, tmp_path / "hu.nii.gz", dtype=np.int16)).data, hu.data)
    with pytest.raises(InputError, match="do not fit"):
        write_volume(hu.with_data(hu.data * 100), tmp_path / "x.nii", dtype=np.int16)
    with pytest.raises(InputError, match=".nii or .nii.gz"):
        write_volume(hu, tmp_path / "x.mha")
    (tmp_path / "bad.nii").write_bytes(b"not nifti")
    with pytest.raises(InputError, match="not a readable NIfTI"):
        read_volume(tmp_path / "bad.nii")


def test_volume_checks():
    with pytest.raises(InputError, match="3-dimensional"):
        Volume(np.zeros((2, 2)))
    with pytest.raises(InputError, match="finite"):
        Volume(np.full((2, 2, 2), np.nan))
    v = Volume(np.zeros((3, 4, 5)), [1.0, 2.0, 3.0], [0.0, 0.0, 0.0])
    assert np.allclose(v.bounds(), [[-1.0, -2.0, -3.0], [3.0, 8.0, 15.0]])
    assert np.allclose(v.world_to_index(v.index_to_world([[1.5, 2.0, 0.25]])), [[1.5, 2.0, 0.25]])
    with pytest.raises(InputError, match="MiB"):
        check_volume_memory((1000, 1000, 1000), limit_bytes=2**30)

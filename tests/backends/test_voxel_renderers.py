"""The numpy and opencl renderers: the exact axis-aligned path, step convergence, the same algorithm twice, caching."""

import numpy as np
import pytest
from _scene_helpers import sphere_volume, tilted_view

from probscap.backends.numpy_backend import NumpyRenderer
from probscap.backends.opencl import OpenCLRenderer
from probscap.core.geometry.view import View
from probscap.core.scene.volume import Volume


@pytest.fixture(scope="module")
def vol():
    rng = np.random.default_rng(1)
    data = rng.random((23, 17, 29)).astype(np.float32)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # voxel axes rotated in the world
    return Volume(data, [1.0, 0.8, 1.2], [-11.0, -6.5, -16.0], R)


def test_axis_aligned_parallel_view_is_a_sum_along_the_axis(vol):
    # the LAT beam (world -x) runs along the volume's j axis (direction column (-1, 0, 0))
    view = View.from_angle(90.0, image_shape=(40, 40), pixel_spacing=0.7, isocenter=(0.3, 0.1, -0.2))
    exact = NumpyRenderer().render(vol, view)
    marched = NumpyRenderer(exact_axis_aligned=False, step=0.02).render(vol, view)
    assert np.allclose(marched, exact, rtol=2e-4, atol=2e-4 * exact.max())
    # a pixel centre on a voxel column: the plain column sum times the spacing along the beam
    col = vol.index_to_world([[7.0, 0.0, 11.0]])[0]
    one = View.from_angle(90.0, image_shape=(1, 1), pixel_spacing=0.7, isocenter=col)
    assert NumpyRenderer().render(vol, one)[0, 0] == pytest.approx(0.8 * vol.data[7, :, 11].sum(dtype=np.float64), rel=1e-6)


@pytest.mark.parametrize("step", [None, 0.3])
def test_opencl_column_sums_give_the_walk_and_the_numpy_sum(vol, step):
    """The opencl exact path (column sums, one bilinear lookup) against its own walk and numpy's exact sum.

    Both opencl paths add float32 samples (relative rounding of a few 1e-7 for
    these 17-29 slices); numpy sums in float64, so 1e-5 of the image's maximum
    bounds all three. A second view of the same volume along the same axis
    reuses the cached column sums.
    """
    from probscap.backends import opencl

    p = {} if step is None else {"step": step}
    for angle in (90.0, 270.0):  # along the volume's j axis, both ways
        view = View.from_angle(angle, image_shape=(40, 36), pixel_spacing=0.7, isocenter=(0.3, 0.1, -0.2))
        fast = OpenCLRenderer(**p).render(vol, view)
        walk = OpenCLRenderer(exact_axis_aligned=False, **p).render(vol, view)
        exact = NumpyRenderer().render(vol, view)
        assert np.abs(fast).max() > 0
        assert np.abs(fast - walk).max() < 1e-5 * np.abs(walk).max()
        assert np.abs(fast - exact).max() < 1e-5 * np.abs(exact).max()
    assert set(opencl._get_device("auto").columns) == {1}


def test_step_error_falls_quadratically():
    v = sphere_volume((0.5, -0.3, 0.2), 12.0, 0.5)
    view = tilted_view("perspective", shape=(24, 24), spacing=1.2, sid=300.0, sdd=450.0)
    ref = NumpyRenderer(step=0.02).render(v, view)
    errs = [np.linalg.norm(NumpyRenderer(step=s).render(v, view) - ref) / np.linalg.norm(ref) for s in (0.8, 0.4)]
    assert errs[1] < errs[0] / 2.5  # midpoint rule: about 4x per halving


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_opencl_runs_the_numpy_algorithm(vol, kind):
    view = tilted_view(kind, shape=(30, 26), spacing=0.9, sid=200.0, sdd=300.0)
    a = NumpyRenderer(exact_axis_aligned=False).render(vol, view)
    b = OpenCLRenderer().render(vol, view)
    assert np.abs(b - a).max() < 1e-4 * a.max()
    assert np.allclose(OpenCLRenderer(step=0.3).render(vol, view), NumpyRenderer(step=0.3, exact_axis_aligned=False).render(vol, view), rtol=1e-4, atol=1e-4 * a.max())


def test_opencl_builds_once_and_caches_the_volume(vol):
    from probscap.backends import opencl

    r = OpenCLRenderer()
    view = View.from_angle(30.0, image_shape=(8, 8))
    r.render(vol, view)
    dev = opencl._get_device("auto")
    program, buf = dev.program, dev.volume_buf
    r.render(vol, View.from_angle(60.0, image_shape=(8, 8)))
    assert dev.program is program and dev.volume_buf is buf
    OpenCLRenderer(step=0.5).render(vol.with_data(vol.data * 2), view)
    assert dev.program is program and dev.volume_buf is not buf
    assert isinstance(r.device_name, str) and r.device_name

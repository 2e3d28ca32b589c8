"""`import probscap` loads numpy and scipy only; heavy packages load where they are used."""

import subprocess
import sys

HEAVY = [
    "torch",
    "cv2",
    "open3d",
    "pyopencl",
    "matplotlib",
    "trimesh",
    "h5py",
    "nibabel",
    "emcee",
    "nlopt",
    "skimage",
    "dask",
]


def _loaded_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", code + "\nimport sys\nprint(' '.join(sorted({m.split('.')[0] for m in sys.modules})))"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return set(out.split())


def test_import_probscap_loads_no_heavy_module():
    loaded = _loaded_after("import probscap")
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_core_modules_and_cli_parser_load_no_heavy_module():
    code = (
        "import probscap, probscap.workflows.config, probscap.plugins.registry, probscap.core.geometry\n"
        "[getattr(probscap, n) for n in probscap._LAZY]\n"
        "from probscap.cli import build_parser\nbuild_parser()\n"
        "from probscap.plugins import registry\n"
        "for g in registry.GROUPS:\n    [registry.load(g, n) for n in registry.names(g)]\n"
    )
    loaded = _loaded_after(code)
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))

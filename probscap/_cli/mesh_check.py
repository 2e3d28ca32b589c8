"""``probscap mesh-check FILE...``: triangle quality, topology and self-intersections of mesh files."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from probscap.core.mesh.quality import QualityThresholds

HELP = "check mesh files for bad triangles, holes, non-manifold parts and self-intersections"
DESCRIPTION = (
    "Check each mesh (STL, PLY, OBJ, OFF, VTK) for aspect ratio (default R/(2r), bad above 20 as in Amira), "
    "degenerate and duplicate faces, non-manifold edges and vertices, holes, orientation, connected "
    "components and self-intersections. Prints a table per file; exits 1 when any file fails."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", metavar="FILE", help="mesh files to check")
    parser.add_argument(
        "--max-aspect-ratio", type=float, default=None, metavar="Q", help="largest acceptable aspect ratio (default 20)"
    )
    parser.add_argument(
        "--aspect-definition",
        choices=["radius_ratio", "edge_ratio"],
        default=None,
        help="R/(2r) (default) or longest/shortest edge",
    )
    parser.add_argument(
        "--max-bad-aspect-faces",
        type=int,
        default=None,
        metavar="N",
        help="faces allowed above the aspect limit (default 0)",
    )
    for flag, what in (
        ("self-intersections", "intersecting faces (also skips that test)"),
        ("degenerate-faces", "zero-area faces"),
        ("duplicate-faces", "repeated faces"),
        ("non-manifold", "non-manifold edges and vertices"),
        ("holes", "an open surface"),
        ("inconsistent-orientation", "neighbouring faces of opposite winding"),
        ("inverted", "inward normals on a closed surface"),
        ("multiple-components", "more than one piece"),
    ):
        parser.add_argument(f"--allow-{flag}", action="store_true", help=f"accept {what}")
    parser.add_argument("--json", action="store_true", help="print one JSON object (file -> summary) instead of tables")


def _thresholds(args: argparse.Namespace) -> QualityThresholds:
    from probscap.core.mesh.quality import QualityThresholds

    kwargs = {}
    if args.max_aspect_ratio is not None:
        kwargs["max_aspect_ratio"] = args.max_aspect_ratio
    if args.aspect_definition is not None:
        kwargs["aspect_ratio_definition"] = args.aspect_definition
    if args.max_bad_aspect_faces is not None:
        kwargs["max_bad_aspect_faces"] = args.max_bad_aspect_faces
    for name in (
        "self_intersections",
        "degenerate_faces",
        "duplicate_faces",
        "non_manifold",
        "holes",
        "inconsistent_orientation",
        "inverted",
        "multiple_components",
    ):
        if getattr(args, f"allow_{name}"):
            kwargs[f"allow_{name}"] = True
    return QualityThresholds(**kwargs)


def run(args: argparse.Namespace) -> int:
    import json

    from probscap.core.mesh.mesh import read_mesh
    from probscap.core.mesh.quality import check_mesh

    thresholds = _thresholds(args)
    results = {}
    failed = []
    for path in args.files:
        report = check_mesh(read_mesh(path), thresholds=thresholds)
        results[path] = report
        if not report.passed:
            failed.append(path)
    if args.json:
        print(json.dumps({p: r.to_dict() for p, r in results.items()}, indent=2, allow_nan=False))
    else:
        for path, report in results.items():
            print(f"{path}: {'passed' if report.passed else 'FAILED'}")
            print(report.to_text())
            print()
        print(
            f"{len(results) - len(failed)} of {len(results)} mesh(es) passed"
            + (f"; failed: {', '.join(failed)}" if failed else "")
        )
    return 1 if failed else 0

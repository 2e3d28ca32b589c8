"""``probscap build-model``: a statismo shape model from a folder of segmented bones."""

from __future__ import annotations

import argparse

HELP = "build a statismo shape model (.h5) from segmented bones: meshes or NIfTI label maps (resumable per bone)"
DESCRIPTION = (
    "Register the reference to every bone (similarity pre-alignment, Gaussian-process registration coarse to fine), "
    "align the registered bones by generalised Procrustes, take their principal components (optionally plus a kernel "
    "for what the sample missed) and write a statismo .h5 that `probscap reconstruct`, `probscap demo --model` and "
    "Scalismo read. Bones: STL, PLY, OBJ, OFF or VTK meshes in any vertex layout, or NIfTI label maps (--label). "
    "Registered bones are cached beside --out (OUT.registered/): rerunning the same command skips the bones done. "
    "--report DIR writes the SSM measures (compactness, leave-one-out generalisation, specificity) as markdown, "
    "JSON and PNG plots."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--bones", required=True, nargs="+", metavar="PATH", help="folders of bone files and/or bone files"
    )
    parser.add_argument("--out", required=True, metavar="MODEL.h5", help="the statismo model to write")
    parser.add_argument(
        "--reference",
        default="scapula",
        metavar="MESH",
        help="the mesh registered to every bone: 'scapula' (probscap's reference, landmarks A-F; default) "
        "or a mesh file",
    )
    parser.add_argument(
        "--landmarks", metavar="JSON", help="Scalismo landmark JSON on --reference (carried over to the model)"
    )
    parser.add_argument(
        "--alignment",
        choices=["similarity", "rigid"],
        default="similarity",
        help="generalised Procrustes before PCA: similarity removes size from the modes (default), rigid keeps it",
    )
    parser.add_argument(
        "--label", type=int, help="the bone's label in NIfTI label maps (needed when a map holds several)"
    )
    parser.add_argument(
        "--mirror",
        choices=["check", "auto", "always", "never"],
        default="check",
        help="bones of the other side: refuse them (check, default), mirror them (auto), mirror all, or do not check",
    )
    parser.add_argument("--units", choices=["mm", "cm", "m"], default="mm", help="unit of the mesh files (default mm)")
    parser.add_argument(
        "--largest-component",
        action="store_true",
        help="keep the largest piece of a mesh of several instead of refusing it",
    )
    parser.add_argument(
        "--augment",
        metavar="L:SD[,L:SD...]",
        help="add Gaussian kernel terms (length scale mm : SD mm) to the PCA covariance, e.g. 20:1.5,8:0.5",
    )
    parser.add_argument("--augment-rank", type=int, default=100, help="rank of the augmented model (default 100)")
    parser.add_argument("--rank", type=int, help="keep only this many PCA components")
    parser.add_argument(
        "--report", metavar="DIR", help="write the SSM measures (markdown, JSON, PNG) and bones.json here"
    )
    parser.add_argument(
        "--distance",
        choices=["surface", "vertex"],
        default="surface",
        help="distance of generalisation and specificity: average surface distance (default) or corresponding vertices",
    )
    parser.add_argument(
        "--specificity-samples", type=int, default=50, help="random instances for the specificity (default 50)"
    )
    parser.add_argument(
        "--observations",
        type=int,
        default=2000,
        help="closest-point observations per direction and iteration (default 2000)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the surface samples and specificity draws (default 0)"
    )
    parser.add_argument("--restart", action="store_true", help="ignore registered bones cached beside --out")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from probscap._util.out import check_out_dir, check_out_file
    from probscap.workflows.build_model import build_model

    check_out_file(args.out, flag="--out")  # before minutes of registration
    if args.report:
        check_out_dir(args.report, flag="--report")
    res = build_model(
        args.bones,
        args.out,
        reference=args.reference,
        landmarks=args.landmarks,
        alignment=args.alignment,
        label=args.label,
        mirror=args.mirror,
        units=args.units,
        largest_component=args.largest_component,
        augment=args.augment,
        augment_rank=args.augment_rank,
        rank=args.rank,
        report=args.report,
        distance=args.distance,
        specificity_samples=args.specificity_samples,
        n_observations=args.observations,
        resume=not args.restart,
        progress=not args.quiet,
        rng=args.seed,
    )
    m = res.model
    n_cached = sum(1 for b in res.bones if b.get("cached"))
    mirrored = [b["source"] for b in res.bones if b.get("mirrored")]
    print(
        f"wrote {res.files['model']}: {m.n_vertices} vertices, rank {m.rank}, "
        f"landmarks {', '.join(sorted(m.landmark_ids)) or 'none'}; "
        f"{len(res.bones)} bones ({n_cached} from the cache{', mirrored: ' + ', '.join(mirrored) if mirrored else ''})"
    )
    worst = max(res.bones, key=lambda b: b["registration_distance_mm"])
    print(
        f"registration: mean distance {sum(b['registration_distance_mm'] for b in res.bones) / len(res.bones):.2f} mm "
        f"(worst {worst['registration_distance_mm']:.2f} mm, {worst['source']})"
    )
    if "measures_md" in res.files:
        print(f"wrote {res.files['measures_md']}")
    return 0

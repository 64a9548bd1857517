"""``pgnn-fit export``: generate verified PLC code (C, ST, SCL, PLCopen XML, ONNX) from a model directory."""

from __future__ import annotations

import argparse
import sys
import warnings

__all__ = ["register"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``export`` subcommand."""
    p = subparsers.add_parser(
        "export",
        help="generate PLC code (C, IEC 61131-3 ST, Siemens SCL, PLCopen XML, ONNX) for a model",
        description="Generate controller code from MODEL_DIR/feedforward.json and write DIR/manifest.json "
        "with file hashes, the interface (bar, %, mm/s, kN) and test vectors.",
    )
    p.add_argument("model_dir", metavar="MODEL_DIR", help="directory with feedforward.json (and metrics.json)")
    p.add_argument(
        "--format",
        default="all",
        metavar="FMT",
        help="c, st, scl, plcopen, onnx, or all (comma-separated for several; default all)",
    )
    p.add_argument(
        "--precision",
        default="lreal",
        choices=["real", "lreal"],
        help="floating-point type of the ST/SCL/PLCopen code (default lreal; C gets both)",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created atomically)")
    p.add_argument("--force", action="store_true", help="replace DIR if it exists and is not empty")
    p.add_argument("--name", default=None, help="base name of files and functions (default from the model kind)")
    p.add_argument("--vectors", type=int, default=256, help="number of test vectors in the manifest (>= 200)")
    p.add_argument(
        "--pL-range",
        default=None,
        metavar="LO,HI",
        help="admissible load-pressure reference of a recurrent block in bar (default from the "
        "parameter set the model was trained for, artefact.json: -p_S up to p_S A_A/A_bar, "
        "the F_ref/A_bar of the largest push); write --pL-range=-80,80",
    )
    p.add_argument(
        "--F-range",
        default=None,
        metavar="LO,HI",
        help="benchmark block: admissible force in kN (default: -p_S A_B,p_S A_A of the "
        "training parameter set); write --F-range=-3,6",
    )
    p.add_argument(
        "--v-range",
        default=None,
        metavar="LO,HI",
        help="benchmark block: admissible speed in mm/s (default -500,500); write --v-range=-300,300",
    )
    p.add_argument(
        "--allow-uncertified",
        action="store_true",
        help="export a recurrent model whose certified contraction bound is 1 or more (refused by "
        "default: an error in u[k-1] may not die out on the PLC); the manifest records it as uncertified",
    )
    p.add_argument(
        "--verify",
        action="store_true",
        help="before publishing DIR, check every written file with every tool found (the ST interpreter, "
        "iec2c, gcc and clang with -Werror, cppcheck, onnxruntime, the TC6 schema) and record each in "
        "manifest.json; a failure exits 1 and leaves DIR as it was",
    )
    p.add_argument(
        "--iec2c",
        action="append",
        default=None,
        metavar="PATH",
        help="MATIEC iec2c (Beremiz, OpenPLC) for --verify, the executable or its directory; repeat for "
        "several (default: $PGNN_IEC2C, else iec2c on PATH)",
    )
    p.add_argument(
        "--tc6-xsd",
        default=None,
        metavar="FILE",
        help="the PLCopen schema tc6_xml_v201.xsd for --verify (default: $PGNN_TC6_XSD)",
    )
    p.set_defaults(handler=_handle)


class _NotVerified(Exception):
    """Leaves the output block without publishing (a failed --verify)."""


def _handle(args: argparse.Namespace) -> int:
    from ..codegen import ExportOptions, Format, Precision, export
    from ..errors import ContractionWarning
    from ..files import OutputDir

    formats = Format.parse(args.format)
    precision = Precision.parse(args.precision)
    options = ExportOptions(
        name=args.name,
        n_vectors=args.vectors,
        pL_range_bar=_pair(args.pL_range, "--pL-range"),
        F_range_kN=_pair(args.F_range, "--F-range"),
        v_range_mm_s=_pair(args.v_range, "--v-range"),
    )
    try:
        with OutputDir(args.out, force=args.force, inputs=[args.model_dir]) as od:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", ContractionWarning)
                res = export(
                    args.model_dir,
                    formats=formats,
                    out_dir=od,
                    precision=precision,
                    options=options,
                    allow_uncertified=args.allow_uncertified,
                    verify=args.verify,  # before the directory is published
                    iec2c=args.iec2c,
                    tc6_xsd=args.tc6_xsd,
                )
            for w in caught:
                if issubclass(w.category, ContractionWarning):
                    print(f"pgnn-fit: WARNING: {w.message}", file=sys.stderr)
                else:
                    warnings.showwarning(w.message, w.category, w.filename, w.lineno)
            if args.verify:
                for r in res["verification"]:
                    print(f"  {r.line()}")
                if not res["verified"]:
                    raise _NotVerified
            print(f"wrote {len(res['files'])} files to {res['out_dir']}: {', '.join(res['files'])}")
    except _NotVerified:
        print(
            f"pgnn-fit: error: verification failed (FAILED lines above); {args.out} was not written "
            "(an earlier export there is unchanged)",
            file=sys.stderr,
        )
        return 1
    return 0


def _pair(text: str | None, option: str) -> tuple[float, float] | None:
    """``"LO,HI"`` -> ``(lo, hi)`` (numbers in the option's unit), ``None`` when not given."""
    from ._options import number_list

    return None if text is None else number_list(text, option, count=2)  # type: ignore[return-value]

"""Generated controller code for PLC import (C, IEC 61131-3 ST, Siemens SCL, PLCopen XML, ONNX).

Entry point: :func:`export` (``pgnn-fit export``). Every artefact is verified against the Python
model: :func:`replay` re-runs the manifest's test vectors from an export directory alone, and
:func:`verify` (``--verify``) runs every tool found on it (the ST interpreter, MATIEC's iec2c, gcc
and clang with strict flags, cppcheck, onnxruntime, the TC6 schema) and records each in the manifest.
"""

from ._block import STATUS_CODES, Block, ExportOptions, Format, Precision
from ._c import CReal, compile_shared, generate_c, step_function_eng
from ._examples import ExampleKind, example_spec
from ._export import ExportResult, export
from ._iec2c import IEC2C_ENV, Iec2c, find_iec2c
from ._manifest import MANIFEST_FORMAT, ReplayResult, read_manifest, replay
from ._model import ModelRecord, load_model_dir
from ._plcopen import plcopen_to_st, plcopen_xml, validate_plcopen
from ._scl import render_scl, scl_to_st
from ._st import Dialect, PouSource, feedforward_pou, render, render_st, sx_function_pou, test_program_pou
from ._st_interpreter import STProgram, STRuntimeError, STSyntaxError, error_nodes, run_block
from ._vectors import TestVectors, make_vectors
from ._verify import TC6_XSD_ENV, Tool, Verification, verify

__all__ = [
    "IEC2C_ENV",
    "MANIFEST_FORMAT",
    "STATUS_CODES",
    "Block",
    "CReal",
    "Dialect",
    "ExampleKind",
    "ExportOptions",
    "ExportResult",
    "ModelRecord",
    "Format",
    "PouSource",
    "Precision",
    "ReplayResult",
    "STProgram",
    "STRuntimeError",
    "STSyntaxError",
    "TC6_XSD_ENV",
    "TestVectors",
    "Tool",
    "Verification",
    "Iec2c",
    "compile_shared",
    "error_nodes",
    "example_spec",
    "export",
    "feedforward_pou",
    "find_iec2c",
    "generate_c",
    "load_model_dir",
    "make_vectors",
    "plcopen_to_st",
    "plcopen_xml",
    "read_manifest",
    "render",
    "render_scl",
    "render_st",
    "replay",
    "run_block",
    "scl_to_st",
    "step_function_eng",
    "sx_function_pou",
    "test_program_pou",
    "validate_plcopen",
    "verify",
]

"""The generated code through real third-party tools (issue 16): MATIEC's iec2c (Beremiz and OpenPLC),
gcc and clang with -Werror, cppcheck, and the PLCopen TC6 schema.

The compilers are external: ``PGNN_IEC2C`` (``os.pathsep``-separated; CI builds both MATIEC flavours
from ``../shared/tools/plc`` and sets it) or ``iec2c`` on ``PATH``; clang and cppcheck on ``PATH``;
the schema file from ``PGNN_TC6_XSD`` or ``../shared/tools/plc/tc6_xml_v201.xsd``. A test whose tool
is absent is skipped and says which. Every block is exported and compiled once per module.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

from pgnn_casadi.cli import main
from pgnn_casadi.codegen import (
    Block,
    ExampleKind,
    Precision,
    STProgram,
    Tool,
    example_spec,
    export,
    feedforward_pou,
    find_iec2c,
    read_manifest,
    render_st,
    verify,
)
from pgnn_casadi.codegen._iec2c import run_compiled
from pgnn_casadi.codegen._st import Dialect, PouSource, VarDecl, check_portable, render
from pgnn_casadi.errors import ExportError
from pgnn_casadi.feedforward import FeedforwardKind
from pgnn_casadi.learn import TrainedModel, save_model

ROOT = Path(__file__).resolve().parents[1]
TOOLS = find_iec2c(required=False)
NO_IEC2C = (
    "no MATIEC iec2c: set PGNN_IEC2C to the iec2c of Beremiz and/or OpenPLC (os.pathsep-separated), or put "
    "iec2c on PATH; .ci/run builds both from ../shared/tools/plc (build-matiec.sh)"
)
_xsd_env = os.environ.get("PGNN_TC6_XSD")
XSD = Path(_xsd_env) if _xsd_env else ROOT.parent / "shared" / "tools" / "plc" / "tc6_xml_v201.xsd"
KINDS = (ExampleKind.PGNN, ExampleKind.STANDALONE_NN, ExampleKind.BENCHMARK_NN)
KEYS = [(k, p) for k in KINDS for p in (Precision.LREAL, Precision.REAL)]
IDS = [f"{k.value}-{p.value}" for k, p in KEYS]


@pytest.fixture(scope="module")
def exports(tmp_path_factory) -> dict:
    """The six exports of issue 16 (C, SCL and ONNX only where they are checked)."""
    root = tmp_path_factory.mktemp("plc")
    out = {}
    for kind, prec in KEYS:
        spec = example_spec(kind, seed=1)
        fmts = "c,st,plcopen" if prec is Precision.LREAL else "st,plcopen"
        d = root / f"{kind.value}_{prec.value}"
        export(spec, formats=fmts, out_dir=d, precision=prec)
        out[(kind, prec)] = (d, spec)
    return out


@pytest.fixture(scope="module")
def iec2c_records(exports) -> dict:
    if not TOOLS:
        pytest.skip(NO_IEC2C)
    return {key: verify(d, spec=spec, tools={Tool.IEC2C}) for key, (d, spec) in exports.items()}


@pytest.mark.slow
@pytest.mark.parametrize("key", KEYS, ids=IDS)
def test_iec2c_of_every_flavour_compiles_and_runs_every_block(iec2c_records, exports, key):
    """Acceptance 1: every .st through iec2c, the emitted C compiled, all vectors match through the
    compiled block and through the compiled test PROGRAM (LREAL 1e-9, REAL the manifest's bound)."""
    d, _ = exports[key]
    m = read_manifest(d)
    n = len(m["test_vectors"]["sequence"]["rows"])
    recs = iec2c_records[key]
    assert len(recs) == 2 * len(TOOLS)
    assert {r.target for r in recs} == {f"{m['interface']['block']}.st", f"{m['interface']['test_program']}.st"}
    for r in recs:
        assert r.passed is True, r
        assert r.vectors == n and r.mismatches == 0
    tol = m["test_vectors"]["tolerance"]
    assert (tol["abs"], tol["rel"]) == ((1e-9, 1e-9) if key[1] is Precision.LREAL else (2e-4, 2e-4))
    assert max(r.max_abs_error for r in recs) <= tol["abs"] + tol["rel"] * 100


_DUMMY_PROGRAM = """PROGRAM P
VAR done : BOOL; checked : DINT; mismatches : DINT; first_mismatch : DINT; max_err : LREAL; END_VAR
done := TRUE;
END_PROGRAM
"""


@pytest.mark.slow
def test_iec2c_finds_the_known_matiec_bugs_the_generator_avoids(tmp_path):
    """Negative controls: what the generator writes around is real. An array in VAR_TEMP gives C that
    does not compile (beremiz/matiec#11, both flavours); the output layer written as FOR i := 1 TO 1
    runs zero times on the Beremiz compiler (u_nn wrong), once on OpenPLC's."""
    if not TOOLS:
        pytest.skip(NO_IEC2C)
    import subprocess

    def fb(section: str) -> str:
        decl = (VarDecl("a", "LREAL", ((1, 2),)),)
        pou = PouSource("FB_A", "FUNCTION_BLOCK", Precision.LREAL, (), ((section, decl),), ("@a[1] := 1.0;",))
        if section == "temp":
            with pytest.raises(ExportError, match="VAR_TEMP"):
                check_portable(pou)
        return render(pou, Dialect.ST)

    for tool in TOOLS:
        for section, compiles in (("temp", False), ("static", True)):
            c_dir = tool.translate([fb(section)], tmp_path / f"{section}_{tool.label}")
            unit = c_dir / "unit.c"
            unit.write_text('#include "POUS.h"\n#include "POUS.c"\nTIME __CURRENT_TIME;\nBOOL __DEBUG;\n')
            proc = subprocess.run(
                ["gcc", "-c", "-I", str(tool.lib / "C"), "-I", str(c_dir), str(unit), "-o", os.devnull],
                capture_output=True,
                text=True,
            )
            assert (proc.returncode == 0) is compiles, (tool.label, section, proc.stderr[-500:])
            if not compiles:
                assert "__SET_VAR(data__->,A,,)" in (c_dir / "POUS.c").read_text()
    block = Block.from_spec(example_spec(ExampleKind.PGNN, seed=1))
    st = render_st(feedforward_pou(block, precision=Precision.LREAL))
    looped = st.replace("acc := B3[1];\n", "FOR i := 1 TO 1 DO\n    acc := B3[i];\nEND_FOR;\n", 1)
    assert looped != st
    vec = {
        "pL_next_bar": np.array([20.0, 20.5, 21.0, 21.5]),
        "u0_pct": np.full(4, 14.0),
        "reset": np.array([True, False, False, False]),
    }
    ref = block.reference_run({k: v[None] for k, v in vec.items()})["u_nn_pct"][0]
    ins = [{"name": "pL_next_bar", "type": "LREAL"}, {"name": "u0_pct", "type": "LREAL"}]
    ins.append({"name": "reset", "type": "BOOL"})
    for tool in TOOLS:
        outs = {}
        for name, text in (("straight", st), ("looped", looped)):
            run = run_compiled(
                tool,
                [text, _DUMMY_PROGRAM],
                block=block.fb_name,
                program="P",
                inputs=ins,
                outputs=["u_nn_pct", "status"],
                vectors=vec,
                work=tmp_path / f"{name}_{tool.label}",
            )
            outs[name] = run.outputs["u_nn_pct"]
        np.testing.assert_allclose(outs["straight"], ref, rtol=1e-12, atol=1e-12)
        if "beremiz" in tool.label:  # Beremiz 8a06b3b 'fix FOR loop': while (i < end)
            assert np.abs(outs["looped"] - ref).max() > 1e-3
        elif "openplc" in tool.label:
            np.testing.assert_allclose(outs["looped"], ref, rtol=1e-12, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS, ids=[k.value for k in KINDS])
def test_c_is_clean_under_gcc_clang_and_cppcheck(exports, kind):
    """Acceptance 2: both C variants compile warning-free with gcc and clang under -std=c99 -Wall -Wextra
    -pedantic -Werror (source and header alone), reproduce the vectors, and cppcheck reports nothing."""
    d, spec = exports[(kind, Precision.LREAL)]
    recs = verify(d, spec=spec, tools={Tool.GCC, Tool.CLANG, Tool.CPPCHECK})
    by_tool: dict[str, list] = {}
    for r in recs:
        by_tool.setdefault(r.tool, []).append(r)
    assert all(r.passed for r in by_tool["gcc"]) and len(by_tool["gcc"]) == 3, by_tool["gcc"]  # 2 + casadi.external
    missing = [t for t in ("clang", "cppcheck") if any(r.passed is None for r in by_tool[t])]
    for t in ("clang", "cppcheck"):
        assert not any(r.passed is False for r in by_tool[t]), by_tool[t]
    if missing:
        pytest.skip(f"{' and '.join(missing)} not on PATH (CI installs them with apt-get)")
    assert len(by_tool["clang"]) == 2 and len(by_tool["cppcheck"]) == 2


@pytest.mark.slow
def test_plcopen_xml_validates_against_the_tc6_schema(exports):
    """Acceptance 3: every PLCopen XML against tc6_xml_v201.xsd (lxml, else xmllint)."""
    if not XSD.is_file():
        pytest.skip("tc6_xml_v201.xsd not found: set PGNN_TC6_XSD (it is in ../shared/tools/plc)")
    for d, _ in exports.values():
        recs = verify(d, tools={Tool.XSD}, tc6_xsd=XSD)
        assert [r.passed for r in recs] == [True, True], recs
        assert "tc6_xml_v201.xsd" in recs[1].detail


def test_without_iec2c_the_record_says_not_run(tmp_path, monkeypatch):
    """Acceptance 4 (first half): a tool that is absent is recorded as not run, not as passed."""
    import pgnn_casadi.codegen._verify as v

    monkeypatch.setattr(v, "find_iec2c", lambda given=None, required=True: [])
    d = tmp_path / "e"
    export(example_spec(ExampleKind.PHYSICAL), formats="st", out_dir=d)
    (rec,) = verify(d, tools={Tool.IEC2C})
    assert rec.tool == "iec2c" and rec.passed is None and rec.vectors == 0 and "not run" in rec.detail
    assert set(rec.to_json()) >= {"tool", "version", "target", "vectors", "max_abs_error", "passed"}
    with pytest.raises(ExportError, match="not a usable iec2c"):
        find_iec2c([tmp_path / "nothing_here"])


def _model_dir(tmp_path: Path) -> Path:
    spec = example_spec(ExampleKind.PHYSICAL)
    return save_model(TrainedModel(FeedforwardKind.PHYSICAL, spec, {}, {}, {}, {}), tmp_path / "model")


@pytest.mark.slow
def test_a_failing_tool_fails_verify_and_nothing_is_published(tmp_path, capsys):
    """Acceptance 4 (second half): a compiler that refuses the code makes --verify exit 1; DIR is not
    written (and an earlier export there stays as it was); a passing run records every tool."""
    model = _model_dir(tmp_path)
    fake = tmp_path / "fake_matiec"
    (fake / "lib" / "C").mkdir(parents=True)
    (fake / "lib" / "C" / "iec_std_lib.h").write_text("")
    (fake / "iec2c").write_text("#!/bin/sh\necho 'fake iec2c: syntax error' >&2\nexit 1\n")
    (fake / "iec2c").chmod(0o755)
    out = tmp_path / "plc"
    args = ["export", str(model), "--format", "st", "--out", str(out), "--verify"]
    assert main([*args, "--iec2c", str(fake)]) == 1
    text = capsys.readouterr()
    assert "FAILED" in text.out and "fake iec2c: syntax error" in text.out and "was not written" in text.err
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".plc")]
    real = [str(t.path) for t in TOOLS]
    assert main([*args] + [a for t in real for a in ("--iec2c", t)]) == 0
    m = read_manifest(out)
    assert m["verified"] is True
    tools = {r["tool"] for r in m["verification"]}
    assert {"python", "st-interpreter", "iec2c"} <= tools
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main([*args, "--force", "--iec2c", str(fake)]) == 1
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_manifest_types_and_names_match_the_declarations(tmp_path):
    """The manifest's interface is what the generated code declares (precision-aware types, WORD status,
    the SCL test block's name)."""
    for prec in Precision:
        d = tmp_path / prec.value
        export(example_spec(ExampleKind.PHYSICAL), formats="st,scl", out_dir=d, precision=prec)
        m = read_manifest(d)
        prog = STProgram([(d / "FB_PHYSICAL_FF.st").read_text()])
        decl = {n: v.type.base for n, v in prog.pous["FB_PHYSICAL_FF"].vars.items()}
        for port in m["interface"]["inputs"] + m["interface"]["outputs"]:
            assert decl[port["name"]] == port["type"], port
        assert m["interface"]["outputs"][-1]["type"] == "WORD"
        assert {p["type"] for p in m["interface"]["regressor"]} == {prec.st_type}
        scl = (d / f"{m['interface']['scl_test_block']}.scl").read_text()
        assert scl.startswith(f'FUNCTION_BLOCK "{m["interface"]["scl_test_block"]}"')
        st_test = (d / f"{m['interface']['test_program']}.st").read_text()
        assert "/ @" not in st_test and "zero / zero" not in st_test.lower() and "SQRT(minus_one)" in st_test
        assert "status := status + " not in (d / "FB_PHYSICAL_FF.st").read_text()


def test_portable_subset_is_enforced():
    """The generator refuses its own output when it leaves the subset (a generator bug, caught at once)."""
    ok = PouSource(
        "FB_OK", "FUNCTION_BLOCK", Precision.REAL, (), (("static", (VarDecl("x", "REAL"),)),), ("@x := 1.0;",)
    )
    check_portable(ok)
    unused = PouSource("FB_U", "FUNCTION_BLOCK", Precision.REAL, (), (("static", (VarDecl("y", "REAL"),)),), ())
    with pytest.raises(ExportError, match="never used"):
        check_portable(unused)
    once = PouSource(
        "FB_F",
        "FUNCTION_BLOCK",
        Precision.REAL,
        (),
        (("static", (VarDecl("a", "REAL", ((1, 1),)),)), ("temp", (VarDecl("i", "INT"),))),
        ("FOR @i := 1 TO 1 DO", "    @a[@i] := 1.0;", "END_FOR;"),
    )
    with pytest.raises(ExportError, match="fewer than two"):
        check_portable(once)
    for kind in ExampleKind:
        text = render_st(feedforward_pou(Block.from_spec(example_spec(kind)), precision=Precision.REAL))
        temp = text.split("VAR_TEMP", 1)[1].split("END_VAR", 1)[0]
        assert "ARRAY" not in temp
        assert not re.search(r"FOR \w+ := 1 TO 1 DO", text)

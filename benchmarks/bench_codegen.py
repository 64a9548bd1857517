"""Codegen benchmark: ns per feedforward step of the generated C (double, float), of the ST compiled by
MATIEC's iec2c (when one is found: PGNN_IEC2C or PATH), and the ST op count.

The C timing loop is compiled with gcc -O2 together with the generated PGNN block (2x16 tanh,
physics layer) and calls ``<name>_step`` on a slowly varying reference; the iec2c loop does the same
with the function block's C as MATIEC emits it (LREAL; what an OpenPLC or Beremiz runtime executes);
``st_ops`` is the number of floating-point operations (+ - * / and EXP/ABS calls) one call of the ST
function block executes, counted by the package's interpreter. The paper's NPU needs about 650 us
per evaluation.
"""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path

from pgnn_casadi.codegen import (
    Block,
    CReal,
    ExampleKind,
    Precision,
    STProgram,
    example_spec,
    feedforward_pou,
    find_iec2c,
    generate_c,
    render_st,
)

_IEC_MAIN = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "POUS.h"
#include "POUS.c"
TIME __CURRENT_TIME;
BOOL __DEBUG;
int main(void) {{
  static {fb} b; long i, n = {n}; double acc = 0; struct timespec t0, t1;
  {fb}_init__(&b, 0);
  __SET_VAR(b., U0_PCT, , 14.0); __SET_VAR(b., RESET, , 0);
  for (i = 0; i < 1000; ++i) {{ __SET_VAR(b., PL_NEXT_BAR, , 20 + 1e-3 * (i % 1000)); {fb}_body__(&b); }}
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (i = 0; i < n; ++i) {{
    __SET_VAR(b., PL_NEXT_BAR, , 20 + 1e-3 * (i % 1000)); {fb}_body__(&b); acc += __GET_VAR(b.U_FF_PCT);
  }}
  clock_gettime(CLOCK_MONOTONIC, &t1);
  printf("%.3f %g\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / n, acc);
  return 0;
}}
"""

_MAIN = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "{name}.h"
int main(void) {{
  {name}_state s; {T} u, up, un, acc = 0; long i, n = {n}; struct timespec t0, t1;
  {name}_init(&s, ({T})20, ({T})14);
  for (i = 0; i < 1000; ++i) {name}_step(&s, ({T})(20 + 1e-3 * (i % 1000)), &u, &up, &un);
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (i = 0; i < n; ++i) {{ {name}_step(&s, ({T})(20 + 1e-3 * (i % 1000)), &u, &up, &un); acc += u; }}
  clock_gettime(CLOCK_MONOTONIC, &t1);
  printf("%.3f %g\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / n, (double)acc);
  return 0;
}}
"""


def run(quick: bool) -> dict:
    block = Block.from_spec(example_spec(ExampleKind.PGNN, seed=1))
    n = 200_000 if quick else 2_000_000
    ns = {}
    with tempfile.TemporaryDirectory() as tmp:
        for real in CReal:
            src = generate_c(block, real=real)
            for fname, text in src.files.items():
                Path(tmp, fname).write_text(text)
            Path(tmp, f"main_{src.name}.c").write_text(_MAIN.format(name=src.name, T=real.value, n=n))
            exe = Path(tmp, f"bench_{src.name}")
            subprocess.run(
                [
                    "gcc",
                    "-O2",
                    "-std=c99",
                    "-o",
                    str(exe),
                    str(Path(tmp, f"main_{src.name}.c")),
                    str(Path(tmp, f"{src.name}.c")),
                    "-lm",
                ],
                check=True,
                capture_output=True,
            )
            out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split()
            ns[f"c_{real.value}"] = float(out[0])
            print(f"C {real.value:6s}: {float(out[0]):8.1f} ns per step (PGNN 2x16 tanh; NPU: 650000 ns)")
        st = render_st(feedforward_pou(block, precision=Precision.LREAL))
        for tool in find_iec2c(required=False):
            c_dir = tool.translate([st], Path(tmp, tool.label))
            main = Path(c_dir, "bench_main.c")
            main.write_text(_IEC_MAIN.format(fb=block.fb_name, n=n // 4))
            exe = Path(c_dir, "bench")
            cmd = ["gcc", "-O2", "-I", str(tool.lib / "C"), "-I", str(c_dir), "-o", str(exe), str(main), "-lm"]
            subprocess.run(cmd, check=True, capture_output=True)
            out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split()
            ns[f"iec2c_{tool.label}"] = float(out[0])
            print(f"iec2c {tool.label}: {float(out[0]):8.1f} ns per call of the compiled FB_PGNN_FF (LREAL)")
    inst = STProgram([render_st(feedforward_pou(block, precision=Precision.LREAL))]).instantiate(block.fb_name)
    inst.call(pL_next_bar=20.0, u0_pct=14.0, reset=True)
    inst.call(pL_next_bar=20.1, u0_pct=14.0, reset=False)
    print(f"ST FB_PGNN_FF: {inst.ops} floating-point operations per call")
    return {"ns_per_step": ns, "st_ops": int(inst.ops)}

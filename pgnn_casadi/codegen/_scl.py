"""Siemens SCL external source (TIA Portal "generate blocks from source") and its conversion to ST.

:func:`render_scl` writes a :class:`~._st.PouSource` as an SCL external source: quoted block name,
``{ S7_Optimized_Access := 'TRUE' }``, ``VERSION : 0.1``, the model's scalar constants in ``VAR
CONSTANT``, its constant arrays (TIA has no ARRAY constants) as static ``VAR`` with start values and
the attributes ``ExternalAccessible``, ``ExternalVisible``, ``ExternalWritable`` and
``S7_SetPoint`` all ``'False'`` (invisible to and not writable from HMI, OPC UA and the web server;
no code writes them), ``BEGIN``, ``REGION`` blocks and ``#`` on every block-local tag. A replay
"program" becomes ``FUNCTION_BLOCK "FB_TEST_<NAME>"`` (call it from an OB with an instance DB).

:func:`scl_to_st` is the documented conversion used to parse SCL with the IEC 61131-3 grammar:
drop the pragma, ``VERSION``, ``BEGIN``, ``REGION`` / ``END_REGION`` lines (replaced by blank lines,
so line numbers stay the same), remove the attribute blocks of declarations (``name { ... } :``),
the double quotes around block names and the ``#`` before local tags. The result is plain ST with
the same meaning.

Examples
--------
>>> scl = ('FUNCTION_BLOCK "FB_X"\\n{ S7_Optimized_Access := \\'TRUE\\' }\\nVERSION : 0.1\\n'
...        'VAR\\n    a : LREAL;\\nEND_VAR\\n\\nBEGIN\\n    #a := 1.0;\\nEND_FUNCTION_BLOCK\\n')
>>> print(scl_to_st(scl).split())
['FUNCTION_BLOCK', 'FB_X', 'VAR', 'a', ':', 'LREAL;', 'END_VAR', 'a', ':=', '1.0;', 'END_FUNCTION_BLOCK']
"""

from __future__ import annotations

import re

from ._st import Dialect, PouSource, render

__all__ = ["render_scl", "scl_to_st"]

_DROP = re.compile(r"^\s*(\{.*\}|VERSION\s*:.*|BEGIN|REGION\b.*|END_REGION\b.*)\s*$", re.IGNORECASE)
_QUOTED = re.compile(r'"([A-Za-z_]\w*)"')
_HASH = re.compile(r"(?<![\w#])#(?=[A-Za-z_])")
_ATTRIBUTES = re.compile(r"\s+\{[^{}]*\}(?=\s*:)")


def render_scl(pou: PouSource) -> str:
    """SCL external-source text of ``pou``."""
    return render(pou, Dialect.SCL)


def scl_to_st(text: str) -> str:
    """Convert generated SCL to plain ST (see the module docstring for the exact rules)."""
    out = []
    for line in text.splitlines():
        if _DROP.match(line):
            out.append("")
            continue
        out.append(_HASH.sub("", _QUOTED.sub(r"\1", _ATTRIBUTES.sub("", line))))
    return "\n".join(out) + "\n"

"""Griffe extension: Sphinx roles in the numpydoc docstrings become mkdocstrings cross-references.

The docstrings of pgnn-casadi use Sphinx roles (``:class:`~pgnn_casadi.learn.TrainedModel```,
``:func:`identify```, ``:meth:`~._block.Block.reference_run```). mkdocstrings would print them
verbatim. Once the package is loaded, this extension rewrites every docstring:

* the target is resolved as Sphinx would: absolute (``pgnn_casadi.sim.Simulator``), relative to
  the current package (``._block.Block``), or by name in the scope of the documented object and
  its parents (``Block``, ``from_spec``);
* a public target inside ``pgnn_casadi`` becomes an autorefs cross-reference ``[`Title`][path]``
  (a leading ``~`` shows only the last component, as in Sphinx); autorefs links it to wherever the
  object is rendered, also through a re-export (griffe's aliases). A public target that is rendered
  nowhere fails the strict build, like any broken link;
* a target in a private module (``._block.Port``) becomes an *optional* cross-reference: linked
  when a public re-export renders it, shown as code when the package keeps it private;
* a target outside the package (``numpy.polynomial``) is shown as code, without a link;
* a target that does not resolve at all (a typo, a renamed class) is logged as a warning, so
  ``mkdocs build --strict`` fails and names the docstring.

Loaded from ``mkdocs.yml`` (``plugins.mkdocstrings.handlers.python.options.extensions``).
"""

from __future__ import annotations

import logging
import re
from typing import Any

import griffe

_log = logging.getLogger("mkdocs.plugins.pgnn_docs.sphinx_roles")

#: ``:role:`target``` with the roles the package uses (``py:`` prefixes allowed).
ROLE = re.compile(r":(?:py:)?(?P<role>class|func|meth|attr|mod|data|obj|exc|const):`(?P<target>[^`]+)`")
PACKAGE = "pgnn_casadi"


def _exists(collection: Any, path: str) -> bool:
    try:
        collection.get_member(path)
    except (KeyError, ValueError, griffe.AliasResolutionError, griffe.CyclicAliasError):
        return False
    return True


def _resolve(obj: griffe.Object, target: str) -> str | None:
    """Absolute dotted path of ``target`` seen from ``obj``, or ``None``."""
    if target.startswith("."):
        module = obj.module
        base = module.path if module.is_init_module else module.parent.path  # type: ignore[union-attr]
        dots = len(target) - len(target.lstrip("."))
        parts = base.split(".")
        if dots > 1:
            parts = parts[: len(parts) - (dots - 1)]
        return ".".join([*parts, target.lstrip(".")])
    if target.split(".", 1)[0] == PACKAGE:
        return target
    first, _, rest = target.partition(".")
    try:
        head = obj.resolve(first)  # the object's scope, then its parents'
    except griffe.NameResolutionError:
        # a dotted name not in scope is another package's (numpy.polynomial); a bare one is a mistake
        return target if rest else None
    return f"{head}.{rest}" if rest else head


class SphinxRoles(griffe.Extension):
    """Rewrite Sphinx roles in every docstring of the loaded package (see the module docstring)."""

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        if pkg.name != PACKAGE:
            return
        collection = loader.modules_collection
        for obj in _walk(pkg):
            if obj.docstring is None or ":" not in obj.docstring.value:
                continue

            def replace(match: re.Match[str], obj: griffe.Object = obj) -> str:
                target = match["target"].strip()
                short = target.startswith("~")
                target = target.lstrip("~")
                title = target.rsplit(".", 1)[-1] if short else target.lstrip(".")
                if match["role"] in ("func", "meth"):
                    title += "()"
                path = _resolve(obj, target)
                if path is not None and not path.startswith(f"{PACKAGE}.") and path != PACKAGE:
                    return f"`{title}`"  # outside the package: code, no link
                if path is None or not _exists(collection, path):
                    where = obj.docstring.lineno if obj.docstring else "?"
                    _log.warning(
                        "%s (%s:%s): cannot resolve %s; fix the docstring",
                        obj.path,
                        obj.filepath,
                        where,
                        match[0],
                    )
                    return f"`{title}`"
                if any(part.startswith("_") and not part.startswith("__") for part in path.split(".")):
                    # inside a private module: linked where a public re-export renders it, else code
                    return f'<autoref identifier="{path}" optional><code>{title}</code></autoref>'
                return f"[`{title}`][{path}]"

            obj.docstring.value = ROLE.sub(replace, obj.docstring.value)


def _walk(obj: griffe.Object):
    yield obj
    for member in obj.members.values():
        if member.is_alias:
            continue
        yield from _walk(member)  # type: ignore[arg-type]

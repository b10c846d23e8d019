"""A small Sphinx extension for subsim's API reference.

``.. subsim-exports::`` lists the names of ``subsim.__all__``, each linked to the page of
the module that documents it (the top-level names are re-exports).
"""

import importlib
import inspect

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective

#: The modules the API pages document, in the order a top-level name is looked up.
DOCUMENTED = ("subsim.geometry", "subsim.errors", "subsim.io", "subsim.parallel", "subsim.threads", "subsim.models",
              "subsim.spec",
              "subsim.abstraction", "subsim.coupling", "subsim.synthesis", "subsim.synthesis.design", "subsim.controller", "subsim.network",
              "subsim.data", "subsim.problem")


def home(name, obj):
    """The documented module whose ``__all__`` exports ``obj`` as ``name``."""
    for module_name in DOCUMENTED:
        module = importlib.import_module(module_name)
        if name in getattr(module, "__all__", ()) and getattr(module, name, None) is obj:
            return module_name
    raise ValueError(f"subsim.{name} is not exported by any documented module ({', '.join(DOCUMENTED)})")


class Exports(SphinxDirective):
    has_content = False

    def run(self):
        package = importlib.import_module("subsim")
        lines = []
        for name in package.__all__:
            obj = getattr(package, name)
            summary = (inspect.getdoc(obj) or "").strip().split("\n\n")[0].replace("\n", " ")
            role = "class" if inspect.isclass(obj) else "func"
            lines.append(f"* :py:{role}:`{name} <{home(name, obj)}.{name}>` — {summary}")
        node = nodes.container()
        self.state.nested_parse(StringList(lines, source="subsim.__all__"), self.content_offset, node)
        return node.children


def setup(app):
    app.add_directive("subsim-exports", Exports)
    return {"parallel_read_safe": True, "parallel_write_safe": True}

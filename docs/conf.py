"""Sphinx configuration: the API reference, built from the numpydoc docstrings.

Build (warnings are errors)::

    pip install -e ".[docs]"
    sphinx-build -W --keep-going -b html docs docs/_build/html
"""

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "src")))

import subsim  # noqa: E402

project = "subsim"
author = "subsim developers"
copyright = "subsim developers"
release = version = subsim.__version__

extensions = ["sphinx.ext.autodoc", "sphinx.ext.mathjax", "numpydoc", "subsim_sphinx"]
sys.path.insert(0, os.path.dirname(__file__))

root_doc = "index"
exclude_patterns = ["_build", "*.md"]
templates_path = []
html_static_path = []
html_theme = "alabaster"

# autodoc: a module's members are the names in its __all__, in that order
autodoc_default_options = {"members": True, "member-order": "bysource"}
autodoc_typehints = "none"  # the types are in the numpydoc sections
autodoc_class_signature = "mixed"
autodoc_inherit_docstrings = True

# numpydoc: the class docstring documents the constructor; members are listed by autodoc
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_attributes_as_param_list = True

# numpydoc validation, as warnings (so errors under -W): a documented parameter the
# signature lacks (PR02), parameters documented out of order (PR03), "name: type" without
# the space before the colon (PR10). Undocumented parameters are caught by
# tests/test_docstrings.py, which also reads Attributes sections and knows the modules
# being rewritten (problem/, cli.py).
numpydoc_validation_checks = {"PR02", "PR03", "PR10"}

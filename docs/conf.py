"""Sphinx configuration: the API reference from the docstrings (autodoc, autosummary,
numpydoc), a gallery of example scripts run at build time (sphinx-gallery), and narrative
pages. Built in CI with warnings as errors and every cross-reference checked (nitpicky)."""

import inspect

project = "wfrecon"
author = "the wfrecon developers"
extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "sphinx_gallery.gen_gallery",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
myst_heading_anchors = 3
autosummary_generate = True
autodoc_default_options = {"members": True, "inherited-members": False}
numpydoc_show_class_members = False
numpydoc_validation_checks = {"PR01", "PR02", "RT01"}
nitpicky = True
# Types that come from other projects (no network here for their inventories).
nitpick_ignore_regex = [
    ("py:class", r"(numpy|np|scipy|matplotlib|pathlib|astropy)\..*"),
    ("py:class", r"(optional|array|array-like|ndarray|callable|dict|tuple|list|float|int|str|bool|None|Path)"),
    ("py:obj", r"(numpy|np)\..*"),
]
exclude_patterns = ["_build", "examples", "gallery/*.ipynb", "gallery/*.py"]
templates_path = ["_templates"]
html_theme = "alabaster"
html_static_path: list[str] = []
sphinx_gallery_conf = {
    "examples_dirs": "examples",
    "gallery_dirs": "gallery",
    "filename_pattern": r"/plot_",
    "download_all_examples": False,
    "remove_config_comments": True,
}


def _no_type_docstring_for_data(app, what, name, obj, options, lines):
    """A constant's page shows its value and the text api.rst gives it, not the docstring of
    its type (``int([x]) -> integer``) that autodoc would otherwise take."""
    doc = type(obj).__doc__
    if what != "data" or not isinstance(doc, str) or not doc.strip() or not lines:
        return
    if lines[0].strip() == inspect.cleandoc(doc).splitlines()[0].strip():
        lines.clear()


def setup(app):
    app.connect("autodoc-process-docstring", _no_type_docstring_for_data, priority=100)  # before numpydoc

"""Sphinx configuration: the API reference from the docstrings (autodoc, autosummary,
numpydoc), a gallery of example scripts run at build time (sphinx-gallery), and narrative
pages. Built in CI with warnings as errors and every cross-reference checked (nitpicky)."""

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

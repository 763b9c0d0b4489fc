"""Sphinx configuration: MyST markdown pages, API pages from docstrings, an executed gallery.

Built by ``make docs`` as ``sphinx-build -W --keep-going -b html docs docs/_build/html``: every
warning is an error, and every example under ``docs/examples/`` runs during the build.
"""

from __future__ import annotations

import importlib.metadata

project = "adaptarm"
author = "adaptarm developers"
copyright = "adaptarm developers"
release = importlib.metadata.version("adaptarm")
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "examples/GALLERY_HEADER.rst", "Thumbs.db", ".DS_Store"]

# --- MyST ---------------------------------------------------------------------------------------
myst_enable_extensions = [
    "amsmath",  # \begin{align} ... blocks
    "colon_fence",  # ::: fences for admonitions
    "deflist",
    "dollarmath",  # $inline$ and $$display$$ math
]
myst_heading_anchors = 3  # [text](page.md#a-heading) links resolve

# --- autodoc / napoleon (Google-style docstrings) -----------------------------------------------
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented"
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": True}
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_ivar = True  # "Attributes:" become :ivar: fields, not separately indexed objects

# --- sphinx-gallery: every numbered script in docs/examples/ runs on each build -----------------
sphinx_gallery_conf = {
    "examples_dirs": "examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/\d\d_",
    "abort_on_example_error": True,
    # Re-run unchanged scripts too: the package they import may have changed.
    "run_stale_examples": True,
    "download_all_examples": False,
    "remove_config_comments": True,
    "write_computation_times": False,
    "within_subsection_order": "sphinx_gallery.sorting.FileNameSortKey",
    "image_scrapers": ("matplotlib",),
}

# --- HTML ---------------------------------------------------------------------------------------
html_theme = "furo"
html_title = f"adaptarm {release}"
html_static_path: list[str] = []

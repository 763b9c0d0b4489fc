"""Sphinx configuration: MyST markdown pages, API pages from docstrings, an executed gallery.

Built by ``make docs`` as ``sphinx-build -W --keep-going -b html docs docs/_build/html``: every
warning is an error, and every example under ``docs/examples/`` runs during the build.
"""

from __future__ import annotations

import importlib.metadata
import logging
import os
import sys
from pathlib import Path

from sphinx.util.inspect import TypeAliasForwardRef

# The examples render headless; an example may import mujoco before adaptarm (which sets this).
os.environ.setdefault("MUJOCO_GL", "egl")

# Local extensions (docs/_ext): tables generated from the code at build time.
sys.path.insert(0, str(Path(__file__).parent / "_ext"))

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
    "adaptarm_tables",  # docs/_ext/adaptarm_tables.py
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "examples/GALLERY_HEADER.rst", "Thumbs.db", ".DS_Store"]

# a11y_pygments (a furo dependency) calls logging.basicConfig(level=INFO) when imported, which
# turns PyOpenGL's informational start-up message into build output; keep libraries at WARNING.
logging.getLogger("OpenGL").setLevel(logging.WARNING)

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
# The modules use `from __future__ import annotations`, so annotations are strings: show the
# aliases as written instead of their (long) NumPy expansions.
autodoc_type_aliases = {
    "FloatArray": "numpy.typing.NDArray[numpy.float64]",
    "npt.ArrayLike": "numpy.typing.ArrayLike",
    **{
        f"npt.NDArray[np.{t}]": f"numpy.typing.NDArray[numpy.{t}]"
        for t in ("float64", "float32", "uint8", "int32", "int64")
    },
}
# Sphinx 9.0 writes an alias inside a union (`npt.ArrayLike | None`) with its repr,
# "TypeAliasForwardRef('...')"; make that the alias's name.
TypeAliasForwardRef.__repr__ = lambda self: self.name  # type: ignore[method-assign]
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

"""Sphinx configuration of the cabra documentation.

Build the site (warnings are errors; the gallery's examples run during the build)::

    python -m sphinx -W --keep-going -b html docs out/docs

``CABRA_DOCS_FAST=1`` builds without running the examples (their pages then show the code only).
"""
from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

from cabra_analysis import __version__

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / "_ext"))  # the site's own helper: numpydoc_example

project = "cabra"
author = "the cabra developers"
copyright = "the cabra developers"
release = version = __version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc_example",  # docs/_ext: the docstrings' "Example" sections, which numpydoc would drop
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
# findings.md is made from findings.in.md (python -m figures.report); the template is no page
exclude_patterns = ["_build", "findings.in.md"]
templates_path = ["_templates"]
html_static_path: list[str] = []

# ---- the Markdown pages (guide, methods, the generated reproduction report), read as they are ----
myst_enable_extensions = ["colon_fence"]
myst_heading_anchors = 3  # [..](guide.md#dsa-on-your-own-rnn-data) resolves to the heading

# GitHub's anchors, so that the links the pages carry for GitHub resolve on the site too
myst_heading_slug_func = "myst_parser.slugs.github_slugify"

# ---- the API reference: autosummary pages from the numpydoc docstrings, members as in __all__ ----
autosummary_generate = True
autosummary_ignore_module_all = False  # a module's public members are its __all__
autodoc_member_order = "bysource"
autodoc_preserve_defaults = True  # defaults as written (DATA_DIR), not as evaluated on the build machine
autodoc_typehints = "none"  # the numpydoc sections give the types
numpydoc_show_class_members = False  # autodoc documents the members; numpydoc would list them again
numpydoc_validation_checks: set[str] = set()
# numpydoc also reads each raw docstring for a signature and warns of the "Example" sections there;
# the docstrings it renders have them as "Examples" (docs/_ext/numpydoc_example.py)
warnings.filterwarnings("ignore", message=r"Unknown section Example in the docstring", category=UserWarning,
                        module="numpydoc")

# ---- the gallery: examples/plot_*.py, run by the build ----
sphinx_gallery_conf = {
    "examples_dirs": "../examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "within_subsection_order": "FileNameSortKey",
    "plot_gallery": "False" if os.environ.get("CABRA_DOCS_FAST") == "1" else "True",
    "download_all_examples": False,
    "remove_config_comments": True,
    "reset_modules": ("matplotlib",),
    "abort_on_example_error": True,
    "only_warn_on_example_error": False,
    "show_memory": False,
    "write_computation_times": True,
}

# ---- the site ----
html_theme = "pydata_sphinx_theme"
html_title = f"cabra {version}"
html_show_sourcelink = False
# the theme's light/dark switch starts from "auto"; left empty, its script logs an error on a first visit
html_context = {"default_mode": "auto"}
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}

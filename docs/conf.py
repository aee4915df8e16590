"""Sphinx configuration of the documentation site (built by scripts/build_docs.py, which
stages docs/ and the examples' notebooks beside this file; not run from docs/ directly)."""

project = "arccm"
author = "the arccm developers"
extensions = ["myst_nb"]  # MyST Markdown pages and Jupyter notebooks, executed at build time
source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "_extra", "**.ipynb_checkpoints"]
root_doc = "index"
html_theme = "alabaster"  # Sphinx's own: no theme package to install
html_title = "arccm"
html_extra_path = ["_extra"]  # _extra/api: the pdoc API reference, built beside the pages
myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3
# every notebook of the gallery runs on a fresh kernel, in its own folder (it reads the
# example specs beside it); a cell that raises fails the build
nb_execution_mode = "force"
nb_execution_in_temp = False
nb_execution_timeout = 900
nb_execution_raise_on_error = True
nb_execution_show_tb = True

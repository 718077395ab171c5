"""Sphinx configuration of the mwip manual (``make docs``)."""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))
sys.path.insert(0, str(HERE.parent / "src"))

import mwip  # noqa: E402

project = "mwip"
author = "the mwip authors"
copyright = "2026, the mwip authors"
version = release = mwip.__version__ if hasattr(mwip, "__version__") else ""

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_nb",
    "mwip_docs",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb"}
exclude_patterns = ["_build", "figures/*.md", "README.md", "**/.ipynb_checkpoints"]
root_doc = "index"

# Every reference must resolve (make docs runs with -W).
nitpicky = True
# Third-party and builtin types named in docstrings that no inventory here documents
# (the build is offline: no intersphinx).
nitpick_ignore_regex = [
    (
        r"py:.*",
        r"(numpy|np|scipy|matplotlib|gymnasium|gym|mujoco|dask|distributed|"
        r"pyarrow|control|tomlkit|argparse|pathlib|concurrent|collections|typing|"
        r"numba|os|io)\..*",
    ),
    ("py:mod", r"(tomllib|tomlkit|numpy|scipy|numba|gymnasium|mujoco|dask|pyarrow)"),
    (
        "py:class",
        r"(int|float|str|bool|bytes|dict|list|tuple|set|object|None|callable|"
        r"Callable|Path|Sequence|Mapping|Iterable|Iterator|Any|ndarray|array)",
    ),
]

autodoc_typehints = "none"  # numpydoc's Parameters sections carry the types
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "undoc-members": False}
numpydoc_show_class_members = False
numpydoc_xref_param_type = False
numpydoc_validation_checks: set = set()

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
nb_execution_mode = "force"
nb_execution_timeout = 120
nb_execution_raise_on_error = True
nb_merge_streams = True
# The examples' figures: matplotlib's inline backend in the kernel (MPLBACKEND unset).
nb_execution_show_tb = True

html_theme = "furo"
html_title = "mwip"
html_static_path: list = []

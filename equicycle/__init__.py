"""equicycle: design equivalent driving cycles from real fleet data.

The domain code lives in the top-level ``tasks`` package (one subpackage or module per
pipeline stage), the Prefect flows in ``flows``, Arrow and JSON schemas in ``schemas``.
This package holds what is shared by all of them: errors, paths and the command line.
"""

__version__ = "0.1.0"

"""biroad: role-adaptive bimanual robot learning.

Subpackages: ``biroad.nn`` (the BiRoAD module), ``biroad.eval`` (role-balanced metrics and reports).
The simulator suite, datasets, policies and trainer arrive as their issues land.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("biroad")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]

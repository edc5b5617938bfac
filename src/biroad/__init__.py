"""biroad: role-adaptive bimanual robot learning.

Subpackages: ``biroad.nn`` (the BiRoAD module and its ablations), ``biroad.sim`` (the role-configurable MuJoCo
suite), ``biroad.data`` (demonstrations, compositions, data-level baselines), ``biroad.policies`` (the policy
contract, the registry and the policies), ``biroad.train`` (the trainer), ``biroad.eval`` (rollouts, diagnostics,
role-balanced metrics, reports), ``biroad.bench`` (named experiments) and ``biroad.cli`` (the ``biroad``
command); ``biroad.constants`` holds the names they share.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("biroad")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]

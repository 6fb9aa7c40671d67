"""The reusable contract test every posekit method must pass, and the scenes it runs on.

Third-party authors call it from their own pytest suite::

    from posekit.testing import check_contract

    def test_contract():
        check_contract(MyRefiner)                       # a class ...
        check_contract("refiners.mine", params={...})   # ... or a registry name

The checks are listed in :mod:`posekit.testing.contract`; the scenes are in
:mod:`posekit.testing.scenes`.
"""

from posekit.testing.contract import ContractReport, check_contract, undocumented_params
from posekit.testing.scenes import ContractScene, default_scene, perturb

__all__ = ["ContractReport", "ContractScene", "check_contract", "default_scene", "perturb", "undocumented_params"]

"""The Gymnasium ids of mwip's environments, registered without importing them.

``gymnasium.make("mwip:mwip/Balance-v0")`` imports ``mwip`` and then looks the id up;
:func:`register_when_gymnasium_loads` makes that work whichever of the two was imported
first, without ``import mwip`` importing Gymnasium (or the environments) itself: the ids
are registered with string entry points, as soon as Gymnasium is loaded.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys

__all__ = ["ENVIRONMENTS", "register", "register_when_gymnasium_loads"]

#: id -> (single entry point, vector entry point).
ENVIRONMENTS = {
    "mwip/Balance-v0": ("mwip.envs.balance:BalanceEnv", "mwip.envs.vector:BalanceVectorEnv"),
    "mwip/Drive-v0": ("mwip.envs.tracking:DriveEnv", "mwip.envs.vector:DriveVectorEnv"),
}


def register() -> None:
    """Register every id of :data:`ENVIRONMENTS` with Gymnasium (once; Gymnasium loaded)."""
    import gymnasium

    for env_id, (single, vector) in ENVIRONMENTS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=single, vector_entry_point=vector)


class _AfterGymnasium(importlib.abc.MetaPathFinder):
    """Find ``gymnasium`` as usual and register the ids once its module has run."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "gymnasium":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(fullname)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        run = spec.loader.exec_module

        def exec_module(module):
            run(module)
            register()

        spec.loader.exec_module = exec_module
        return spec


def register_when_gymnasium_loads() -> None:
    """Register the ids now if Gymnasium is loaded, else as soon as it is imported."""
    if "gymnasium" in sys.modules:
        register()
    elif not any(isinstance(f, _AfterGymnasium) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterGymnasium())

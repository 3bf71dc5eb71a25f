"""Plant integration, plant realism and the offline closed loop (``hil.sim.simulate``).

The package is also callable: ``hil.sim(scenario)`` is ``hil.api.sim``, the offline run of
the Python API (a package and the function ``hil`` exports under its name are one object).
"""

import sys
import types


class _CallableModule(types.ModuleType):
    def __call__(self, *args, **kwargs):
        """``hil.api.sim(*args, **kwargs)``."""
        from hil.api.core import sim

        return sim(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule

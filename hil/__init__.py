"""hil: hardware-in-the-loop bridge around the ``firmware_model`` controllers.

Bus codec, plant emulator, real-time loop, logging and the command line live here;
the control law itself lives in ``firmware_model`` and knows nothing of them. The Python
API (``hil.api``) is exported here lazily: ``import hil`` stays as fast as before.
"""

__version__ = "0.1.0"

#: name -> the module it lives in, imported on first use (PEP 562)
_LAZY = {
    **dict.fromkeys(("Scenario", "run", "replay", "Run", "RunTrace", "CriterionOutcome"), "hil.api"),
    **dict.fromkeys(("Figure", "Check", "Replay", "CriteriaCounts", "sim"), "hil.api"),
    **dict.fromkeys(("UserError", "ConfigError", "BusDown"), "hil.errors"),
}
__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'hil' has no attribute {name!r}")
    import importlib  # a string import: the API imports modules that import hil (its version)

    if name == "sim":  # the package hil.sim, callable as hil.api.sim (it is hil.sim once imported)
        return importlib.import_module("hil.sim")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})

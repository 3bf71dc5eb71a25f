"""The one native part of hil: the built-in plants' RK4 (hil/sim/_native.c), optional.

Everything else is in pyproject.toml. Without a C compiler the build goes on without it
(``optional=True``) and the plant runs in Python, to the same bits, only slower.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "hil.sim._native",
            ["hil/sim/_native.c"],
            # No fused multiply-adds: the C path must round as Python's does, to the bit.
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        )
    ]
)

"""The controller firmware in C (``firmware/core``) and its Python side.

``firmware.gen_params`` writes ``firmware/generated/params.h`` from firmware_model's own
tables, ``firmware.build`` compiles the core with the system gcc, and ``firmware.binding``
drives the compiled core through ctypes with firmware_model's interface. See
firmware/README.md.
"""

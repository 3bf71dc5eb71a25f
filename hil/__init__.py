"""hil: hardware-in-the-loop bridge around the ``firmware_model`` controllers.

Bus codec, plant emulator, real-time loop, logging and the command line live here;
the control law itself lives in ``firmware_model`` and knows nothing of them.
"""

__version__ = "0.1.0"

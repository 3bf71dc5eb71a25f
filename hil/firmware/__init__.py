"""The C firmware (``firmware/`` of a checkout) in the loop against hil's plant emulator.

``hil run CONFIG --firmware sil``: software in the loop, the firmware node built as a host
program (``firmware/port/host``), an SLCAN device on a loopback TCP socket, with hil's plant
emulator as the rig (``hil plant``'s side: its log, criteria and exit codes). ``program``
finds, checks and builds it; ``sil`` runs it. (PIL, the same node on an emulated Cortex-M7
behind a UART, is to come.)
"""

"""pytest support: the ``hil`` fixture, ``--hil-bus``, the ``hil_scenarios`` marker (``hil.testing.plugin``)."""
